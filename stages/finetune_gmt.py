"""DVC stage ``finetune_gmt``: PPO fine-tuning of the trained GMT on prefix-conditioned closed-loop rollouts of
the frozen generator (paper, "Closed-Loop Refinement and Diffusion Fine-tuning").

Params: ``finetune_gmt``, ``perform``, ``train_gmt`` (PPO and network settings), ``gmt``, ``domain_rand``,
``robot``. Round checkpoints persist in ``<out>/checkpoints``; a killed run resumes after its last round.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.finetune.horizon import PerformConfig
from phygile.finetune.tracker import FinetuneGMTConfig, finetune_gmt
from phygile.gmt.config import GMTConfig
from phygile.gmt.train import GMTTrainConfig
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--gmt", default="models/gmt", help="the trained tracker (train_gmt's folder)")
    ap.add_argument("--generator", default="models/gen/ours")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--out", default="models/gmt_ft")
    ap.add_argument("--live", default=None, help="dvclive folder")
    ap.add_argument("--metrics", default="metrics/finetune_gmt.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    metrics = finetune_gmt(
        FinetuneGMTConfig.from_params(section(params, "finetune_gmt")),
        GMTTrainConfig.from_params(section(params, "train_gmt")), GMTConfig.from_params(section(params, "gmt")),
        DomainRandConfig.from_params(section(params, "domain_rand")),
        PerformConfig.from_params(section(params, "perform")), G1(G1Config.from_params(params.get("robot"))),
        a.gmt, a.generator, a.motions, a.difficulty, a.features, a.out, live_dir=a.live)
    run_s = metrics.pop("run_time_s")  # printed, not a DVC metric (a resumed run writes the same file)
    write_json(a.metrics, metrics)
    for r in metrics["rounds"]:
        print(f"finetune_gmt: round {r['round']}: rollouts executed {r['rollout_success']:.2f} "
              f"({r['rollout_executed_s']:.2f} s, {r['rollout_tries']:.1f} candidates), PPO episode "
              f"{r['ppo_episode_length_s']:.2f} s")
    print(f"finetune_gmt: {run_s:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
