"""DVC stage ``eval_tracking``: MPJPE / MPJAE / MPJVE / success per level of the trained tracker vs the
zero action on the held-out split, with MCAP rollouts (paper, GMT evaluation table).

Params: ``eval_tracking``, ``gmt``, ``domain_rand``, ``robot``.
"""

from __future__ import annotations

import argparse
import sys

from phygile.core.io import write_json, write_text
from phygile.core.params import load_params, section
from phygile.gmt.config import GMTConfig
from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_policy_file, load_eval_clips
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--policy", default="models/gmt/policy.pt")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--rollouts", default="rollouts", help="folder for <policy>.mcap")
    ap.add_argument("--metrics", default="metrics/tracking.json")
    ap.add_argument("--clips", default="metrics/tracking_clips.json", help="per-clip results")
    ap.add_argument("--table", default="metrics/tracking.md")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = TrackingEvalConfig.from_params(section(params, "eval_tracking"))
    gmt_cfg = GMTConfig.from_params(section(params, "gmt"))
    dr_cfg = DomainRandConfig.from_params(section(params, "domain_rand"))
    robot = G1(G1Config.from_params(params.get("robot")))
    clips, levels = load_eval_clips(cfg, a.motions, a.difficulty, a.features)
    result, per_clip, table = evaluate_policy_file(cfg, gmt_cfg, dr_cfg, robot, a.policy, clips, levels,
                                                   rollout_dir=a.rollouts)
    write_json(a.clips, per_clip)
    write_json(a.metrics, result)
    write_text(a.table, table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
