"""Mirror map (robot), motion mirroring, caption/tag mirroring and the ASFO formulas."""

from __future__ import annotations

import numpy as np
import pytest

from phygile.asfo.mirror import mirror_captions, mirror_tags, mirror_text
from phygile.asfo.oversampling import asfo, oversampled_frequencies, round_half_up
from phygile.core.rotations import quat_to_mat, quat_yaw
from phygile.data.mirror import REFLECT, mirror_clip
from phygile.data.motion import Caption, MotionClip
from phygile.robot import JOINT_NAMES
from phygile.robot.kinematics import forward_kinematics


def random_clip(robot, rng, n=20, yaw_rate=0.5) -> MotionClip:
    lo, hi = robot.joint_limits.T
    dof = rng.uniform(lo, hi, size=(n, 29))
    t = np.arange(n) / 30
    yaw = 0.3 + yaw_rate * t
    tilt = 0.2 * np.sin(t)
    half = np.stack([yaw, tilt], -1) / 2
    qz = np.stack([np.cos(half[:, 0]), 0 * t, 0 * t, np.sin(half[:, 0])], -1)
    qx = np.stack([np.cos(half[:, 1]), np.sin(half[:, 1]), 0 * t, 0 * t], -1)
    from phygile.core.rotations import quat_mul

    quat = quat_mul(qz, qx)
    pos = np.stack([t, 0.3 + 0.2 * t, 0.75 + 0 * t], -1)
    return MotionClip("c", 30.0, pos, quat, dof)


def test_mirror_map_pairs(robot):
    perm, sign = robot.mirror_perm, robot.mirror_sign
    assert np.array_equal(perm[perm], np.arange(29))
    for i, j in enumerate(perm):
        a, b = JOINT_NAMES[i], JOINT_NAMES[j]
        assert a.replace("left_", "right_") == b or a.replace("right_", "left_") == b or a == b
        kind = a.split("_")[-2]
        assert sign[i] == (1.0 if kind == "pitch" or a.endswith("knee_joint") or a.endswith("elbow_joint") else -1.0)
    # mirrored joint limits are the counterpart's limits (after the sign flip)
    lim = robot.joint_limits
    mirrored = np.sort(lim[perm] * sign[:, None], axis=1)
    np.testing.assert_allclose(mirrored, lim, atol=1e-4)


def test_mirrored_fk_equals_reflected_fk(robot, rng):
    clip = random_clip(robot, rng)
    mir = mirror_clip(robot, clip)
    k0 = forward_kinematics(robot, clip.qpos)
    k1 = forward_kinematics(robot, mir.qpos)
    bp = robot.body_mirror_perm
    np.testing.assert_allclose(k1.xpos[:, bp], k0.xpos * REFLECT, atol=2e-4)
    s = np.diag(REFLECT)
    np.testing.assert_allclose(k1.xmat[:, bp], s @ k0.xmat @ s, atol=1e-3)


def test_mirror_is_involution_and_left_turn_becomes_right(robot, rng):
    clip = random_clip(robot, rng, yaw_rate=1.0)
    twice = mirror_clip(robot, mirror_clip(robot, clip))
    np.testing.assert_allclose(twice.qpos, clip.qpos, atol=1e-12)
    yaw = np.unwrap(quat_yaw(clip.root_quat))
    yaw_m = np.unwrap(quat_yaw(mirror_clip(robot, clip).root_quat))
    assert np.diff(yaw).mean() > 0 > np.diff(yaw_m).mean()
    np.testing.assert_allclose(quat_to_mat(mirror_clip(robot, clip).root_quat)[:, 2, 2],
                               quat_to_mat(clip.root_quat)[:, 2, 2], atol=1e-12)


def test_caption_and_tag_mirroring():
    assert mirror_text("Turns LEFT, then waves the Right hand clockwise") == \
        "Turns RIGHT, then waves the Left hand counterclockwise"
    assert mirror_text("lefty leftover") == "lefty leftover"
    caps = [Caption("kicks with the left leg", 0.0, 0.0)]
    assert mirror_captions(mirror_captions(caps)) == caps
    assert mirror_tags(["kick_left", "walk", "wave_right"]) == ["kick_right", "walk", "wave_left"]


def test_asfo_formulas():
    tags = {"a": ["walk"], "b": ["walk"], "c": ["walk"], "d": ["walk", "wave_right"], "e": ["kick_left"],
            "f": ["run"], "g": ["run"], "h": []}
    res = asfo(tags, rho_max=3, alpha=0.5)
    assert res.tag_freq == {"kick_left": 1, "run": 2, "walk": 4, "wave_right": 1}
    assert res.tau == 1.5  # median of [1, 1, 2, 4]
    assert res.rho == {"kick_left": 2, "run": 1, "walk": 1, "wave_right": 2}  # round(1.5/1)=2, 1.5/4→0 → floor 1
    assert res.r == {"a": 1, "b": 1, "c": 1, "d": 2, "e": 2, "f": 1, "g": 1, "h": 1}
    assert res.p_mir["d"] == 0.5 and res.p_mir["a"] == 0.0
    assert oversampled_frequencies(tags, res.r)["kick_left"] == 2
    capped = asfo({"x": ["rare"], **{f"c{i}": ["common"] for i in range(40)}, **{f"m{i}": ["mid"] for i in range(20)}},
                  rho_max=5, alpha=1.0)
    assert capped.rho["rare"] == 5 and capped.p_mir["x"] == 1.0
    assert round_half_up(2.5) == 3 and round_half_up(0.49) == 0
    with pytest.raises(ValueError):
        asfo({"a": []})


def test_feature_mirror_matches_motion_mirror(robot, rng):
    from phygile.features.extract import extract_features
    from phygile.features.mirror import mirror_features, mirror_map

    clip = random_clip(robot, rng, n=40, yaw_rate=0.8)
    clip.dof_pos = np.clip(robot.default_dof + 0.3 * np.sin(np.arange(40)[:, None] / 5 + np.arange(29)),
                           *robot.joint_limits.T)
    f = extract_features(robot, clip)
    fm = extract_features(robot, mirror_clip(robot, clip))
    np.testing.assert_allclose(mirror_features(f), fm, atol=2e-3)
    np.testing.assert_array_equal(mirror_features(mirror_features(f)), f)
    perm, _ = mirror_map()
    assert np.array_equal(np.sort(perm), np.arange(262))


def test_mirror_whole_sample(robot, rng):
    from phygile.asfo.mirror import Sample, maybe_mirror, mirror_sample
    from phygile.features.extract import extract_features

    clip = random_clip(robot, rng, n=30)
    clip.captions = [Caption("a person turns left and kicks with the right leg")]
    s = Sample(clip, extract_features(robot, clip), list(clip.captions), ["kick_right", "turn_left"])
    m = mirror_sample(robot, s)
    assert m.captions[0].text == "a person turns right and kicks with the left leg"
    assert m.clip.captions == m.captions and m.tags == ["kick_left", "turn_right"]
    foot = slice(256, 260)
    np.testing.assert_array_equal(m.features[:, foot], s.features[:, foot][:, [2, 3, 0, 1]])
    back = mirror_sample(robot, m)
    np.testing.assert_allclose(back.clip.qpos, s.clip.qpos, atol=1e-12)
    np.testing.assert_array_equal(back.features, s.features)
    assert back.captions == s.captions and back.tags == s.tags
    g = np.random.default_rng(0)
    assert maybe_mirror(robot, s, 0.0, g) is s and maybe_mirror(robot, s, 1.0, g).tags == m.tags
