"""Determinism: every trainer, run twice with the same seed and a tiny budget, writes identical weights.

(What keeps ``dvc repro`` byte-stable.) One test per trainer: the text-to-motion generator
(:mod:`phygile.gen.train`), the contrastive evaluator (:mod:`phygile.eval.train_evaluator`) and the PPO motion
tracker (:mod:`phygile.gmt.train`, 4 envs, 2 iterations). A different seed must change the weights, so the
equality is not that of an untrained model.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from phygile.core.rotations import quat_from_axis_angle, quat_mul
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.features.dataset import assign_split, write_feature_dataset
from phygile.features.extract import extract_features
from phygile.features.stats import compute_stats
from phygile.robot import G1

FPS = 30.0
CAPTIONS = {"walk": ["a person walks forward", "someone walks ahead"],
            "turn": ["a person turns around in place", "someone spins on the spot"],
            "wave": ["a person waves the right hand", "someone waves"]}


def _clip(robot: G1, rng: np.random.Generator, kind: str, clip_id: str, seconds: float) -> MotionClip:
    """A smooth captioned clip: walk forward, turn in place or wave the right arm."""
    t = np.arange(round(seconds * FPS)) / FPS
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    dof = np.tile(robot.default_dof, (t.size, 1)) + 0.1 * np.sin(2 * np.pi * 0.8 * t[:, None] + np.arange(29))
    if kind == "wave":
        dof[:, 22] = np.sin(2 * np.pi * 1.5 * t)
    psi = rng.uniform(-np.pi, np.pi) + (1.2 if kind == "turn" else 0.0) * t
    step = np.stack([np.cos(psi), np.sin(psi)], -1) * (1.0 if kind == "walk" else 0.0) / FPS
    pos = np.concatenate([np.cumsum(step, axis=0), 0.76 + 0.01 * np.sin(4 * t)[:, None]], axis=1)
    quat = quat_mul(quat_from_axis_angle(np.array([0.0, 0, 1]), psi),
                    quat_from_axis_angle(np.array([0.0, 1, 0]), 0.05 * np.sin(3 * t)))
    return MotionClip(clip_id, FPS, pos, quat, np.clip(dof, lo, hi), captions=[Caption(c) for c in CAPTIONS[kind]])


@pytest.fixture(scope="module")
def dataset(robot, tmp_path_factory) -> dict[str, Path]:
    """12 captioned clips: motions.parquet, the feature dataset and its stats (train split)."""
    rng = np.random.default_rng(11)
    root = tmp_path_factory.mktemp("determinism")
    clips = [_clip(robot, rng, list(CAPTIONS)[i % 3], f"d{i:02d}", rng.uniform(1.5, 2.2)) for i in range(12)]
    write_motions(root / "motions.parquet", clips)
    feats = {c.clip_id: extract_features(robot, c) for c in clips}
    write_feature_dataset(root / "features", feats)
    train = [feats[c.clip_id] for c in clips if assign_split(c.clip_id) == "train"]
    assert len(train) >= 4
    compute_stats(train).save(root / "stats.json")
    return {"root": root, "motions": root / "motions.parquet", "features": root / "features",
            "stats": root / "stats.json"}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_generator_training_is_deterministic(dataset, tmp_path) -> None:
    from phygile.gen.config import GenConfig
    from phygile.gen.train import Paths, TrainConfig, train_generator

    gcfg = GenConfig(d_model=32, n_layers=1, n_heads=2, ffn_dim=64, moe_hidden=16, moe_experts=4, max_frames=120,
                     diffusion_steps=50)

    def run(name: str, seed: int) -> dict[str, torch.Tensor]:
        paths = Paths(dataset["features"], dataset["motions"], dataset["stats"], None, None, tmp_path / name)
        tcfg = TrainConfig(steps=4, batch_size=4, max_frames=30, ckpt_every=100, log_every=100, val_every=100,
                           warmup=2, threads=1, seed=seed)
        train_generator(tcfg, gcfg, paths, progress=False)
        return torch.load(tmp_path / name / "generator.pt", weights_only=True)

    a, b, c = run("a", 0), run("b", 0), run("c", 1)
    assert _same(a, b)
    assert not _same(a, c)


def test_evaluator_training_is_deterministic(dataset, tmp_path) -> None:
    from phygile.eval.evaluator import EvaluatorConfig
    from phygile.eval.train_evaluator import TrainEvaluatorConfig, train_evaluator

    cfg = TrainEvaluatorConfig(model=EvaluatorConfig(d_model=32, n_layers=1, n_heads=2, ff_dim=64, text_hidden=64,
                                                     d_emb=16, max_frames=30, window_stride=15, dropout=0.1),
                               steps=4, batch_size=4, warmup_steps=2, min_frames=20, ckpt_every=100, log_every=100,
                               eval_repeats=1)

    def run(name: str, seed: int) -> dict[str, torch.Tensor]:
        train_evaluator(cfg, None, dataset["motions"], dataset["features"], tmp_path / name, seed=seed, progress=False)
        return torch.load(tmp_path / name / "evaluator.pt", weights_only=True)

    a, b, c = run("a", 3), run("b", 3), run("c", 4)
    assert _same(a, b)
    assert not _same(a, c)


def test_tracker_training_is_deterministic(robot, dataset, tmp_path) -> None:
    from phygile.gmt import GMTConfig
    from phygile.gmt.train import GMTTrainConfig, train_gmt
    from phygile.sim.randomization import DomainRandConfig

    difficulty = dataset["root"] / "difficulty.parquet"
    ids = [f"d{i:02d}" for i in range(12)]
    pd.DataFrame({"clip_id": ids, "level": [1] * 12, "excluded": [False] * 12}).to_parquet(difficulty)
    cfg = GMTTrainConfig(num_envs=4, iterations=2, save_interval=1, num_steps_per_env=8, num_learning_epochs=1,
                         num_mini_batches=2, actor_hidden_dims=(32,), critic_hidden_dims=(32,), eval_steps=5,
                         nthread=1, max_clips=3, split=None)

    def run(name: str, seed: int) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
        out = tmp_path / name
        m = train_gmt(replace(cfg, seed=seed), GMTConfig(), DomainRandConfig(), robot, dataset["motions"], difficulty,
                      out)
        policy = torch.load(out / "policy.pt", weights_only=True)["actor_state_dict"]
        ckpt = torch.load(out / "checkpoints" / "model_1.pt", weights_only=True)
        return policy, ckpt["critic_state_dict"], m

    (pa, ca, ma), (pb, cb, mb), (pc, _, _) = run("a", 0), run("b", 0), run("c", 1)
    assert _same(pa, pb) and _same(ca, cb) and len(ca) > 0
    assert (ma["baseline"], ma["trained"], ma["last"]) == (mb["baseline"], mb["trained"], mb["last"])
    assert not _same(pa, pc)
