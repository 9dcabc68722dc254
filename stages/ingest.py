"""DVC stage ``ingest``: read, validate and resample every motion source into ``motions.parquet``.

Params: ``ingest``, ``features.fps`` (the common frame rate), ``robot``. A bad file is rejected with its
place (line / frame / key) in the report; the stage fails only when no clip survives.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.data.ingest import IngestConfig, IngestError, ingest
from phygile.data.motion import write_motions
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--out", default="data/processed/motions.parquet")
    ap.add_argument("--report", default="data/processed/ingest_report.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = IngestConfig.from_params(section(params, "ingest"), fps=section(params, "features")["fps"])
    try:
        res = ingest(cfg, G1(G1Config.from_params(params.get("robot"))))
    except IngestError as e:
        print(str(e), file=sys.stderr)
        return 2
    write_motions(a.out, res.clips)
    write_json(a.report, res.report)
    r = res.report
    print(f"ingest: {r['clips']} clips ({r['subclips']} sub-clips, {r['total_seconds']:.0f} s) from "
          f"{r['accepted_files']} files; {len(r['rejected'])} rejected, {len(r['warnings'])} warnings -> {a.report}")
    for rej in r["rejected"][:20]:
        print(f"  rejected {rej['file']}: {rej['where']}: {rej['reason']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
