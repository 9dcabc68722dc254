"""DVC stage ``train_evaluator``: the contrastive text–motion evaluator behind FID / R-precision / MM-Dist.

Params: ``evaluator`` (``seed`` and ``model`` inside). Timings are printed, kept out of the DVC metrics.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.eval.train_evaluator import TrainEvaluatorConfig, train_evaluator

RUN_KEYS = ("train_seconds", "steps_per_second", "resumed_from")  # printed: they differ between runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--out", default="models/evaluator")
    ap.add_argument("--metrics", default="metrics/evaluator.json")
    ap.add_argument("--live", default="dvclive/train_evaluator")
    a = ap.parse_args(argv)
    p = dict(section(load_params(a.params), "evaluator"))
    seed = int(p.pop("seed", 0))
    cfg = TrainEvaluatorConfig.from_params(p)
    metrics = train_evaluator(cfg, None, a.motions, a.features, a.out, seed=seed, live_dir=a.live)
    timing = {k: metrics.pop(k) for k in RUN_KEYS if k in metrics}
    write_json(a.metrics, metrics)
    print(f"train_evaluator: test R@3 {metrics.get('test', {}).get('top3', float('nan')):.3f} ({timing})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
