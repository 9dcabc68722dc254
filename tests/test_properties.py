"""Property-based tests (hypothesis): round trips and involutions that must hold for every valid input.

* features → inverse → features for random valid poses (joints within limits, any heading, moderate tilt);
* mirror ∘ mirror = identity on motions, 262-D features, caption text and tags (and mirroring commutes with
  feature extraction);
* the numpy (:mod:`phygile.core.rotations`) and torch (:mod:`phygile.core.rotations_torch`) quaternion helpers agree;
* resampling to the same fps is the identity, to an integer multiple keeps every source frame.

Each test draws few, small examples (``max_examples`` ≤ 40, clips of ≤ 8 frames) so the file runs in seconds.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from phygile.asfo.mirror import mirror_tags, mirror_text
from phygile.core import rotations as R
from phygile.core import rotations_torch as gm
from phygile.data.ingest import resample
from phygile.data.mirror import mirror_clip
from phygile.data.motion import MotionClip
from phygile.features.extract import canonicalize, extract_features
from phygile.features.inverse import features_to_motion
from phygile.features.mirror import mirror_features
from phygile.robot import G1

FPS = 30.0
ROBOT = G1()  # hypothesis re-runs the test body; a module-level robot avoids function-scoped fixtures
# under mutation testing (bench/mutate.py) a failing example is a kill: skip shrinking it, which costs seconds
PHASES = tuple(p for p in Phase if p not in (Phase.shrink, Phase.explain)) if os.environ.get("PHYGILE_MUTATION") \
    else tuple(Phase)
SETTINGS = settings(max_examples=25, deadline=None, database=None, phases=PHASES,
                    suppress_health_check=[HealthCheck.too_slow])
FAST = settings(max_examples=40, deadline=None, database=None, phases=PHASES)


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def poses(draw: st.DrawFn, min_frames: int = 3, max_frames: int = 8, z: tuple[float, float] = (0.5, 1.0)) -> MotionClip:
    """A short clip of valid poses: joints anywhere inside their limits (2 % margin), any start heading with per-frame
    turns below 0.8 rad, pitch / roll within ±0.4 rad, root steps up to 10 cm."""
    n = draw(st.integers(min_frames, max_frames))
    u = draw(hnp.arrays(np.float64, (n, 29), elements=_floats(0.02, 0.98)))
    lo, hi = ROBOT.joint_limits[:, 0], ROBOT.joint_limits[:, 1]
    dof = lo + u * (hi - lo)
    yaw0 = draw(_floats(-np.pi, np.pi))
    turns = draw(hnp.arrays(np.float64, (n,), elements=_floats(-0.8, 0.8)))
    tilt = draw(hnp.arrays(np.float64, (n, 2), elements=_floats(-0.4, 0.4)))
    yaw = yaw0 + np.cumsum(turns)
    quat = R.quat_mul(R.yaw_quat(yaw), R.quat_mul(R.quat_from_axis_angle(np.array([0.0, 1, 0]), tilt[:, 0]),
                                                  R.quat_from_axis_angle(np.array([1.0, 0, 0]), tilt[:, 1])))
    steps = draw(hnp.arrays(np.float64, (n, 2), elements=_floats(-0.1, 0.1)))
    height = draw(hnp.arrays(np.float64, (n,), elements=_floats(*z)))
    pos = np.concatenate([np.cumsum(steps, axis=0), height[:, None]], axis=1)
    return MotionClip("p", FPS, pos, quat, dof)


unit_quats = hnp.arrays(np.float64, (6, 4), elements=_floats(-1.0, 1.0)).filter(
    lambda q: bool((np.linalg.norm(q, axis=-1) > 0.1).all())).map(R.quat_normalize)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-invariant angle (rad) between unit quaternions."""
    return np.linalg.norm(R.quat_log(R.quat_mul(a, R.quat_conj(b))), axis=-1)


# ------------------------------------------------------------------------------ features ↔ inverse
@SETTINGS
@given(clip=poses())
def test_features_inverse_round_trip(clip: MotionClip) -> None:
    feats = extract_features(ROBOT, clip)
    pos, quat, dof = features_to_motion(ROBOT, feats, FPS)
    cpos, cquat = canonicalize(clip.root_pos, clip.root_quat)
    np.testing.assert_allclose(dof, clip.dof_pos, atol=2e-4)
    np.testing.assert_allclose(pos, cpos, atol=1e-4)
    assert _angle(quat, cquat).max() < 2e-4
    again = extract_features(ROBOT, MotionClip("again", FPS, pos, quat, dof))
    np.testing.assert_allclose(again, feats, atol=2e-3)


# -------------------------------------------------------------------------------------- mirroring
@SETTINGS
@given(clip=poses(z=(1.3, 1.6)))  # feet and hands far off the floor: no contact flag sits on its threshold
def test_mirror_involution_and_commutes_with_features(clip: MotionClip) -> None:
    twice = mirror_clip(ROBOT, mirror_clip(ROBOT, clip))
    np.testing.assert_array_equal(twice.qpos, clip.qpos)
    f = extract_features(ROBOT, clip)
    np.testing.assert_array_equal(mirror_features(mirror_features(f)), f)
    np.testing.assert_allclose(extract_features(ROBOT, mirror_clip(ROBOT, clip)), mirror_features(f), atol=3e-3)


@FAST
@given(x=hnp.arrays(np.float32, (3, 262), elements=st.floats(-1e3, 1e3, width=32)))
def test_feature_mirror_is_an_involution(x: np.ndarray) -> None:
    np.testing.assert_array_equal(mirror_features(mirror_features(x)), x)


SIDE_WORDS = ["left", "right", "Left", "RIGHT", "leftward", "rightwards", "clockwise", "counterclockwise",
              "Clockwise", "lefts", "anticlockwise", "counter-clockwise", "anti-clockwise", "lefty", "leftover"]
OTHER_WORDS = ["a", "person", "turns", "waves", "the", "hand", "then", "kicks", "foot", ",", "to", "and"]


@FAST
@given(words=st.lists(st.sampled_from(SIDE_WORDS + OTHER_WORDS), max_size=12))
def test_caption_mirror_involution(words: list[str]) -> None:
    text = " ".join(words)
    once = mirror_text(text)
    # the synonyms anticlockwise / counter-clockwise normalize to "counterclockwise" on the way: mirror² is the
    # identity on everything mirror can produce, and on text without those synonyms
    assert mirror_text(mirror_text(once)) == once
    if not any(w in words for w in ("anticlockwise", "counter-clockwise", "anti-clockwise")):
        assert mirror_text(once) == text
    assert once.count("left") + once.count("Left") + once.count("LEFT") == sum(
        w.lower().startswith("right") for w in words) + sum(w in ("lefty", "leftover") for w in words)


@FAST
@given(tags=st.lists(st.sampled_from(["walk", "kick_left", "kick_right", "wave_left", "wave_right", "turn_left",
                                      "jump", "left", "step_left_right"]), max_size=6))
def test_tag_mirror_involution(tags: list[str]) -> None:
    assert mirror_tags(mirror_tags(tags)) == sorted(tags)
    assert sum(t.endswith("_left") for t in mirror_tags(tags)) == sum(t.endswith("_right") for t in tags)


# ------------------------------------------------------------------------- quaternions: numpy ↔ torch
@FAST
@given(a=unit_quats, b=unit_quats, v=hnp.arrays(np.float64, (6, 3), elements=_floats(-5.0, 5.0)))
def test_numpy_and_torch_quaternions_agree(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> None:
    ta, tb, tv = (torch.as_tensor(x) for x in (a, b, v))
    close = lambda t, n: np.testing.assert_allclose(t.numpy(), n, atol=1e-10)  # noqa: E731
    close(gm.quat_mul(ta, tb), R.quat_mul(a, b))
    close(gm.quat_conj(ta), R.quat_conj(a))
    close(gm.quat_rotate(ta, tv), R.quat_rotate(a, v))
    close(gm.quat_rotate_inv(ta, tv), R.quat_rotate(R.quat_conj(a), v))
    close(gm.quat_to_mat(ta), R.quat_to_mat(a))
    close(gm.quat_to_6d(ta), R.mat_to_6d(R.quat_to_mat(a)))
    close(gm.quat_yaw(ta), R.quat_yaw(a))
    close(gm.yaw_quat(ta), R.yaw_quat(R.quat_yaw(a)))
    close(gm.yaw_to_quat(torch.as_tensor(v[:, 0])), R.yaw_quat(v[:, 0]))
    for k in range(3):
        close(gm.axis_quat(k, torch.as_tensor(v[:, k])), R.quat_from_axis_angle(np.eye(3)[k], v[:, k]))
    close(gm.quat_log(ta), R.quat_log(a))
    close(gm.quat_normalize(2.5 * ta), a)
    close(gm.quat_error_angle(ta, tb), np.linalg.norm(R.quat_log(R.quat_mul(R.quat_conj(a), b)), axis=-1))
    close(gm.axis_angle_error(ta, tb), R.quat_log(R.quat_mul(a, R.quat_conj(b))))
    close(gm.projected_gravity(ta), R.quat_rotate(R.quat_conj(a), np.array([0.0, 0.0, -1.0])))
    # rotation matrices act on column vectors, as quat_rotate
    np.testing.assert_allclose(R.quat_to_mat(a) @ v[..., None], R.quat_rotate(a, v)[..., None], atol=1e-10)


@FAST
@given(q=unit_quats, t=hnp.arrays(np.float64, (6,), elements=_floats(0.0, 1.0)))
def test_numpy_rotation_round_trips(q: np.ndarray, t: np.ndarray) -> None:
    m = R.quat_to_mat(q)
    assert _angle(R.mat_to_quat(m), q).max() < 1e-7 and bool((R.mat_to_quat(m)[:, 0] >= 0).all())
    assert _angle(R.quat_exp(R.quat_log(q)), q).max() < 1e-7
    np.testing.assert_allclose(R.sixd_to_mat(R.mat_to_6d(m)), m, atol=1e-10)
    np.testing.assert_allclose(R.wxyz_to_xyzw(R.xyzw_to_wxyz(q)), q)
    np.testing.assert_allclose(R.mirror_quat_xz(R.mirror_quat_xz(q)), q)
    # slerp q → p by t: the rotation is t of the way along the shortest arc
    p = R.quat_mul(R.quat_exp(np.array([0.3, -0.2, 0.9])), q)
    s = R.quat_slerp(q, p, t)
    np.testing.assert_allclose(_angle(s, q), t * _angle(p, q), atol=1e-9)
    np.testing.assert_allclose(_angle(s, p), (1 - t) * _angle(p, q), atol=1e-9)


# ----------------------------------------------------------------------------------------- resample
@SETTINGS
@given(clip=poses(min_frames=2, max_frames=8), k=st.integers(2, 4))
def test_resample_same_fps_is_identity_and_upsampling_keeps_frames(clip: MotionClip, k: int) -> None:
    same = resample(clip, clip.fps)
    for name in ("root_pos", "root_quat", "dof_pos"):
        np.testing.assert_array_equal(getattr(same, name), getattr(clip, name))
    up = resample(clip, k * clip.fps)
    assert up.num_frames == k * (clip.num_frames - 1) + 1
    np.testing.assert_allclose(up.root_pos[::k], clip.root_pos, atol=1e-12)
    np.testing.assert_allclose(up.dof_pos[::k], clip.dof_pos, atol=1e-12)
    assert _angle(up.root_quat[::k], clip.root_quat).max() < 1e-7
    # in between, the root turns monotonically along the arc between the two source frames
    mid = _angle(up.root_quat[1::k], clip.root_quat[:-1])
    full = _angle(clip.root_quat[1:], clip.root_quat[:-1])
    np.testing.assert_allclose(mid, full / k, atol=1e-7)
    assume(clip.num_frames > 2)
    back = resample(up, clip.fps)
    np.testing.assert_allclose(back.dof_pos, clip.dof_pos, atol=1e-12)


@FAST
@given(q=hnp.arrays(np.float64, (2, 3, 4), elements=_floats(-1.0, 1.0)).filter(
    lambda q: bool((np.linalg.norm(q, axis=-1) > 0.1).all())).map(R.quat_normalize),
    v=hnp.arrays(np.float64, (2, 3, 3), elements=_floats(-5.0, 5.0)), t=_floats(0.0, 1.0))
def test_numpy_rotations_broadcast_over_any_batch_shape(q: np.ndarray, v: np.ndarray, t: float) -> None:
    """Every helper on a (2, 3, ·) batch equals the helper on the flattened (6, ·) batch, and on one quaternion."""
    p = R.quat_mul(R.quat_exp(np.array([0.4, 0.1, -0.3])), q)
    cases = {
        "quat_mul": (lambda a, b: R.quat_mul(a, b), (q, p)),
        "quat_rotate": (R.quat_rotate, (q, v)),
        "quat_to_mat": (R.quat_to_mat, (q,)),
        "mat_to_quat": (R.mat_to_quat, (R.quat_to_mat(q),)),
        "quat_log": (R.quat_log, (q,)),
        "quat_exp": (R.quat_exp, (v,)),
        "quat_yaw": (R.quat_yaw, (q,)),
        "xyzw_to_wxyz": (R.xyzw_to_wxyz, (q,)),
        "wxyz_to_xyzw": (R.wxyz_to_xyzw, (q,)),
        "mat_to_6d": (R.mat_to_6d, (R.quat_to_mat(q),)),
        "sixd_to_mat": (R.sixd_to_mat, (R.mat_to_6d(R.quat_to_mat(q)) + 0.1,)),
        "quat_slerp": (lambda a, b: R.quat_slerp(a, b, np.full(a.shape[:-1], t)), (q, p)),
    }
    for name, (fn, args) in cases.items():
        batched = fn(*args)
        flat = fn(*(a.reshape((6,) + a.shape[2:]) for a in args))
        np.testing.assert_allclose(batched.reshape(flat.shape), flat, atol=1e-12, err_msg=name)
        one = fn(*(a[1, 2] for a in args))
        np.testing.assert_allclose(one, flat[5], atol=1e-12, err_msg=name)


@FAST
@given(q=unit_quats, noise=hnp.arrays(np.float64, (6, 6), elements=_floats(-0.3, 0.3)),
       scale=hnp.arrays(np.float64, (6, 2), elements=_floats(0.5, 2.0)))
def test_sixd_gram_schmidt_and_float32_inputs(q: np.ndarray, noise: np.ndarray, scale: np.ndarray) -> None:
    """A non-orthonormal 6D (a network output: scaled, noisy columns) maps to a rotation whose first column is
    a1/|a1| and whose second lies in the (a1, a2) plane, leaning toward a2; float32 matrices are promoted to float64
    before the quaternion is extracted."""
    d6 = R.mat_to_6d(R.quat_to_mat(q)) * np.repeat(scale, 3, axis=1) + noise
    a1, a2 = d6[:, :3], d6[:, 3:]
    m = R.sixd_to_mat(d6)
    np.testing.assert_allclose(m.swapaxes(-1, -2) @ m, np.broadcast_to(np.eye(3), m.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-10)
    np.testing.assert_allclose(m[..., 0], a1 / np.linalg.norm(a1, axis=-1, keepdims=True), atol=1e-12)
    assert bool((np.einsum("ni,ni->n", m[..., 1], a2) > 0).all())
    np.testing.assert_allclose(np.einsum("ni,ni->n", np.cross(a1, a2), m[..., 1]), 0.0, atol=1e-10)
    mat = R.quat_to_mat(q).astype(np.float32)
    np.testing.assert_allclose(R.mat_to_quat(mat), R.mat_to_quat(mat.astype(np.float64)), atol=1e-15)
