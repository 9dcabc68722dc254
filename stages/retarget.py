"""DVC stage ``retarget``: human motion (BVH, joint positions) → G1 clips that ``ingest`` reads.

Params: ``retarget`` (sources with joint map / units / up axis, solver, clean-up, quality gate), ``robot``.
Outputs: the clip folder (mjlab npz + CSV + captions), the per-clip report, ``metrics/retarget.json`` (summary)
and ``metrics/retarget.md`` (per-clip table).
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json, write_text
from phygile.core.params import load_params
from phygile.retarget.stage import RetargetConfig, report_table, run_retarget
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--out", default="data/processed/retarget")
    ap.add_argument("--report", default="data/processed/retarget_report.json")
    ap.add_argument("--metrics", default="metrics/retarget.json")
    ap.add_argument("--table", default="metrics/retarget.md")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = RetargetConfig.from_params(params.get("retarget"))
    report = run_retarget(cfg, G1(G1Config.from_params(params.get("robot"))), a.out)
    timing = report.pop("timing")  # printed, never written: the outputs are the same bytes on every run
    write_json(a.report, report)
    write_json(a.metrics, {"accepted": report["accepted"], "rejected": len(report["rejected"]), **report["summary"]})
    write_text(a.table, report_table(report))
    s = report["summary"]
    print(f"retarget: {report['accepted']} clips accepted ({s['seconds']} s), {len(report['rejected'])} rejected; "
          f"keypoint error {s['keypoint_error_mm']} mm, skating {s['skating']} (input {s['input_skating']}), "
          f"{timing['frames'] / max(timing['solve_seconds'], 1e-9):.0f} frames/s -> {a.out}")
    for r in report["rejected"]:
        print(f"  rejected {r['file']}: {r.get('where', '')}: {r['reason']}", file=sys.stderr)
    if cfg.sources and not report["accepted"]:
        print("retarget: no clip accepted", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
