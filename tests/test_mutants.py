"""Tests that kill four planted one-line bugs (issue #18) and the blind spots that let them survive.

Every expected value here is computed by hand from the formula (module docstrings / the paper), never by
calling the function under test a second time:

1. ``rewards.py``: body linear-velocity error ``.sum(-1)`` → ``.mean(-1)``; the tracking terms were only
   ever checked at zero error, where exp(0) = 1 whatever σ or the normalization.
2. ``env.py``: reference fetched before the episode counter advances; "hold the reference" could not tell
   adjacent frames apart.
3. ``ingest.py``: slerp endpoints swapped in :func:`resample`; resampled quaternions were checked for norm.
4. ``extract.py``: left/right foot-contact channels swapped; every contact test used a symmetric pose.

How each kill was verified is in ``docs/testing.md`` (a mutated copy of the package, the test run there).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from phygile.core import rotations as R
from phygile.core import rotations_torch as gm
from phygile.data.ingest import resample
from phygile.data.motion import MotionClip
from phygile.features import layout as L
from phygile.features.extract import body_fk, extract_features, point_positions, stance_offsets
from phygile.gmt import GMTConfig, GMTIndices, MotionLibrary, SequentialSampler, ref_to_sim_state
from phygile.gmt.env import TrackingEnv
from phygile.gmt.mdp import compute_rewards
from phygile.robot import G1, JOINT_NAMES
from phygile.robot.g1 import FOOT_CONTACT_BODIES
from phygile.sim.randomization import DomainRandConfig

J = {n: i for i, n in enumerate(JOINT_NAMES)}


# ----------------------------------------------------------------------------------------- helpers
def moving_clip(robot: G1, clip_id: str, fps: float, seconds: float, speed: float = 2.0,
                joint_hz: float = 2.5, amp: float = 0.35) -> MotionClip:
    """A clip with large frame-to-frame change: the root runs at ``speed`` m/s while turning, every joint
    swings ±``amp`` rad at ``joint_hz`` Hz (within limits)."""
    t = np.arange(round(seconds * fps) + 1) / fps
    pos = np.stack([speed * t, 0.2 * np.sin(t), 0.78 + 0.01 * np.sin(4 * t)], -1)
    quat = R.quat_mul(R.yaw_quat(0.3 + 0.8 * t), R.quat_from_axis_angle(np.array([1.0, 0, 0]), 0.05 * np.sin(3 * t)))
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    phase = np.linspace(0.0, 2 * np.pi, 29, endpoint=False)
    dof = np.clip(robot.default_dof + amp * np.sin(2 * np.pi * joint_hz * t[:, None] + phase), lo + 0.02, hi - 0.02)
    return MotionClip(clip_id, fps, pos, quat, dof)


def _exp(err: float, sigma: float) -> float:
    return math.exp(-err / sigma**2)


# ------------------------------------------------------------------------------------ 1. rewards
@pytest.fixture(scope="module")
def ref_batch(robot):
    """Six reference frames (float64) of a moving clip, with their GMT indices."""
    lib = MotionLibrary(robot, [moving_clip(robot, "m", 50.0, 2.0)], dtype=torch.float64)
    ref = lib.frames(torch.zeros(6, dtype=torch.long), torch.tensor([3, 17, 30, 45, 61, 80]))
    idx = GMTIndices.from_robot(robot, GMTConfig(), dtype=torch.float64)
    return ref, idx


def test_mutant1_every_reward_term_at_known_nonzero_errors(robot, ref_batch) -> None:
    """Kills ``body_lin_vel_error``'s ``.sum(-1)`` → ``.mean(-1)`` and any σ / normalization slip of the others.

    Expected values from the module docstring's formulas, r = w·exp(−e/σ²), one perturbation per env.
    """
    ref, idx = ref_batch
    cfg = GMTConfig().rewards
    s = ref_to_sim_state(ref)  # a robot exactly on the reference: every error 0
    a, t = idx.anchor, idx.tracked
    n = len(t)  # 14 tracked bodies
    others = torch.tensor([int(b) for b in t if int(b) != a])  # the 13 tracked bodies but the anchor
    assert n == 14 and len(others) == 13
    untracked = next(b for b in range(1, s.body_pos.shape[1]) if b not in set(t.tolist()))

    # env 0: the anchor body alone moves by d = (0.1, −0.1, 0.2)
    d = torch.tensor([0.1, -0.1, 0.2], dtype=torch.float64)
    s.body_pos[0, a] += d
    # env 1: the anchor alone turns by 0.6 rad of world yaw
    yaw = gm.yaw_to_quat(torch.tensor(0.6, dtype=torch.float64))
    s.body_quat[1, a] = gm.quat_mul(yaw, s.body_quat[1, a])
    # env 2: every tracked body but the anchor turns by 0.4 rad about world x; two joints off their limits
    rx = torch.tensor([math.cos(0.2), math.sin(0.2), 0.0, 0.0], dtype=torch.float64)
    s.body_quat[2, others] = gm.quat_mul(rx.expand(13, 4), s.body_quat[2, others])
    lim = idx.joint_limits
    s.qpos[2, 7 + 3] = lim[3, 1] + 0.1
    s.qpos[2, 7 + 20] = lim[20, 0] - 0.1
    s.qpos[3, 7 + 5] = lim[5, 1]  # exactly on the limit: not a violation
    # env 3: every body's linear velocity off by (0.3, −0.4, 0.5): ‖·‖² = 0.5 (an untracked body far more)
    s.body_lin_vel[3] += torch.tensor([0.3, -0.4, 0.5], dtype=torch.float64)
    s.body_lin_vel[3, untracked] += 100.0
    # env 4: every body's angular velocity off by (1, 2, 2): ‖·‖² = 9
    s.body_ang_vel[4] += torch.tensor([1.0, 2.0, 2.0], dtype=torch.float64)
    # env 5: one tracked body's linear velocity off by √1.4 along z: ‖·‖² = 1.4, mean over 14 = 0.1
    s.body_lin_vel[5, int(t[4]), 2] += math.sqrt(1.4)
    # contacts: env 4 a knee (2 N) and the allowed feet/hands (100 N); env 5 the pelvis at exactly 1 N, torso 1.01 N
    for name in ("left_ankle_roll_link", "right_ankle_roll_link", "left_wrist_yaw_link", "right_wrist_yaw_link"):
        s.contact_force[:, robot.body_id(name)] = 100.0
    s.contact_force[4, robot.body_id("left_knee_link")] = 2.0
    s.contact_force[5, robot.body_id("pelvis")] = 1.0
    s.contact_force[5, robot.body_id("torso_link")] = 1.01
    # actions: env 0 a − a_prev = (0.5, −1, 0, …) → 1.25; env 1 a = 0.2 on all 29 joints, a_prev = 0 → 1.16
    act, prev = torch.zeros(6, 29, dtype=torch.float64), torch.zeros(6, 29, dtype=torch.float64)
    act[0, :2] = torch.tensor([1.5, -2.0])
    prev[0, :2] = torch.tensor([1.0, -1.0])
    act[1] = 0.2
    act[2:] = prev[2:] = 0.7  # unchanged actions cost nothing

    # env 1, body position: re-anchoring rotates the reference about the robot anchor by the 0.6 yaw, so body b is
    # off by |Rz(0.6) r − r|² = 2(1 − cos 0.6)·|r_xy|², r = p̂_b − p̂_a
    r_xy = (ref.body_pos[1, t] - ref.body_pos[1, a])[:, :2].numpy()
    e_pos_1 = float(np.mean(2 * (1 - math.cos(0.6)) * (r_xy**2).sum(-1)))
    assert e_pos_1 > 0.005  # not a trivially small case

    w = {k: getattr(cfg, f"{k}_w") for k in ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel",
                                              "body_ang_vel")}
    expected = {
        # env 0: anchor pos e = 0.01 + 0.01 + 0.04; body pos: the reference is moved to the robot anchor's x/y (keeping
        # the reference anchor height), so the 13 others are off by (0.1, −0.1, 0) and the anchor by (0, 0, 0.2):
        # e = (13·0.02 + 0.04) / 14
        "anchor_pos": [0.8 * _exp(0.06, 0.2), 0.8, 0.8, 0.8, 0.8, 0.8],
        "anchor_ori": [0.5, 0.5 * _exp(0.36, 0.4), 0.5, 0.5, 0.5, 0.5],
        "body_pos": [_exp(0.3 / 14, 0.3), _exp(e_pos_1, 0.3), 1.0, 1.0, 1.0, 1.0],
        # env 1: the reference bodies are turned by the anchor's 0.6 yaw: the 13 others are off by 0.6 rad;
        # env 2: the 13 others are off by 0.4 rad → e = 13·0.16 / 14
        "body_ori": [1.0, _exp(13 * 0.36 / 14, 0.4), _exp(13 * 0.16 / 14, 0.4), 1.0, 1.0, 1.0],
        "body_lin_vel": [1.0, 1.0, 1.0, _exp(0.5, 1.0), 1.0, _exp(0.1, 1.0)],
        "body_ang_vel": [1.0, 1.0, 1.0, 1.0, _exp(9.0, 3.14), 1.0],
        "action_rate": [-0.1 * 1.25, -0.1 * 29 * 0.04, 0.0, 0.0, 0.0, 0.0],
        "joint_limit": [0.0, 0.0, -20.0, 0.0, 0.0, 0.0],
        "undesired_contacts": [0.0, 0.0, 0.0, 0.0, -0.1, -0.1],
    }
    assert w == {"anchor_pos": 0.8, "anchor_ori": 0.5, "body_pos": 1.0, "body_ori": 1.0, "body_lin_vel": 1.0,
                 "body_ang_vel": 1.0}  # the paper's weights, used in ``expected``
    total, terms = compute_rewards(s, ref, act, prev, idx, cfg, dt=0.02)
    assert set(terms) == set(expected)
    for k, v in expected.items():
        np.testing.assert_allclose(terms[k].numpy(), v, atol=1e-6, rtol=0, err_msg=k)
    np.testing.assert_allclose(total.numpy(), np.sum([v for v in expected.values()], axis=0), atol=1e-6)
    # mjlab's convention: every term × dt
    _, scaled = compute_rewards(s, ref, act, prev, idx, replace(cfg, scale_by_dt=True), dt=0.02)
    for k, v in expected.items():
        np.testing.assert_allclose(scaled[k].numpy(), 0.02 * np.asarray(v), atol=1e-7, rtol=0, err_msg=k)


# -------------------------------------------------------------------------------- 2. env timing
def test_mutant2_env_scores_the_frame_after_the_step(robot) -> None:
    """Kills "reference fetched before the episode counter advances": rewards, errors and terminations of a
    step must be scored against frame start + 1 (lib at 50 Hz = the control rate), on a clip whose adjacent
    frames differ a lot; the action-rate term across two steps uses the previous step's action."""
    cfg = GMTConfig()
    lib = MotionLibrary(robot, [moving_clip(robot, "fast", 50.0, 3.0)], dtype=torch.float32)
    env = TrackingEnv(robot, lib, cfg, 2, DomainRandConfig(enabled=False), seed=0, nthread=1,
                      sampler=SequentialSampler(lib, [0, 0]))
    assert lib.fps * env.dt == pytest.approx(1.0)  # one reference frame per control step
    a = env.idx.anchor
    tracked = env.idx.tracked
    gen = torch.Generator().manual_seed(0)
    acts = [0.3 * torch.randn(2, 29, generator=gen) for _ in range(2)]
    prev = torch.zeros(2, 29)
    for k, act in enumerate(acts, start=1):
        _, rew, dones, extras = env.step(act)
        assert not dones.any()
        state = env.sim.state()  # no reset happened: the state the step was scored on
        clip = torch.zeros(2, dtype=torch.long)
        now, before = lib.frames(clip, torch.full((2,), k)), lib.frames(clip, torch.full((2,), k - 1))
        assert env.frame.tolist() == [k, k]
        # MPJPE by hand against frame k, and it is far from the error against frame k − 1
        err_now = (state.body_pos[:, tracked] - now.body_pos[:, tracked]).norm(dim=-1).mean(-1)
        err_before = (state.body_pos[:, tracked] - before.body_pos[:, tracked]).norm(dim=-1).mean(-1)
        torch.testing.assert_close(extras["mpjpe"], err_now, atol=1e-6, rtol=0)
        assert bool(((err_before - err_now).abs() > 0.01).all())
        # anchor-position reward by hand: 0.8·exp(−‖p̂_a − p_a‖² / 0.2²) with p̂ of frame k
        e_pos = (now.body_pos[:, a] - state.body_pos[:, a]).square().sum(-1)
        torch.testing.assert_close(extras["reward_terms"]["anchor_pos"], 0.8 * torch.exp(-e_pos / 0.04),
                                   atol=1e-6, rtol=0)
        e_before = (before.body_pos[:, a] - state.body_pos[:, a]).square().sum(-1)
        assert bool(((torch.exp(-e_before / 0.04) - torch.exp(-e_pos / 0.04)).abs() > 0.02).all())
        # the whole reward against frame k (the frame index computed by hand, not taken from the env)
        total, _ = compute_rewards(state, now, act, prev, env.idx, cfg.rewards, env.dt)
        torch.testing.assert_close(rew, total, atol=1e-5, rtol=0)
        # action rate: −0.1·‖a_k − a_{k−1}‖² (a_0 = 0 after the reset)
        torch.testing.assert_close(extras["reward_terms"]["action_rate"], -0.1 * (act - prev).square().sum(-1),
                                   atol=1e-5, rtol=1e-6)
        # root_z termination input against frame k: the pelvis height error is what the env saw
        root = env.idx.root
        dz = (state.body_pos[:, root, 2] - now.body_pos[:, root, 2]).abs()
        assert extras["reasons"]["root_z"].tolist() == (dz > 0.3).tolist()
        prev = act
    assert float(acts[1].sub(acts[0]).square().sum()) > 1.0  # the second step's rate term is not the first's


# ----------------------------------------------------------------------------- 3. resampling slerp
@pytest.mark.parametrize(("src_fps", "dst_fps"), [(30.0, 50.0), (50.0, 30.0), (120.0, 50.0)])
def test_mutant3_resampled_orientation_is_the_analytic_rotation(src_fps: float, dst_fps: float) -> None:
    """Kills swapped slerp endpoints: a constant yaw-rate root (plus a constant tilt) resampled to another fps
    equals the analytic orientation Rz(ψ0 + ω t_k) ⊗ q_tilt at every output time t_k = k / dst_fps (slerp between
    two samples of a constant-axis constant-rate rotation is exact); positions and joints are linear in t."""
    omega, psi0 = 1.7, -0.4
    tilt = R.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.2)
    n = round(2.0 * src_fps) + 1
    ts = np.arange(n) / src_fps
    quat = R.quat_mul(R.yaw_quat(psi0 + omega * ts), np.broadcast_to(tilt, (n, 4)))
    pos = np.stack([0.5 * ts, -0.2 * ts, 0.8 + 0.0 * ts], -1)
    dof = np.tile(np.linspace(-0.2, 0.2, 29), (n, 1)) + 0.1 * ts[:, None]
    clip = MotionClip("spin", src_fps, pos, quat, dof)
    out = resample(clip, dst_fps)
    tk = np.arange(out.num_frames) / dst_fps
    assert out.fps == dst_fps and out.num_frames == int(np.floor(2.0 * dst_fps + 1e-9)) + 1
    expect = R.quat_mul(R.yaw_quat(psi0 + omega * tk), np.broadcast_to(tilt, (len(tk), 4)))
    err = np.linalg.norm(R.quat_log(R.quat_mul(out.root_quat, R.quat_conj(expect))), axis=-1)
    assert err.max() < 1e-9, (err.argmax(), err.max())
    np.testing.assert_allclose(out.root_pos, np.stack([0.5 * tk, -0.2 * tk, 0.8 + 0 * tk], -1), atol=1e-12)
    np.testing.assert_allclose(out.dof_pos, np.linspace(-0.2, 0.2, 29) + 0.1 * tk[:, None], atol=1e-12)


# ---------------------------------------------------------------------- 4. contacts, angular velocity
def _pose(robot: G1, n: int, dof: np.ndarray, floor_body: str, root_quat: np.ndarray | None = None) -> MotionClip:
    """``n`` identical frames of joint pose ``dof``, the root placed so ``floor_body`` stands on the floor."""
    q = np.zeros((1, 36))
    q[0, 2] = 1.0
    q[0, 3:7] = [1.0, 0, 0, 0] if root_quat is None else root_quat
    q[0, 7:] = dof
    xp, xm = body_fk(robot, q)
    k = FOOT_CONTACT_BODIES.index(floor_body)
    sole = point_positions(robot, [floor_body], xp, xm)[0, 0, 2] - stance_offsets(robot)[k]
    pos = np.tile([0.0, 0.0, 1.0 - sole], (n, 1))
    return MotionClip("pose", 30.0, pos, np.tile(q[0, 3:7], (n, 1)), np.tile(dof, (n, 1)))


def _foot_heights(robot: G1, clip: MotionClip) -> np.ndarray:
    """Height of each FOOT_CONTACT_BODIES origin above its flat-foot stance height (frame 0)."""
    xp, xm = body_fk(robot, clip.qpos[:1])
    return point_positions(robot, FOOT_CONTACT_BODIES, xp, xm)[0, :, 2] - stance_offsets(robot)


@pytest.mark.parametrize("planted", ["left", "right"])
def test_mutant4_foot_contacts_follow_the_planted_side(robot, planted: str) -> None:
    """Kills left/right-swapped foot-contact channels: one foot on the floor, the other lifted by a bent hip and
    knee; channels in FOOT_CONTACT_BODIES order (L pitch, L roll, R pitch, R roll)."""
    lifted = "right" if planted == "left" else "left"
    dof = np.zeros(29)
    dof[J[f"{lifted}_hip_pitch_joint"]] = -0.6
    dof[J[f"{lifted}_knee_joint"]] = 1.2
    clip = _pose(robot, 8, dof, f"{planted}_ankle_roll_link")
    h = _foot_heights(robot, clip)  # the geometry is what the test claims
    on = np.array([n.startswith(planted) for n in FOOT_CONTACT_BODIES])
    assert np.all(np.abs(h[on]) < 0.02) and np.all(h[~on] > 0.10), h
    f = extract_features(robot, clip)
    np.testing.assert_array_equal(f[:, L.FOOT_CONTACT], np.tile(on.astype(np.float32), (8, 1)))
    assert L.FOOT_CONTACT == slice(256, 260)


def test_hand_contacts_are_per_side(robot) -> None:
    """One palm at the floor, the other arm raised forward: hand channels (left_palm, right_palm) = (1, 0)."""
    dof = np.zeros(29)
    dof[J["right_shoulder_pitch_joint"]] = -1.5
    q = np.zeros((1, 36))
    q[0, 3], q[0, 7:] = 1.0, dof
    xp, xm = body_fk(robot, q)
    palms = point_positions(robot, ["left_palm", "right_palm"], xp, xm)[0, :, 2]
    assert palms[1] - palms[0] > 0.3  # the raised hand is well above the other
    pos = np.tile([0.0, 0.0, 0.05 - palms[0]], (5, 1))  # left palm 5 cm above the floor
    clip = MotionClip("hands", 30.0, pos, np.tile([1.0, 0, 0, 0], (5, 1)), np.tile(dof, (5, 1)))
    f = extract_features(robot, clip)
    np.testing.assert_array_equal(f[:, L.HAND_CONTACT], np.tile([1.0, 0.0], (5, 1)))


def test_root_angular_velocity_sign_and_heading_frame(robot) -> None:
    """R(t) = Rz(ψ0 + ω t) Rx(β t): world ω = ω ẑ + β Rz(ψ0 + ω t) x̂, i.e. (β, 0, ω) in the heading frame H_t
    (which turns with the robot); a world-frame or sign slip gives (β cos, β sin, ±ω) instead."""
    omega, beta, psi0, n = 1.5, 0.3, 2.0, 60
    t = np.arange(n) / 30.0
    quat = R.quat_mul(R.yaw_quat(psi0 + omega * t), R.quat_from_axis_angle(np.array([1.0, 0, 0]), beta * t))
    pos = np.tile([1.0, -2.0, 0.8], (n, 1))
    f = extract_features(robot, MotionClip("spin", 30.0, pos, quat, np.zeros((n, 29))))
    # forward differences of a non-commuting product: exact up to O(ω β dt)
    np.testing.assert_allclose(f[:, L.ROOT_ANGVEL], np.tile([beta, 0.0, omega], (n, 1)), atol=0.01)
    np.testing.assert_allclose(f[:, L.ROOT_LINVEL], 0.0, atol=1e-6)  # spinning in place
    # a pure left turn (counter-clockwise seen from above) is +z
    left = R.yaw_quat(0.5 * t)
    g = extract_features(robot, MotionClip("left", 30.0, pos, left, np.zeros((n, 29))))
    np.testing.assert_allclose(g[:, L.ROOT_ANGVEL], np.tile([0.0, 0.0, 0.5], (n, 1)), atol=1e-6)
