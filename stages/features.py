"""DVC stage ``features``: 262-D robot features, block-wise normalization stats, train/val/test split.

Params: ``features``, ``robot``. Outputs: the ``--out`` parquet folder and ``--stats`` JSON (train split).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.core.params import load_params, section
from phygile.features.stage import run_features
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--out", default="data/processed/features")
    ap.add_argument("--stats", default="data/processed/feature_stats.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    robot = G1(G1Config.from_params(params.get("robot")))
    summary = run_features(section(params, "features"), robot, Path(a.motions), Path(a.out), Path(a.stats))
    print(f"features: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
