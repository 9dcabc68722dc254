"""DVC stage ``ablation_table`` (stages/ablation/dvc.yaml): the tracker ablation's table from the variants'
metrics files (paper, Table "Quantitative evaluation on General Motion Tracking"; :mod:`phygile.gmt.ablation`).

Params: ``ablate_gmt``. Writes the markdown table and a JSON summary: each variant's overall figures and whether
the paper's ordering (success rising from PhyGile-C to PhyGile) holds.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from phygile.core.io import write_json, write_text
from phygile.core.params import load_params, section
from phygile.gmt.ablation import AblationConfig, ablation_table, ordering, summary

#: the paper's claimed order of success (the variants of params.yaml with these names)
PAPER_ORDER = ["c", "cf", "cfm", "phygile"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--results", default="metrics/ablation", help="folder of <variant>.json")
    ap.add_argument("--table", default="metrics/tracking_ablation.md")
    ap.add_argument("--metrics", default="metrics/tracking_ablation.json")
    a = ap.parse_args(argv)
    abl = AblationConfig.from_params(section(load_params(a.params), "ablate_gmt"))
    results, labels = {}, {}
    for name, v in abl.variants.items():
        path = Path(a.results) / f"{name}.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no results of variant {name!r} (run stage ablate_gmt@{name})")
        results[name] = json.loads(path.read_text(encoding="utf-8"))["tracking"]
        labels[name] = v.label
    table = ablation_table(results, labels)
    write_json(a.metrics, {"split": abl.split, "variants": summary(results),
                           "paper_ordering": ordering(results, [n for n in PAPER_ORDER if n in results])})
    write_text(a.table, table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
