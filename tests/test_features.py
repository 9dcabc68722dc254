"""262-D features: layout, canonicalization, contacts, inverse round trip, stats, split, dataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phygile.core.rotations import quat_conj, quat_from_axis_angle, quat_log, quat_mul, quat_rotate, quat_yaw
from phygile.data.motion import MotionClip
from phygile.features import layout as L
from phygile.features.dataset import assign_split, load_split, write_feature_dataset
from phygile.features.extract import (
    FeatureConfig,
    body_fk,
    canonicalize,
    extract_features,
    point_positions,
    stance_offsets,
)
from phygile.features.inverse import features_to_motion
from phygile.features.stats import STD_FLOORS, FeatureStats, compute_stats
from phygile.robot import G1, JOINT_NAMES

FPS = 30.0
Z = np.array([0.0, 0.0, 1.0])
J = {n: i for i, n in enumerate(JOINT_NAMES)}


def synth_clip(robot: G1, rng: np.random.Generator, seconds: float = 10.0, clip_id: str = "synth") -> MotionClip:
    """Smooth plausible clip: sinusoidal joints within limits, turning walk with pitch/roll sway."""
    t = np.arange(round(seconds * FPS)) / FPS
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    amp = (hi - lo) / 2 * rng.uniform(0.1, 0.4, 29)
    dof = (lo + hi) / 2 + amp * np.sin(2 * np.pi * rng.uniform(0.2, 1.5, 29) * t[:, None] + rng.uniform(0, 6.3, 29))
    psi = rng.uniform(-np.pi, np.pi) + 0.4 * t + 0.3 * np.sin(0.7 * t)
    speed = 1.0 + 0.3 * np.sin(1.3 * t)
    step = np.stack([np.cos(psi), np.sin(psi)], -1) * speed[:, None] / FPS
    xy = rng.uniform(-5, 5, 2) + np.cumsum(step, axis=0)
    z = 0.76 + 0.02 * np.sin(2 * np.pi * 1.8 * t)
    pitch = 0.15 * np.sin(2 * np.pi * 0.5 * t)
    roll = 0.1 * np.sin(2 * np.pi * 0.9 * t + 1.0)
    quat = quat_mul(quat_from_axis_angle(Z, psi),
                    quat_mul(quat_from_axis_angle(np.array([0, 1.0, 0]), pitch),
                             quat_from_axis_angle(np.array([1.0, 0, 0]), roll)))
    return MotionClip(clip_id, FPS, np.concatenate([xy, z[:, None]], 1), quat, dof)


def stand_clip(robot: G1, n: int, root_xy: np.ndarray | None = None, lift: float = 0.0) -> MotionClip:
    """Zero joint pose with the soles on the floor (+ ``lift``); root xy per frame optional."""
    q = np.zeros((1, 36))
    q[0, 3] = 1.0
    q[0, 2] = 1.0
    xp, xm = body_fk(robot, q)
    sole = point_positions(robot, ["left_ankle_roll_link"], xp, xm)[0, 0, 2] - stance_offsets(robot)[1]
    pos = np.zeros((n, 3))
    pos[:, 2] = 1.0 - sole + lift
    if root_xy is not None:
        pos[:, :2] = root_xy
    quat = np.tile([1.0, 0, 0, 0], (n, 1))
    return MotionClip("stand", FPS, pos, quat, np.zeros((n, 29)))


# -- layout ------------------------------------------------------------------------------------

def test_layout_contiguous_and_complete() -> None:
    assert L.DIM == 262
    start = 0
    for b in L.BLOCKS:
        assert b.start == start and b.stop > b.start
        start = b.stop
    assert start == 262
    covered = np.zeros(262, int)
    for s in L.SLICES.values():
        covered[s] += 1
    assert np.all(covered == 1)
    assert L.DIM_MAP == {
        "root_angvel": (0, 3), "root_linvel": (3, 6), "root_height": (6, 7), "p_ric": (7, 43),
        "rot6d": (43, 217), "local_vel": (217, 256), "foot_contact": (256, 260), "hand_contact": (260, 262),
    }
    mask = L.normalized_mask()
    assert mask[:43].all() and mask[217:256].all() and not mask[43:217].any() and not mask[256:].any()


def test_config_unknown_key() -> None:
    assert FeatureConfig.from_params({"fps": 50}).fps == 50
    with pytest.raises(KeyError):
        FeatureConfig.from_params({"foot_hieght": 0.1})


# -- canonicalization ----------------------------------------------------------------------------

def test_canonicalize_frame0(robot: G1, rng: np.random.Generator) -> None:
    clip = synth_clip(robot, rng, seconds=2.0)
    pos, quat = canonicalize(clip.root_pos, clip.root_quat)
    assert abs(quat_yaw(quat[0])) < 1e-9
    np.testing.assert_allclose(pos[0, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(pos[:, 2], clip.root_pos[:, 2], atol=1e-12)
    # pitch/roll kept: the pelvis z-axis tilt angle is unchanged
    tilt = lambda q: quat_rotate(q, Z)[:, 2]  # noqa: E731
    np.testing.assert_allclose(tilt(quat), tilt(clip.root_quat), atol=1e-12)


def test_features_invariant_to_yaw_and_translation(robot: G1, rng: np.random.Generator) -> None:
    clip = synth_clip(robot, rng, seconds=3.0)
    yaw = quat_from_axis_angle(Z, rng.uniform(-np.pi, np.pi))
    shift = np.array([*rng.uniform(-20, 20, 2), 0.0])
    moved = MotionClip("m", FPS, quat_rotate(yaw, clip.root_pos) + shift,
                       quat_mul(np.broadcast_to(yaw, clip.root_quat.shape), clip.root_quat), clip.dof_pos)
    f0, f1 = extract_features(robot, clip), extract_features(robot, moved)
    assert f0.shape == (clip.num_frames, 262) and f0.dtype == np.float32
    np.testing.assert_allclose(f0, f1, atol=1e-5)
    # and the features are not trivially constant
    assert f0[:, L.ROOT_LINVEL].std() > 0.05 and f0[:, L.ROT6D].std() > 0.1


def test_velocity_conventions(robot: G1) -> None:
    n = 5
    xy = np.stack([np.arange(n) * 0.1, np.zeros(n)], -1)  # 3 m/s along +x
    f = extract_features(robot, stand_clip(robot, n, root_xy=xy))
    np.testing.assert_allclose(f[:, L.ROOT_LINVEL], np.tile([3.0, 0, 0], (n, 1)), atol=1e-5)
    np.testing.assert_allclose(f[:, L.LOCAL_VEL].reshape(n, 13, 3), np.broadcast_to([3.0, 0, 0], (n, 13, 3)), atol=1e-5)
    np.testing.assert_allclose(f[:, L.ROOT_ANGVEL], 0.0, atol=1e-6)
    one = extract_features(robot, stand_clip(robot, 1))
    assert one.shape == (1, 262) and np.all(one[:, L.ROOT_LINVEL] == 0) and np.all(one[:, L.LOCAL_VEL] == 0)


# -- contacts ------------------------------------------------------------------------------------

def test_stance_offsets_from_model(robot: G1) -> None:
    np.testing.assert_allclose(stance_offsets(robot), [0.035 + 0.017558, 0.035, 0.035 + 0.017558, 0.035], atol=1e-4)


def test_foot_contacts(robot: G1) -> None:
    planted = extract_features(robot, stand_clip(robot, 10))
    assert np.all(planted[:, L.FOOT_CONTACT] == 1) and np.all(planted[:, L.HAND_CONTACT] == 0)
    lifted = extract_features(robot, stand_clip(robot, 10, lift=0.10))
    assert np.all(lifted[:, L.FOOT_CONTACT] == 0)
    just_above = extract_features(robot, stand_clip(robot, 10, lift=0.04))
    assert np.all(just_above[:, L.FOOT_CONTACT] == 1)
    xy = np.stack([np.arange(10) * 0.5 / FPS, np.zeros(10)], -1)  # sliding 0.5 m/s at floor height
    sliding = extract_features(robot, stand_clip(robot, 10, root_xy=xy))
    assert np.all(sliding[:, L.FOOT_CONTACT] == 0)


def test_hand_contacts(robot: G1) -> None:
    # bent forward at the hips, arms down; the root is placed so the palms reach a given height
    n = 6
    th = 1.3
    qpos = np.zeros((n, 36))
    qpos[:, 3:7] = quat_from_axis_angle(np.array([0, 1.0, 0]), th)
    for name in ("left_hip_pitch_joint", "right_hip_pitch_joint"):
        qpos[:, 7 + J[name]] = -th
    for name in ("left_shoulder_pitch_joint", "right_shoulder_pitch_joint"):
        qpos[:, 7 + J[name]] = -0.5
    xp, xm = body_fk(robot, qpos[:1])
    palm0 = point_positions(robot, ["left_palm", "right_palm"], xp, xm)[0, :, 2].min()
    target = np.array([0.5, 0.3, 0.15, 0.08, 0.02, 0.02])  # lowest palm height per frame
    qpos[:, 2] = target - palm0
    clip = MotionClip("hand", FPS, qpos[:, :3], qpos[:, 3:7], qpos[:, 7:])
    f = extract_features(robot, clip)
    np.testing.assert_array_equal(f[:, L.HAND_CONTACT].min(axis=1), [0, 0, 0, 1, 1, 1])


# -- inverse -------------------------------------------------------------------------------------

def test_round_trip(robot: G1, rng: np.random.Generator) -> None:
    clip = synth_clip(robot, rng, seconds=10.0)
    feats = extract_features(robot, clip)
    pos, quat, dof = features_to_motion(robot, feats, FPS)
    cpos, cquat = canonicalize(clip.root_pos, clip.root_quat)
    assert np.abs(dof - clip.dof_pos).max() < 1e-3
    assert np.linalg.norm(pos - cpos, axis=1).max() < 0.01  # < 1 cm over 10 s
    ori = np.linalg.norm(quat_log(quat_mul(quat, quat_conj(cquat))), axis=1)
    assert ori.max() < 1e-3
    again = extract_features(robot, MotionClip("again", FPS, pos, quat, dof))
    np.testing.assert_allclose(again, feats, atol=1e-4)


def test_inverse_tolerates_noisy_6d(robot: G1, rng: np.random.Generator) -> None:
    clip = synth_clip(robot, rng, seconds=2.0)
    feats = extract_features(robot, clip)
    noisy = feats.copy()
    noisy[:, L.ROT6D] = noisy[:, L.ROT6D] * 1.05 + rng.normal(0, 1e-3, noisy[:, L.ROT6D].shape)
    _, quat, dof = features_to_motion(robot, noisy, FPS, clamp=True)
    assert np.all(np.isfinite(dof)) and np.abs(dof - clip.dof_pos).max() < 0.05
    assert np.all(dof >= robot.joint_limits[:, 0] - 1e-12) and np.all(dof <= robot.joint_limits[:, 1] + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-9)


# -- stats ---------------------------------------------------------------------------------------

def test_stats_normalize_inverse(tmp_path, rng: np.random.Generator) -> None:
    x = rng.normal(3.0, 2.0, (500, 262)).astype(np.float32)
    x[:, 6] = 0.79  # constant dim → std floor, stays finite
    st = compute_stats([x[:200], x[200:]])
    ref = compute_stats(x)
    np.testing.assert_allclose(st.mean, ref.mean, atol=1e-9)
    np.testing.assert_allclose(st.std, ref.std, atol=1e-9)
    mask = L.normalized_mask()
    np.testing.assert_allclose(st.mean[mask], x[:, mask].mean(0), atol=1e-4)
    assert np.all(st.mean[~mask] == 0) and np.all(st.std[~mask] == 1) and st.std[6] == STD_FLOORS["root_height"]
    z = st.normalize(x)
    np.testing.assert_array_equal(z[:, ~mask], x[:, ~mask])
    np.testing.assert_allclose(np.delete(z.std(0), 6)[np.delete(mask, 6)], 1.0, atol=1e-3)
    np.testing.assert_allclose(st.denormalize(z), x, atol=1e-4)
    zt = st.normalize(torch.from_numpy(x))
    assert isinstance(zt, torch.Tensor) and zt.dtype == torch.float32
    np.testing.assert_allclose(zt.numpy(), z, atol=1e-5)
    np.testing.assert_allclose(st.denormalize(zt).numpy(), x, atol=1e-4)
    st.save(tmp_path / "stats.json")
    back = FeatureStats.load(tmp_path / "stats.json")
    np.testing.assert_array_equal(back.mean, st.mean)
    np.testing.assert_array_equal(back.std, st.std)
    np.testing.assert_array_equal(back.normalized_dims, np.flatnonzero(mask))


# -- split and dataset ---------------------------------------------------------------------------

def test_split_deterministic_and_grouped() -> None:
    ids = [f"clip_{i:04d}" for i in range(2000)]
    splits = [assign_split(c) for c in ids]
    assert splits == [assign_split(c) for c in ids]
    frac = {s: splits.count(s) / len(ids) for s in ("train", "val", "test")}
    assert abs(frac["train"] - 0.8) < 0.04 and abs(frac["val"] - 0.1) < 0.03 and abs(frac["test"] - 0.1) < 0.03
    for c, s in zip(ids[:200], splits[:200], strict=True):
        assert all(assign_split(f"{c}#{k}") == s for k in range(5))
    assert [assign_split(c, salt="other") for c in ids] != splits
    assert assign_split("x", ratios={"train": 1.0, "val": 0.0, "test": 0.0}) == "train"
    with pytest.raises(ValueError):
        assign_split("x", ratios={"train": 0.5})


def test_dataset_round_trip(tmp_path, rng: np.random.Generator) -> None:
    feats = {f"c{i}#{k}": rng.normal(size=(int(rng.integers(1, 40)), 262)).astype(np.float32)
             for i in range(30) for k in range(2)}
    meta = {c: {"num_captions": i % 3} for i, c in enumerate(feats)}
    out = tmp_path / "features"
    counts = write_feature_dataset(out, feats, meta)
    assert sum(counts.values()) == sum(x.shape[0] for x in feats.values())
    seen: set[str] = set()
    for split in ("train", "val", "test"):
        frames, index = load_split(out, split)
        assert frames.dtype == np.float32 and frames.shape == (counts[split], 262)
        assert list(index["clip_id"]) == sorted(index["clip_id"])
        for row in index.itertuples():
            np.testing.assert_array_equal(frames[row.offset : row.offset + row.num_frames], feats[row.clip_id])
            assert row.split == split == assign_split(row.clip_id)
            assert row.num_captions == meta[row.clip_id]["num_captions"] and row.fps == 30.0
        parents = {c.split("#")[0] for c in index["clip_id"]}
        assert not parents & seen
        seen |= parents
    assert len(seen) == 30
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    write_feature_dataset(out, feats, meta)  # rewrite in place: atomic, byte-identical
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(before) == ["clips.parquet", "test.parquet", "train.parquet", "val.parquet"]


# -- mutation-testing follow-ups (issue #18) ------------------------------------------------------

def test_small_pieces_by_hand(robot: G1) -> None:
    from phygile.features.extract import canonicalize_clip, extract_features_batch, foot_contacts, forward_diff
    from phygile.features.inverse import features_to_clip

    x = np.array([0.0, 1.0, 3.0, 6.0, 10.0])[:, None]
    np.testing.assert_array_equal(forward_diff(x, 0.5)[:, 0], [2.0, 4.0, 6.0, 8.0, 8.0])  # last repeats the previous
    # two frames × two feet: speed is per foot and frame (the norm of its own x/y velocity)
    height = np.zeros((2, 2))
    vel = np.zeros((2, 2, 3))
    vel[0, 1] = [0.006, 0.008, 5.0]  # 1 cm/s horizontal (z ignored): not below 0.01
    vel[1, 0] = [0.003, 0.004, 0.0]  # 5 mm/s: still in contact
    cfg = FeatureConfig()
    np.testing.assert_array_equal(foot_contacts(height, vel, np.zeros(2), cfg), [[1, 0], [1, 1]])
    with pytest.raises(KeyError, match="features"):
        FeatureConfig.from_params({"fsp": 30})
    clip = stand_clip(robot, 4, root_xy=np.tile([2.0, -1.0], (4, 1)))
    clip.source, clip.captions = "src.csv", []
    can = canonicalize_clip(clip)
    np.testing.assert_allclose(can.root_pos[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(can.root_pos[:, 2], clip.root_pos[:, 2])
    assert can.source == "src.csv" and can.root_quat.shape == (4, 4) and can.fps == clip.fps
    other = stand_clip(robot, 3)
    other.clip_id = "other"
    batch = extract_features_batch(robot, [clip, other])
    assert list(batch) == ["stand", "other"] and batch["other"].shape == (3, 262)
    np.testing.assert_array_equal(batch["stand"], extract_features(robot, clip))
    with pytest.raises(ValueError, match="duplicate"):
        extract_features_batch(robot, [clip, clip])
    back = features_to_clip(robot, batch["stand"], FPS, clip_id="g")
    pos, quat, dof = features_to_motion(robot, batch["stand"], FPS)
    assert (back.clip_id, back.fps) == ("g", FPS)
    for a, b in ((back.root_pos, pos), (back.root_quat, quat), (back.dof_pos, dof)):
        np.testing.assert_array_equal(a, b)


def test_stats_file_round_trip(tmp_path, rng: np.random.Generator) -> None:
    import json

    x = rng.normal(0.0, 2.0, (40, 262))
    st = compute_stats(x)
    assert st.num_frames == 40
    st.save(tmp_path / "s.json")
    back = FeatureStats.load(tmp_path / "s.json")
    assert back.num_frames == 40 and back.layout_version == L.LAYOUT_VERSION
    np.testing.assert_array_equal(back.std, st.std)
    d = json.loads((tmp_path / "s.json").read_text())
    assert d["num_frames"] == 40
    del d["num_frames"]
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert FeatureStats.load(tmp_path / "old.json").num_frames == 0  # older files have no count
    d["layout_version"] = "g1-999/0"
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"bad\.json: layout version 'g1-999/0' != 'g1-262/1'"):
        FeatureStats.load(tmp_path / "bad.json")
    z = st.normalize(x.astype(np.float32))
    assert z.dtype == np.float32 and st.denormalize(z).dtype == np.float32


def test_split_rule_by_hand() -> None:
    import hashlib

    from phygile.features.dataset import hash_unit

    def u(key: str, salt: str = "phygile") -> float:  # sha256(salt + key), first 8 bytes big-endian / 2**64
        return int.from_bytes(hashlib.sha256((salt + key).encode()).digest()[:8], "big") / 2.0**64

    keys = [f"clip{i}" for i in range(200)]
    assert all(hash_unit(k) == u(k) for k in keys[:20])
    # buckets in canonical order train [0, 0.8), val [0.8, 0.9), test [0.9, 1), whatever the order of the keys given
    for k in keys:
        want = "train" if u(k) < 0.8 else "val" if u(k) < 0.9 else "test"
        assert assign_split(k) == want == assign_split(k, {"test": 0.1, "val": 0.1, "train": 0.8})
        assert assign_split(k + "#3") == want  # a sub-clip follows its parent


def test_dataset_edge_cases(tmp_path) -> None:
    feats = {"b": np.ones((3, 262), np.float32), "a": np.zeros((2, 262), np.float32)}
    write_feature_dataset(tmp_path / "f", feats, {"a": {"num_captions": 2}}, ratios={"train": 1.0, "val": 0.0,
                                                                                    "test": 0.0})
    x, index = load_split(tmp_path / "f", "val")  # an empty split
    assert x.shape == (0, 262) and x.dtype == np.float32 and len(index) == 0
    x, index = load_split(tmp_path / "f", "train")
    assert list(index["clip_id"]) == ["a", "b"] and list(index["offset"]) == [0, 2]
    assert list(index.index) == [0, 1] and "index" not in index.columns
    np.testing.assert_array_equal(x, np.concatenate([feats["a"], feats["b"]]))
    import pyarrow.parquet as pq

    clips = pq.read_table(tmp_path / "f" / "clips.parquet")
    assert str(clips.schema.field("num_frames").type) == "int32"
    assert clips.column("num_captions").to_pylist() == [2, None]  # meta for one clip only: the other is null


def test_features_stage(robot: G1, tmp_path, rng: np.random.Generator) -> None:
    import pyarrow.parquet as pq

    from phygile.data.motion import Caption, write_motions
    from phygile.features.dataset import load_clips
    from phygile.features.stage import run_features

    clips = []
    for i in range(10):
        c = synth_clip(robot, rng, seconds=0.5, clip_id=f"s{i}")
        c.captions = [Caption("a person walks")] * (i % 3)
        clips.append(c)
    write_motions(tmp_path / "m.parquet", clips)
    out, stats = tmp_path / "features", tmp_path / "stats.json"
    summary = run_features({}, robot, tmp_path / "m.parquet", out, stats)
    split = {c.clip_id: assign_split(c.clip_id) for c in clips}  # default ratios 0.8 / 0.1 / 0.1, salt "phygile"
    assert summary == {"clips": 10, "frames": 150,
                       "split_clips": {s: list(split.values()).count(s) for s in ("train", "val", "test")}}
    feats = {c.clip_id: extract_features(robot, c) for c in clips}
    train = np.concatenate([feats[c] for c in sorted(feats) if split[c] == "train"])
    np.testing.assert_allclose(FeatureStats.load(stats).mean, compute_stats(train).mean, atol=1e-9)
    index = load_clips(out).set_index("clip_id")
    assert index.loc["s4", "num_captions"] == 1 and index.loc["s5", "num_captions"] == 2
    assert (index["fps"] == FPS).all() and dict(index["split"]) == split
    assert list(index.columns) == ["split", "offset", "num_frames", "fps", "num_captions"]
    x, _ = load_split(out, "train")
    np.testing.assert_array_equal(x, train)
    assert pq.read_table(out / "clips.parquet").num_rows == 10
    slow = MotionClip("slow", 50.0, clips[0].root_pos, clips[0].root_quat, clips[0].dof_pos)
    write_motions(tmp_path / "bad.parquet", [slow])
    with pytest.raises(ValueError, match="rerun ingest"):
        run_features({}, robot, tmp_path / "bad.parquet", tmp_path / "f2", tmp_path / "s2.json")


def test_inverse_helpers_by_hand() -> None:
    from phygile.features.inverse import remove_yaw, twist_angle

    def rz(a: float) -> np.ndarray:
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])

    def ry(a: float) -> np.ndarray:
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]])

    np.testing.assert_allclose(remove_yaw(rz(0.7) @ ry(0.2)), ry(0.2), atol=1e-12)
    np.testing.assert_allclose(remove_yaw(np.stack([rz(-2.0) @ ry(-0.3), rz(3.0)])), np.stack([ry(-0.3), np.eye(3)]),
                               atol=1e-12)
    z = np.array([0.0, 0.0, 1.0])
    h = 0.25  # half of 0.5 rad
    assert twist_angle(np.array([np.cos(h), 0, 0, np.sin(h)]), z) == pytest.approx(0.5)
    assert twist_angle(-np.array([np.cos(h), 0, 0, np.sin(h)]), z) == pytest.approx(0.5)  # q and −q: same rotation
    assert twist_angle(np.array([-np.cos(h), 0, 0, np.sin(h)]), z) == pytest.approx(-0.5)  # a turn of 2π − 0.5
    assert twist_angle(np.array([0.0, 0, 0, 1.0]), z) == pytest.approx(np.pi)  # range (−π, π]: π itself stays
