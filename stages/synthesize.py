"""DVC stage ``synthesize``: the procedural G1 motion library (mjlab CSV + HumanML3D texts + manifest).

Params: ``synthesize``, ``robot``. Outputs: ``--out`` (replaced atomically) and the ``--metrics`` JSON.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.data.synth import SynthConfig, synthesize
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--out", default="data/raw/synth")
    ap.add_argument("--metrics", default="metrics/synth.json")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = SynthConfig.from_params(section(params, "synthesize"))
    robot = G1(G1Config.from_params(params.get("robot")))
    metrics = synthesize(cfg, robot, a.out)
    write_json(a.metrics, metrics)
    print(f"synthesize: {metrics.get('num_clips', 0)} clips -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
