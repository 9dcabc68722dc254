"""DVC stage ``eval_generation``: the paper's generation table (FID, R-precision, MM-Dist, Diversity,
MModality, physical metrics) for GT and each ``--model NAME=DIR``, mean ± std over seeds.

Params: ``eval_generation``, ``robot``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.core.io import write_json, write_text
from phygile.core.params import load_params, section
from phygile.eval.generation import EvalGenConfig, evaluate_generation, markdown_table
from phygile.robot import G1, G1Config

LABELS = {"GT": "GT (test set)", "ours": "Ours", "no_tpmoe": "Ours w/o TP-MoE",
          "mocap": "Real mocap (uncaptioned clips, physics only)"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--evaluator", default="models/evaluator/evaluator.pt")
    ap.add_argument("--model", action="append", default=[], help="NAME=DIR of a generator (repeatable)")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--metrics", default="metrics/generation.json")
    ap.add_argument("--table", default="metrics/generation.md")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = EvalGenConfig.from_params(section(params, "eval_generation"))
    models = {name: Path(path) for name, path in (m.split("=", 1) for m in a.model)}
    result = evaluate_generation(cfg, G1(G1Config.from_params(params.get("robot"))), Path(a.evaluator), models,
                                 Path(a.features), Path(a.motions))
    write_json(a.metrics, result)
    table = markdown_table(result, LABELS)
    write_text(a.table, "# Motion generation (test split)\n\n" + table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
