"""DVC stage ``ablate_gmt@<variant>`` (stages/ablation/dvc.yaml): one row of the tracker ablation (paper, Table
"Quantitative evaluation on General Motion Tracking") — the variant's Stage II (global soft post-training),
resumed from the last checkpoint of ``ablate_gmt_stage_one@<variant>`` (nothing left to train for a variant
without Stage II), then ``eval_tracking``'s protocol on ``ablate_gmt.split`` (no MCAP).

Params: ``ablate_gmt``, ``train_gmt``, ``gmt``, ``domain_rand``, ``eval_tracking``, ``robot``. Checkpoints persist
in ``<out>/checkpoints``, seeded from Stage I's (``phygile.gmt.resume.continue_from``): a killed Stage II resumes
from its last one, a new Stage I starts it afresh.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from phygile.core.distributed import Ranks, barrier
from phygile.core.io import write_json
from phygile.core.params import load_params, section
from phygile.gmt.ablation import TRAIN_KEYS, variant_setup
from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_policy_file, load_eval_clips
from phygile.gmt.resume import continue_from
from phygile.gmt.train import stage_one_config, train_gmt
from phygile.viz.routing import routing_heatmap
from phygile.viz.sheet import save_png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--variant", required=True, help="a key of ablate_gmt.variants")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--features", default="data/processed/features", help="for the train/val/test split")
    ap.add_argument("--stage-one", required=True, help="ablate_gmt_stage_one's folder (checkpoints, live)")
    ap.add_argument("--out", required=True, help="the variant's model folder (checkpoints, policy.pt)")
    ap.add_argument("--live", default=None, help="dvclive folder")
    ap.add_argument("--metrics", required=True, help="the variant's metrics file")
    ap.add_argument("--routing", default=None, help="PNG of the per-level expert utilization (an MLP: one column)")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    v = variant_setup(params, a.variant)
    abl, cfg, gmt_cfg, dr_cfg, robot = v.ablation, v.train, v.gmt, v.domain_rand, v.robot
    eval_cfg = replace(TrackingEvalConfig.from_params(section(params, "eval_tracking")), split=abl.split,
                       mcap_clips=0)
    if Ranks.from_env().is_main:  # Stage II starts from Stage I's last checkpoint (and curves)
        live = None if a.live is None else (f"{a.stage_one}/live", a.live)
        continue_from(a.stage_one, a.out, stage_one_config(cfg).iterations - 1, live)
    barrier()
    train = train_gmt(cfg, gmt_cfg, dr_cfg, robot, a.motions, a.difficulty, a.out, live_dir=a.live,
                      features_dir=a.features)
    if not Ranks.from_env().is_main:
        return 0
    print(f"ablate_gmt@{a.variant}: trained {train.get('iterations_run')} iterations in "
          f"{train.get('train_time_s', 0.0) / 60:.1f} min")
    clips, levels = load_eval_clips(eval_cfg, a.motions, a.difficulty, a.features)
    result, _, table = evaluate_policy_file(eval_cfg, gmt_cfg, dr_cfg, robot, f"{a.out}/policy.pt", clips, levels)
    label = abl.variants[a.variant].label
    if a.routing:
        if "routing" in train:
            use, title = train["routing"]["utilization"], f"{label}: routing weight per level (%)"
        else:  # one network: every level goes to it
            use = {("0" if lv == "unlabeled" else lv): [1.0] for lv in result["trained"]["per_level"]}
            title = f"{label}: one network, no routing"
        save_png(a.routing, routing_heatmap(use, title))
    write_json(a.metrics, {"variant": a.variant, "label": label,
                           "overrides": abl.variants[a.variant].train_gmt, "iterations": cfg.iterations,
                           "tracking": result, "train": {k: train[k] for k in TRAIN_KEYS if k in train}})
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
