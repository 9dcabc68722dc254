"""DVC stage ``export_onnx``: ``policy.pt`` → ONNX (observation normalizer baked in) for 50 Hz deployment.

Fails, writing nothing, if the ONNX outputs differ from torch by ≥ 1e-5 on observations in the trained
normalizer's range.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.gmt.export import export_policy_file


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", default="models/gmt/policy.pt")
    ap.add_argument("--out", default="models/gmt/policy.onnx")
    ap.add_argument("--metrics", default="metrics/export_onnx.json")
    a = ap.parse_args(argv)
    metrics = export_policy_file(a.policy, a.out)
    write_json(a.metrics, metrics)
    print(f"export_onnx: {a.out} (obs {metrics['obs_dim']}, parity {metrics['parity_max_abs']:.1e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
