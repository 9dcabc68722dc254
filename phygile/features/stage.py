"""Stage ``features``: motions.parquet → 262-D feature dataset + block-wise stats (train split only)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.progress import progress
from phygile.data.motion import read_motions
from phygile.features.dataset import assign_split, write_feature_dataset
from phygile.features.extract import FeatureConfig, extract_features
from phygile.features.stats import compute_stats
from phygile.robot.g1 import G1


def run_features(p: dict[str, Any], robot: G1, motions: Path, out_dir: Path, stats_path: Path) -> dict[str, Any]:
    p = dict(p)
    ratios = p.pop("split", {"train": 0.8, "val": 0.1, "test": 0.1})
    salt = p.pop("split_salt", "phygile")
    cfg = FeatureConfig.from_params(p)
    clips = read_motions(motions)
    feats: dict[str, np.ndarray] = {}
    meta: dict[str, dict[str, Any]] = {}
    for clip in progress(clips, desc="features", unit="clip"):
        if abs(clip.fps - cfg.fps) > 1e-6:
            raise ValueError(f"{motions}: clip {clip.clip_id} is at {clip.fps} fps, features.fps is {cfg.fps}: "
                             "rerun ingest (it resamples to features.fps)")
        feats[clip.clip_id] = extract_features(robot, clip, cfg)
        meta[clip.clip_id] = {"fps": clip.fps, "num_captions": len(clip.captions)}
    split = {cid: assign_split(cid, ratios, salt) for cid in feats}
    train = [f for cid, f in feats.items() if split[cid] == "train"]
    if not train:
        raise ValueError("features: the train split is empty (too few clips for the split ratios?)")
    stats = compute_stats(np.concatenate(train))
    write_feature_dataset(out_dir, feats, meta, fps=cfg.fps, ratios=ratios, salt=salt)
    stats.save(stats_path)
    counts = {s: sum(v == s for v in split.values()) for s in ratios}
    return {"clips": len(clips), "frames": int(sum(len(f) for f in feats.values())), "split_clips": counts}
