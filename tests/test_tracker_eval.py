"""Honest tracking evaluation (clips run to their end), unlabeled clips, the residual action origin and the
physical std floor of the feature normalization."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from test_gmt_env import clips, train_files  # noqa: F401 (pytest fixtures)

from phygile.data.motion import write_motions
from phygile.data.synth.library import generate_clip
from phygile.features import layout as L
from phygile.features.stats import STD_FLOORS, compute_stats
from phygile.gmt import GMTConfig, MotionLibrary
from phygile.gmt.env import TrackingEnv
from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_tracking, markdown_table, zero_action_policy
from phygile.gmt.train import select_clip_ids
from phygile.sim.randomization import DomainRandConfig


def test_std_floor_is_physical_per_block():
    x = np.zeros((100, L.DIM))
    x[:, L.SLICES["root_angvel"]] = 1e-5 * np.random.default_rng(0).standard_normal((100, 3))  # "never rolls"
    stats = compute_stats(x)
    for name, floor in STD_FLOORS.items():
        assert np.all(stats.std[L.SLICES[name]] == floor), name
    real = np.zeros(L.DIM)
    real[L.SLICES["root_angvel"]] = 2.0  # an ordinary 2 rad/s turn of real motion
    assert np.abs(stats.normalize(real)).max() == pytest.approx(2.0 / 0.05)  # not 2 / 1e-6
    assert np.all(stats.std[L.SLICES["rot6d"]] == 1.0) and np.all(stats.mean[L.SLICES["rot6d"]] == 0.0)


def test_select_clip_ids_adds_unlabeled_clips(train_files, tmp_path):  # noqa: F811
    _motions, difficulty, features = train_files
    index = pd.read_parquet(features / "clips.parquet")
    extra = pd.concat([index, pd.DataFrame({"clip_id": ["real_0", "real_1"], "split": ["train", "test"]})])
    f = tmp_path / "features"
    f.mkdir()
    extra.to_parquet(f / "clips.parquet")
    assert select_clip_ids(difficulty, (1,), (11, 12), f, "train") == ["stand_0", "wave_0"]
    assert select_clip_ids(difficulty, (1,), (11, 12), f, "train", include_unlabeled=True) == [
        "real_0", "stand_0", "wave_0"]
    assert select_clip_ids(difficulty, None, (), f, "test", include_unlabeled=True) == ["real_1", "stand_test"]
    with pytest.raises(ValueError, match="needs features_dir"):
        select_clip_ids(difficulty, None, (), None, None, include_unlabeled=True)


def test_reference_action_origin_puts_zero_action_on_the_next_reference_frame(robot, clips):  # noqa: F811
    lib = MotionLibrary(robot, clips)
    env = TrackingEnv(robot, lib, GMTConfig(), 3, DomainRandConfig(enabled=False), nthread=1,
                      action_origin="reference")
    for _ in range(3):
        nxt = lib.frames(env.clip, env.frame + 1).joint_pos  # fps 50 = control rate: one frame per step
        assert torch.allclose(env.targets(torch.zeros(3, 29)), nxt + env.joint_offset)
        env.step(torch.zeros(3, 29))
    default = TrackingEnv(robot, lib, GMTConfig(), 3, DomainRandConfig(enabled=False), nthread=1)
    assert torch.equal(default.targets(torch.zeros(3, 29)), default.default_targets)
    with pytest.raises(ValueError, match="action_origin"):
        TrackingEnv(robot, lib, GMTConfig(), 1, DomainRandConfig(), nthread=1, action_origin="ref")


@pytest.fixture(scope="module")
def long_files(robot, tmp_path_factory):
    """A 12 s standing clip (longer than the 10 s training episode) and an unlabeled 3 s clip, both in test."""
    rng = np.random.default_rng(3)
    stand, _ = generate_clip("stand", rng, robot, 30.0, 12.0, cid="stand_long")
    real, _ = generate_clip("wave", rng, robot, 30.0, 3.0, cid="mocap_0")
    d = tmp_path_factory.mktemp("long")
    write_motions(d / "motions.parquet", [stand, real])
    pd.DataFrame({"clip_id": ["stand_long"], "level": [1], "excluded": [False]}).to_parquet(d / "difficulty.parquet")
    (d / "features").mkdir()
    pd.DataFrame({"clip_id": ["stand_long", "mocap_0"], "split": ["test", "test"]}).to_parquet(
        d / "features" / "clips.parquet")
    return d


def test_clips_run_to_their_end_and_unlabeled_clips_get_a_row(robot, long_files):
    d = long_files
    lenient = replace(GMTConfig().terminations, root_z_threshold=10.0, anchor_gravity_threshold=10.0,
                      ee_z_threshold=10.0)
    gmt = replace(GMTConfig(), terminations=lenient)  # no failure can end a clip: only its end does
    cfg = TrackingEvalConfig(mcap_clips=0, nthread=1)
    res = evaluate_tracking(cfg, gmt, DomainRandConfig(), robot, {"zero_action": zero_action_policy},
                            d / "motions.parquet", d / "difficulty.parquet", d / "features")
    rows = res["zero_action"]["per_clip"]
    assert rows["stand_long"]["end"] == "completed" and rows["stand_long"]["success"]
    assert rows["stand_long"]["failure"] is None
    assert rows["stand_long"]["tracked_s"] == pytest.approx(12.0, abs=0.021)  # not cut at the 10 s time-out
    assert rows["stand_long"]["tracked_fraction"] == pytest.approx(1.0)
    assert set(res["zero_action"]["per_level"]) == {"1", "unlabeled"}
    assert res["zero_action"]["per_level"]["unlabeled"]["num_clips"] == 1
    table = markdown_table(res, {"zero_action": "Zero action"})
    assert "| Zero action | unlabeled | 1 | 100.0 (20.7–100.0) |" in table and "Survival (s)" in table  # Wilson 95 %
    strict = TrackingEvalConfig(mcap_clips=0, nthread=1, unlabeled=False)
    res2 = evaluate_tracking(strict, gmt, DomainRandConfig(), robot, {"zero_action": zero_action_policy},
                             d / "motions.parquet", d / "difficulty.parquet", d / "features")
    assert res2["num_clips"] == 1


def test_failure_record_names_the_body_furthest_off_and_the_line_counts_by_side():
    from phygile.gmt.evaluate import failure_line, failure_record

    ees = ("left_ankle", "right_ankle", "left_wrist", "right_wrist")
    names = {"root_z": "pelvis", "anchor_ori": "torso_link"}
    f = failure_record("ee_z", -0.21, [0.05, -0.1, -0.34, -0.31], ees, names)
    assert f == {"reason": "ee_z", "body": "left_wrist", "height_offset_m": -0.34, "pelvis_height_offset_m": -0.21}
    assert failure_record("ee_z", 0.0, [0.31, 0.0, -0.2, 0.0], ees, names)["body"] == "left_ankle"
    assert failure_record("root_z", -0.35, [0.0] * 4, ees, names)["height_offset_m"] == -0.35
    tilt = failure_record("anchor_ori", -0.05, [0.0] * 4, ees, names)
    assert tilt["body"] == "torso_link" and tilt["height_offset_m"] is None
    a = {"num_clips": 5, "failure_bodies": {"left_wrist below": 1, "pelvis below": 2, "torso_link": 1},
         "pelvis_height_offset_at_failure_m": -0.214}
    assert failure_line("GMT", a) == "GMT: 4 of 5 clips — pelvis below 2, left_wrist below 1, torso_link 1; pelvis -0.21 m"
    assert failure_line("GMT", {"num_clips": 5, "failure_bodies": {}}) == ""
