"""DVC stage ``finetune_gen``: fine-tuning the generator on the motions the fine-tuned tracker executed in the
generate–simulate–select loop (issue #11, item 3b; :mod:`phygile.finetune.generator` says how the paper is read).

Params: ``finetune_gen``, ``perform``, ``features``, ``gmt``, ``robot``. ``<out>/ckpt.pt`` persists; a killed run
resumes after its last checkpoint.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.features.extract import FeatureConfig
from phygile.finetune.generator import FinetuneGenConfig, finetune_generator
from phygile.finetune.horizon import PerformConfig
from phygile.gmt.config import GMTConfig
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--generator", default="models/gen/ours", help="the trained generator (train_diffusion@ours)")
    ap.add_argument("--policy", default="models/gmt_ft/policy.pt", help="the tracker that executes (finetune_gmt)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--asfo", default="data/processed/asfo.parquet")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--out", default="models/gen/ours_ft")
    ap.add_argument("--live", default=None, help="dvclive folder")
    ap.add_argument("--metrics", default="metrics/finetune_gen.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    fcfg = {k: v for k, v in section(params, "features").items() if k not in ("split", "split_salt")}
    metrics = finetune_generator(
        FinetuneGenConfig.from_params(section(params, "finetune_gen")),
        PerformConfig.from_params(section(params, "perform")), FeatureConfig.from_params(fcfg),
        GMTConfig.from_params(section(params, "gmt")), G1(G1Config.from_params(params.get("robot"))),
        a.generator, a.policy, a.motions, a.difficulty, a.asfo, a.features, a.out, live_dir=a.live)
    run_s, resumed = metrics.pop("run_time_s"), metrics.pop("resumed")  # printed, not DVC metrics
    write_json(a.metrics, metrics)
    for r in metrics["rounds"]:
        print(f"finetune_gen: round {r['round']}: {r['executed']:.2f} of {r['prompts']} prompts executed, "
              f"{r['kept_clips']} motions kept ({r['kept_s']:.1f} s), {r['trained_steps']} steps")
    print(f"finetune_gen: val x0 MSE {metrics['val_x0_mse_before']} -> {metrics['val_x0_mse_after']}; "
          f"{'resumed, ' if resumed else ''}{run_s:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
