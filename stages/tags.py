"""DVC stage ``tags``: ASFO action tags, oversampling multipliers r_j and mirror probabilities p_mir.

Params: ``tags``. Outputs: ``--out`` parquet, ``--stats`` JSON and the ``--plot`` CSV (tag frequency).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.asfo.stage import run_tags
from phygile.core.params import load_params, section
from phygile.label.config import TagsParams


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--out", default="data/processed/asfo.parquet")
    ap.add_argument("--stats", default="data/processed/tag_stats.json")
    ap.add_argument("--plot", default="metrics/tag_frequency.csv")
    a = ap.parse_args(argv)
    p = section(load_params(a.params), "tags")
    TagsParams.from_params(p)  # keys, types and ranges, before any work
    summary = run_tags(p, Path(a.motions), Path(a.out), Path(a.stats), Path(a.plot))
    print(f"tags: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
