"""DVC stage ``train_gmt``: PPO training of the general motion tracker (paper, GMT appendix PPO table).

Params: ``train_gmt``, ``gmt``, ``domain_rand``, ``robot``. Checkpoints persist in ``<out>/checkpoints``; a
killed run resumes exactly from the last one. Run timings are printed, kept out of the DVC metrics.
Data-parallel on N GPUs: ``torchrun --nproc_per_node=N stages/train_gmt.py ...`` (docs/scale.md).
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.distributed import Ranks
from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.gmt.config import GMTConfig
from phygile.gmt.train import GMTTrainConfig, train_gmt
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig

#: run history and timings: printed, not DVC metrics (a resumed run gives the same metrics file)
RUN_KEYS = ("train_time_s", "iterations_per_s", "env_steps_per_s", "start_iteration", "iterations_run", "last")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--features", default="data/processed/features", help="for the train/val/test split")
    ap.add_argument("--out", default="models/gmt")
    ap.add_argument("--live", default=None, help="dvclive folder")
    ap.add_argument("--metrics", default="metrics/train_gmt.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = GMTTrainConfig.from_params(section(params, "train_gmt"))
    gmt_cfg = GMTConfig.from_params(section(params, "gmt"))
    dr_cfg = DomainRandConfig.from_params(section(params, "domain_rand"))
    robot = G1(G1Config.from_params(params.get("robot")))
    metrics = train_gmt(cfg, gmt_cfg, dr_cfg, robot, a.motions, a.difficulty, a.out, live_dir=a.live,
                        features_dir=a.features)
    if not Ranks.from_env().is_main:  # a torchrun rank > 0: rank 0 writes (docs/scale.md)
        return 0
    run = {k: metrics.pop(k) for k in RUN_KEYS if k in metrics}
    run.pop("last", None)  # the last iteration's scalars are in the dvclive folder
    write_json(a.metrics, metrics)
    b, t = metrics["baseline"], metrics["trained"]
    print(f"train_gmt: {run}; episode {b['episode_length_s']:.2f} s -> {t['episode_length_s']:.2f} s, MPJPE "
          f"{b['mpjpe_m']:.3f} -> {t['mpjpe_m']:.3f} m, falls/s {b['falls_per_s']:.2f} -> {t['falls_per_s']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
