"""DVC stage ``label``: 12-level motor-difficulty labels (offline lexicon + MiniLM, or an LLM server).

Params: ``label``. ``--manifest`` (the procedural library's ground truth) feeds the accuracy metrics; each
``label.human_eval`` set (a missing file is an error) is reported as its own entry of ``metrics/label.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.label.config import LabelParams
from phygile.label.stage import run_label


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--manifest", default="data/raw/synth/manifest.json", help="ground truth for the accuracy")
    ap.add_argument("--out", default="data/processed/difficulty.parquet")
    ap.add_argument("--metrics", default="metrics/label.json")
    a = ap.parse_args(argv)
    p = section(load_params(a.params), "label")
    LabelParams.from_params(p)  # keys, types and ranges, before any work
    metrics = run_label(p, Path(a.motions), Path(a.manifest) if a.manifest else None, Path(a.out))
    write_json(a.metrics, metrics)
    lib = metrics.get("library", {})
    human = ", ".join(f"{name} exact {metrics[name]['exact']:.3f} (±1 {metrics[name]['within_1']:.3f}, n {metrics[name]['n']})"
                      for name in p.get("human_eval") or {})
    print(f"label [{metrics['backend']}]: {metrics['clips']} clips, {metrics['excluded']} excluded, library exact "
          f"{lib.get('exact', float('nan')):.3f} (±1 {lib.get('within_1', float('nan')):.3f}); {human or 'no human sets'}; "
          f"fallbacks {metrics['fallbacks']} {metrics['fallback_reasons']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
