"""DVC stage ``ablate_gmt_stage_one@<variant>`` (stages/ablation/dvc.yaml): the variant's training up to where its
Stage II (global soft post-training) begins — the level-wise curriculum of the paper's Stage I; the whole run for
a variant without Stage II. ``ablate_gmt@<variant>`` resumes from its last checkpoint.

Params: ``ablate_gmt``, ``train_gmt``, ``gmt``, ``domain_rand``, ``robot``. Writes ``<out>/checkpoints``
(persist: a killed run resumes; the checkpoints made before Stage II also serve new Stage II settings),
``<out>/policy.pt`` (the Stage I tracker), ``<out>/live`` (curves) and ``<out>/train.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.core.distributed import Ranks
from phygile.core.io import write_json
from phygile.core.params import load_params
from phygile.gmt.ablation import TRAIN_KEYS, variant_setup
from phygile.gmt.train import stage_one_config, train_gmt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--variant", required=True, help="a key of ablate_gmt.variants")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--features", default="data/processed/features", help="for the train/val/test split")
    ap.add_argument("--out", required=True, help="Stage I's folder (checkpoints, policy.pt, live, train.json)")
    a = ap.parse_args(argv)
    v = variant_setup(load_params(a.params), a.variant)
    cfg, out = stage_one_config(v.train), Path(a.out)
    train = train_gmt(cfg, v.gmt, v.domain_rand, v.robot, a.motions, a.difficulty, out, live_dir=out / "live",
                      features_dir=a.features)
    if not Ranks.from_env().is_main:
        return 0
    print(f"ablate_gmt_stage_one@{a.variant}: trained {train.get('iterations_run')} iterations in "
          f"{train.get('train_time_s', 0.0) / 60:.1f} min (to iteration {cfg.iterations})")
    write_json(out / "train.json", {"variant": a.variant, "iterations": cfg.iterations,
                                    "train": {k: train[k] for k in TRAIN_KEYS if k in train}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
