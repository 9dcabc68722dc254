"""GMT motion library + MDP (observations, rewards, terminations) on synthetic clips."""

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
from phygile.gmt import (
    FRAME_DIM,
    GMTConfig,
    GMTIndices,
    MotionLibrary,
    RefState,
    UniformSampler,
    ref_to_sim_state,
)
from phygile.gmt.mdp import compute_observations, compute_rewards, compute_terminations, policy_terms
from phygile.gmt.mdp.rewards import joint_limit_excess
from phygile.robot.kinematics import forward_kinematics
from phygile.sim.state import SimState

TRACKING = ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel")


def _clip(robot, clip_id: str, fps: float, seconds: float, speed: float, yaw_rate: float, seed: int) -> MotionClip:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fps) + 1) / fps
    pos = np.stack([speed * t, 0.1 * np.sin(t), 0.78 + 0.02 * np.sin(3 * t)], -1)
    yaw = yaw_rate * t + 0.4
    q_yaw = R.yaw_quat(yaw)
    q_tilt = R.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.05 * np.sin(2 * t))
    quat = R.quat_mul(q_yaw, q_tilt)
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    phase = rng.uniform(0, 2 * np.pi, 29)
    dof = np.clip(robot.default_dof + 0.3 * np.sin(2 * t[:, None] + phase), lo + 0.05, hi - 0.05)
    return MotionClip(clip_id, fps, pos, quat, dof)


@pytest.fixture(scope="module")
def clips(robot) -> list[MotionClip]:
    return [_clip(robot, "a", 30.0, 3.0, 0.4, 0.3, 0), _clip(robot, "b", 50.0, 1.5, -0.2, -0.5, 1)]


@pytest.fixture(scope="module")
def lib(robot, clips) -> MotionLibrary:
    return MotionLibrary(robot, clips)


@pytest.fixture(scope="module")
def cfg() -> GMTConfig:
    return GMTConfig()


@pytest.fixture(scope="module")
def idx(robot, cfg) -> GMTIndices:
    return GMTIndices.from_robot(robot, cfg)


def _batch(lib: MotionLibrary, cfg: GMTConfig, robot_shift: int = 0):
    """Reference command at a few (clip, frame) pairs + a robot state (reference ``robot_shift`` frames on)."""
    clip = torch.tensor([0, 0, 1, 1])
    frame = torch.tensor([0, 40, 10, 70])
    ref_cmd = lib.command_frames(clip, frame, cfg.obs.command_offsets)
    state = ref_to_sim_state(lib.frames(clip, frame + robot_shift))
    return ref_cmd, state


def _yaw_shift(psi: float, shift: tuple[float, float, float]):
    y = gm.yaw_to_quat(torch.tensor(psi))
    t = torch.tensor(shift)

    def pos(p):
        return gm.quat_rotate(y.expand(p.shape[:-1] + (4,)), p) + t

    def vec(v):
        return gm.quat_rotate(y.expand(v.shape[:-1] + (4,)), v)

    def quat(q):
        return gm.quat_mul(y.expand(q.shape), q)

    return pos, vec, quat


def _transform_ref(ref: RefState, psi: float, shift) -> RefState:
    pos, vec, quat = _yaw_shift(psi, shift)
    return replace(ref, root_pos=pos(ref.root_pos), root_quat=quat(ref.root_quat), root_lin_vel=vec(ref.root_lin_vel),
                   root_ang_vel=vec(ref.root_ang_vel), body_pos=pos(ref.body_pos), body_quat=quat(ref.body_quat),
                   body_lin_vel=vec(ref.body_lin_vel), body_ang_vel=vec(ref.body_ang_vel))


def _transform_state(s: SimState, psi: float, shift) -> SimState:
    pos, vec, quat = _yaw_shift(psi, shift)
    qpos = torch.cat([pos(s.qpos[:, :3]), quat(s.qpos[:, 3:7]), s.qpos[:, 7:]], -1)
    qvel = torch.cat([vec(s.qvel[:, :3]), s.qvel[:, 3:]], -1)  # root ang vel is body frame: unchanged
    return replace(s, qpos=qpos, qvel=qvel, body_pos=pos(s.body_pos), body_quat=quat(s.body_quat),
                   body_lin_vel=vec(s.body_lin_vel), body_ang_vel=vec(s.body_ang_vel))


# ---------------------------------------------------------------------------------------- math
def test_math_matches_numpy_and_inverts() -> None:
    g = torch.Generator().manual_seed(0)
    q = gm.quat_normalize(torch.randn(50, 4, generator=g, dtype=torch.float64))
    v = torch.randn(50, 3, generator=g, dtype=torch.float64)
    qn = q.numpy()
    np.testing.assert_allclose(gm.quat_to_6d(q).numpy(), R.mat_to_6d(R.quat_to_mat(qn)), atol=1e-12)
    np.testing.assert_allclose(gm.quat_rotate(q, v).numpy(), R.quat_rotate(qn, v.numpy()), atol=1e-12)
    torch.testing.assert_close(gm.quat_rotate_inv(q, gm.quat_rotate(q, v)), v)
    np.testing.assert_allclose(gm.quat_yaw(q).numpy(), R.quat_yaw(qn), atol=1e-12)
    # axis-angle error: a = exp(r) ⊗ b  ⇒  error(a, b) = r
    r = 0.5 * torch.nn.functional.normalize(v, dim=-1)
    a = gm.quat_mul(torch.as_tensor(R.quat_exp(r.numpy())), q)
    torch.testing.assert_close(gm.axis_angle_error(a, q), r)
    torch.testing.assert_close(gm.quat_error_angle(a, q), torch.full((50,), 0.5, dtype=torch.float64))
    torch.testing.assert_close(gm.quat_error_angle(q, -q), torch.zeros(50, dtype=torch.float64))


# ------------------------------------------------------------------------------ motion library
def test_fk_positions_match_forward_kinematics(robot, clips, lib) -> None:
    for c, clip in enumerate(clips):
        rs = resample(clip, 50.0)
        kin = forward_kinematics(robot, rs.qpos)
        n = rs.num_frames
        assert int(lib.lengths[c]) == n
        ref = lib.frames(torch.full((n,), c), torch.arange(n))
        np.testing.assert_allclose(ref.body_pos.numpy(), kin.xpos, atol=1e-5)
        np.testing.assert_allclose(gm.quat_to_mat(ref.body_quat.double()).numpy(), kin.xmat, atol=1e-5)
        np.testing.assert_allclose(ref.joint_pos.numpy(), rs.dof_pos, atol=1e-6)
        np.testing.assert_allclose(ref.root_pos.numpy(), ref.body_pos[:, robot.root_body].numpy(), atol=1e-6)


def test_frames_clamp_at_clip_end(lib) -> None:
    last = lib.lengths - 1
    clip = torch.tensor([0, 1, 1])
    a = lib.frames(clip, torch.tensor([int(last[0]) + 7, int(last[1]) + 1, -3]))
    b = lib.frames(clip, torch.tensor([int(last[0]), int(last[1]), 0]))
    for f in ("body_pos", "joint_pos", "root_quat", "body_ang_vel"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f))
    # clips do not bleed into each other: clip 0's last frame ≠ clip 1's first frame
    assert not torch.allclose(b.root_pos[0], lib.frames(torch.tensor([1]), torch.tensor([0])).root_pos[0])
    cmd = lib.command_frames(torch.tensor([0]), last[:1] - 1, (0, 1, 2, 20))
    assert cmd.body_pos.shape == (1, 4, len(lib.body_names), 3)
    torch.testing.assert_close(cmd.root_pos[0, 1], cmd.root_pos[0, 3])  # both clamped to the last frame


def test_finite_difference_velocities(robot) -> None:
    t = np.arange(61) / 50.0
    v = np.array([0.7, -0.3, 0.1])
    dof = np.tile(robot.default_dof, (61, 1))
    ramp = dof.copy()
    ramp[:, 3] += 0.5 * t  # knee ramp: 0.5 rad/s
    still = np.tile([0.0, 0.0, 0.8], (61, 1))
    const_v = MotionClip("v", 50.0, np.array([0.0, 0.0, 0.8]) + t[:, None] * v, R.yaw_quat(np.full(61, 0.3)), dof)
    w = 1.2
    spin = MotionClip("w", 50.0, still, R.yaw_quat(w * t), dof)
    knee = MotionClip("k", 50.0, still, R.yaw_quat(np.zeros(61)), ramp)
    lib = MotionLibrary(robot, [const_v, spin, knee], dtype=torch.float64)
    n = 61
    a = lib.frames(torch.zeros(n, dtype=torch.long), torch.arange(n))
    np.testing.assert_allclose(a.body_lin_vel[:, 1:].numpy(), np.broadcast_to(v, (n, 30, 3)), atol=1e-6)
    np.testing.assert_allclose(a.body_ang_vel.numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(a.joint_vel.numpy(), 0.0, atol=1e-9)
    k = lib.frames(torch.full((n,), 2), torch.arange(n))
    np.testing.assert_allclose(k.joint_vel[:, 3].numpy(), 0.5, atol=1e-6)
    axis = gm.quat_rotate(k.body_quat[:, robot.body_id("left_knee_link")],
                          torch.as_tensor(robot.joint_axes[3], dtype=torch.float64))
    torch.testing.assert_close(k.body_ang_vel[:, robot.body_id("left_knee_link")], 0.5 * axis, atol=1e-4, rtol=0)
    np.testing.assert_allclose(a.root_lin_vel.numpy(), np.broadcast_to(v, (n, 3)), atol=1e-6)
    b = lib.frames(torch.ones(n, dtype=torch.long), torch.arange(n))
    np.testing.assert_allclose(b.body_ang_vel[:, 1:].numpy(), np.broadcast_to([0, 0, w], (n, 30, 3)), atol=1e-6)
    np.testing.assert_allclose(b.root_lin_vel.numpy(), 0.0, atol=1e-9)
    # a body off the spin axis moves at ≈ ω × r (central differences of a circle: chord factor ≈ 1 − (ωdt)²/6)
    k = robot.body_id("left_wrist_yaw_link")
    r = b.body_pos[30, k] - b.body_pos[30, robot.root_body]
    expect = torch.linalg.cross(torch.tensor([0.0, 0.0, w], dtype=torch.float64), r)
    torch.testing.assert_close(b.body_lin_vel[30, k], expect, atol=1e-3, rtol=1e-3)


def test_uniform_sampler(lib) -> None:
    s = UniformSampler(lib)
    c1, f1 = s.sample(500, torch.Generator().manual_seed(3))
    c2, f2 = s.sample(500, torch.Generator().manual_seed(3))
    assert torch.equal(c1, c2) and torch.equal(f1, f2)
    assert bool((f1 >= 0).all()) and bool((f1 < lib.lengths[c1]).all())
    p = s.probs
    assert p[0] / p[1] == pytest.approx(float((lib.lengths[0] - 1) / (lib.lengths[1] - 1)))
    assert abs(float((c1 == 0).double().mean()) - float(p[0])) < 0.08
    s.set_weights(torch.tensor([0.0, 1.0]))
    c3, _ = s.sample(200, torch.Generator().manual_seed(0))
    assert bool((c3 == 1).all())
    assert torch.allclose(UniformSampler(lib, by_duration=False).probs, torch.tensor([0.5, 0.5], dtype=torch.float64))
    with pytest.raises(ValueError):
        s.set_weights(torch.tensor([0.0, 0.0]))


# ---------------------------------------------------------------------------------- observations
def test_observation_dims(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    obs = compute_observations(state, ref_cmd, torch.zeros(4, 29), idx, cfg.obs, noise=False)
    assert FRAME_DIM == 65 and cfg.obs.command_offsets == (0, 1, 2, 20, 40, 60, 80, 100)
    assert obs["policy"].shape == (4, 616) == (4, cfg.obs.policy_dim)
    assert obs["critic"].shape == (4, 748) == (4, cfg.obs.critic_dim)
    assert obs["future"].shape == (4, 5, 65)
    assert torch.equal(obs["future"], obs["policy"][:, 3 * 65 : 8 * 65].reshape(4, 5, 65))
    assert torch.isfinite(obs["critic"]).all()
    # perfect tracking: anchor orientation error is the identity's 6D, anchor position error zero
    eye6 = torch.tensor([1.0, 0, 0, 0, 1, 0])
    torch.testing.assert_close(obs["policy"][:, 520:526], eye6.expand(4, 6), atol=1e-5, rtol=0)
    torch.testing.assert_close(obs["critic"][:, 520:523], torch.zeros(4, 3), atol=1e-5, rtol=0)
    # the command's current-frame root position is (0, 0, z_ref)
    torch.testing.assert_close(obs["policy"][:, 58:60], torch.zeros(4, 2), atol=1e-5, rtol=0)


def test_noise_policy_only_and_deterministic(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg, robot_shift=2)
    act = torch.randn(4, 29, generator=torch.Generator().manual_seed(0))
    clean = compute_observations(state, ref_cmd, act, idx, cfg.obs, noise=False)
    n1 = compute_observations(state, ref_cmd, act, idx, cfg.obs, generator=torch.Generator().manual_seed(5))
    n2 = compute_observations(state, ref_cmd, act, idx, cfg.obs, generator=torch.Generator().manual_seed(5))
    n3 = compute_observations(state, ref_cmd, act, idx, cfg.obs, generator=torch.Generator().manual_seed(6))
    assert torch.equal(n1["policy"], n2["policy"]) and not torch.equal(n1["policy"], n3["policy"])
    assert torch.equal(n1["critic"], clean["critic"]) and torch.equal(n1["future"], clean["future"])
    d = (n1["policy"] - clean["policy"]).abs()
    widths = [0.0] * 520 + [0.05] * 6 + [0.2] * 3 + [0.01] * 29 + [0.5] * 29 + [0.0] * 29
    w = torch.tensor(widths)
    assert bool((d <= w + 1e-6).all())
    assert bool((d[:, w > 0] > 0).all())
    assert bool((d[:, w == 0] == 0).all())
    terms = policy_terms(state, ref_cmd, act, idx, cfg.obs, noise=False)
    assert [t.shape[1] for t in terms.values()] == [520, 6, 3, 29, 29, 29]


def test_yaw_and_translation_invariance(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg, robot_shift=3)
    state.body_pos += 0.1 * torch.randn(state.body_pos.shape, generator=torch.Generator().manual_seed(4))
    act = torch.randn(4, 29, generator=torch.Generator().manual_seed(1))
    prev = torch.zeros(4, 29)
    psi, shift = 1.3, (4.0, -2.5, 0.0)
    ref_cmd2, state2 = _transform_ref(ref_cmd, psi, shift), _transform_state(state, psi, shift)
    o1 = compute_observations(state, ref_cmd, act, idx, cfg.obs, noise=False)
    o2 = compute_observations(state2, ref_cmd2, act, idx, cfg.obs, noise=False)
    for k in o1:
        torch.testing.assert_close(o1[k], o2[k], atol=2e-4, rtol=1e-4)
    r1, t1 = compute_rewards(state, ref_cmd.select(0), act, prev, idx, cfg.rewards, dt=0.02)
    r2, _ = compute_rewards(state2, ref_cmd2.select(0), act, prev, idx, cfg.rewards, dt=0.02)
    torch.testing.assert_close(r1, r2, atol=1e-4, rtol=1e-4)
    assert float(t1["body_pos"].min()) < 0.99  # not a trivially perfect case
    # and the observation does change when only the robot moves
    moved = _transform_state(state, 0.0, (0.3, 0.0, 0.0))
    o3 = compute_observations(moved, ref_cmd, act, idx, cfg.obs, noise=False)
    assert not torch.allclose(o1["policy"][:, :520], o3["policy"][:, :520], atol=1e-3)


# ------------------------------------------------------------------------------------- rewards
def test_perfect_tracking_rewards_and_no_termination(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    ref = ref_cmd.select(0)
    act = torch.randn(4, 29, generator=torch.Generator().manual_seed(2))
    total, terms = compute_rewards(state, ref, act, act.clone(), idx, cfg.rewards, dt=0.02)
    rc = cfg.rewards
    weights = {"anchor_pos": rc.anchor_pos_w, "anchor_ori": rc.anchor_ori_w, "body_pos": rc.body_pos_w,
               "body_ori": rc.body_ori_w, "body_lin_vel": rc.body_lin_vel_w, "body_ang_vel": rc.body_ang_vel_w}
    for name, w in weights.items():
        torch.testing.assert_close(terms[name], torch.full((4,), w), atol=1e-4, rtol=0, msg=name)
    for name in ("action_rate", "joint_limit", "undesired_contacts"):
        assert torch.equal(terms[name], torch.zeros(4)), name
    torch.testing.assert_close(total, torch.full((4,), 5.3), atol=1e-4, rtol=0)
    terminated, time_out, _ = compute_terminations(state, ref, idx, cfg.terminations)
    assert not terminated.any() and not time_out.any()
    # dt scaling is opt-in
    _, scaled = compute_rewards(state, ref, act, act, idx, replace(rc, scale_by_dt=True), dt=0.02)
    torch.testing.assert_close(scaled["body_pos"], torch.full((4,), 0.02), atol=1e-5, rtol=0)
    # the tracking terms fall off with error
    off = replace(state, body_pos=state.body_pos + torch.tensor([0.2, 0.0, 0.0]))
    _, t_off = compute_rewards(off, ref, act, act, idx, rc, dt=0.02)
    torch.testing.assert_close(t_off["anchor_pos"], torch.full((4,), 0.8 * math.exp(-0.04 / 0.04)), atol=1e-4, rtol=0)
    torch.testing.assert_close(t_off["body_pos"], torch.full((4,), 1.0), atol=1e-4, rtol=0)  # re-anchored in x/y


def test_action_rate_joint_limit_and_contacts(robot, lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    ref = ref_cmd.select(0)
    qpos = state.qpos.clone()
    lim = idx.joint_limits
    qpos[0, 7 + 3] = lim[3, 1] + 0.1
    qpos[0, 7 + 20] = lim[20, 0] - 0.1
    qpos[1, 7 + 0] = lim[0, 1] + 0.01
    cf = torch.zeros_like(state.contact_force)
    for name in ("left_ankle_roll_link", "right_ankle_roll_link", "left_wrist_yaw_link", "right_wrist_yaw_link"):
        cf[:, robot.body_id(name)] = 100.0  # allowed
    cf[2, robot.body_id("left_knee_link")] = 5.0
    cf[2, robot.body_id("torso_link")] = 1.5
    cf[2, robot.body_id("pelvis")] = 0.9  # below the 1 N threshold
    cf[3, 0] = 50.0  # world body: never counted
    s = replace(state, qpos=qpos, contact_force=cf)
    a, prev = torch.zeros(4, 29), torch.zeros(4, 29)
    a[1, :2] = torch.tensor([1.0, 2.0])
    _, t = compute_rewards(s, ref, a, prev, idx, cfg.rewards, dt=0.02)
    torch.testing.assert_close(t["joint_limit"], torch.tensor([-20.0, -10.0, 0.0, 0.0]))
    torch.testing.assert_close(t["undesired_contacts"], torch.tensor([0.0, 0.0, -0.2, 0.0]))
    torch.testing.assert_close(t["action_rate"], torch.tensor([0.0, -0.5, 0.0, 0.0]))
    # with a 0.02 rad tolerance the 0.01 rad overshoot of env 1 no longer counts; the 0.1 rad ones still do
    tol = replace(cfg.rewards, joint_limit_tolerance=0.02)
    _, t_tol = compute_rewards(s, ref, a, prev, idx, tol, dt=0.02)
    torch.testing.assert_close(t_tol["joint_limit"], torch.tensor([-20.0, 0.0, 0.0, 0.0]))
    # mjlab's form: radians past the central 90 % of each range, summed; the 0.01 rad overshoot now costs too
    soft = replace(cfg.rewards, joint_limit_form="soft")
    mid = state.qpos.clone()
    mid[:, 7 + torch.tensor([0, 3, 20])] = lim[[0, 3, 20]].mean(-1)  # these three joints inside their soft range
    over = mid.clone()
    over[0, 7 + 3], over[0, 7 + 20], over[1, 7 + 0] = qpos[0, 7 + 3], qpos[0, 7 + 20], qpos[1, 7 + 0]
    _, t_soft = compute_rewards(replace(s, qpos=over), ref, a, prev, idx, soft, dt=0.02)
    _, t_base = compute_rewards(replace(s, qpos=mid), ref, a, prev, idx, soft, dt=0.02)  # the other joints' excess
    span = lim[:, 1] - lim[:, 0]
    extra = torch.tensor([0.2 + 0.05 * float(span[3] + span[20]), 0.01 + 0.05 * float(span[0]), 0.0, 0.0])
    torch.testing.assert_close(t_soft["joint_limit"] - t_base["joint_limit"], -10.0 * extra, atol=1e-5, rtol=0)


def test_joint_limit_excess_by_hand() -> None:
    lim = torch.tensor([[-1.0, 1.0], [0.0, 2.0]])
    q = torch.tensor([[0.95, 0.0], [0.0, 1.0], [-2.0, 2.5]])
    torch.testing.assert_close(joint_limit_excess(q, lim), torch.tensor([0.05 + 0.1, 0.0, 1.1 + 0.6]))
    torch.testing.assert_close(joint_limit_excess(q, lim, factor=1.0), torch.tensor([0.0, 0.0, 1.0 + 0.5]))


# -------------------------------------------------------------------------------- terminations
def test_z_offset_terminates(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    up = torch.tensor([0.0, 0.0, 0.5])
    s = replace(state, body_pos=state.body_pos + up, qpos=state.qpos + torch.cat([up, torch.zeros(33)]))
    terminated, time_out, reasons = compute_terminations(s, ref_cmd.select(0), idx, cfg.terminations)
    assert terminated.all() and not time_out.any()
    assert reasons["root_z"].all() and reasons["ee_z"].all() and not reasons["anchor_ori"].any()
    # a 0.2 m offset stays alive
    small = replace(state, body_pos=state.body_pos + 0.4 * up)
    assert not compute_terminations(small, ref_cmd.select(0), idx, cfg.terminations)[0].any()


def test_anchor_tilt_terminates(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    def tilted(angle: float) -> SimState:  # world-frame tilt about x of the anchor only
        tilt = torch.tensor([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])
        bq = state.body_quat.clone()
        bq[:, idx.anchor] = gm.quat_mul(tilt.expand(4, 4), bq[:, idx.anchor])
        return replace(state, body_quat=bq)

    terminated, _, reasons = compute_terminations(tilted(2.0), ref_cmd.select(0), idx, cfg.terminations)
    assert reasons["anchor_ori"].all() and terminated.all()  # |g_z| difference ≈ 1 − cos(2.0) > 0.8
    terminated, _, _ = compute_terminations(tilted(1.0), ref_cmd.select(0), idx, cfg.terminations)
    assert not terminated.any()  # 1 − cos(1.0) ≈ 0.46


def test_time_out_at_10_s(lib, cfg, idx) -> None:
    ref_cmd, state = _batch(lib, cfg)
    ref = ref_cmd.select(0)
    s = replace(state, time=torch.tensor([0.0, 9.98, 10.0, 10.0]))
    terminated, time_out, _ = compute_terminations(s, ref, idx, cfg.terminations)
    assert time_out.tolist() == [False, False, True, True] and not terminated.any()
    # a failure on the time-out step is a failure, not a time-out
    bp = s.body_pos.clone()
    bp[3, :, 2] += 0.5
    terminated, time_out, _ = compute_terminations(replace(s, body_pos=bp), ref, idx, cfg.terminations)
    assert terminated.tolist() == [False, False, False, True] and time_out.tolist() == [False, False, True, False]
    _, time_out, reasons = compute_terminations(s, ref, idx, cfg.terminations,
                                                motion_ended=torch.tensor([True, False, False, False]))
    assert time_out.tolist() == [True, False, True, True] and reasons["motion_end"][0]


def test_config_from_params(robot) -> None:
    cfg = GMTConfig.from_params({"obs": {"anchor_body": "pelvis", "long_stride": 10},
                                 "rewards": {"body_pos_sigma": 0.5}, "terminations": {"episode_length_s": 5.0},
                                 "root_body": "pelvis", "end_effectors": ["left_ankle_roll_link"]})
    assert cfg.root_body == "pelvis" and cfg.end_effectors == ("left_ankle_roll_link",)
    assert cfg.obs.command_offsets == (0, 1, 2, 10, 20, 30, 40, 50) and cfg.rewards.body_pos_sigma == 0.5
    assert GMTIndices.from_robot(robot, cfg).anchor == robot.body_id("pelvis")
    assert GMTIndices.from_robot(robot, GMTConfig()).anchor == robot.body_id("torso_link")
    with pytest.raises(KeyError):
        GMTConfig.from_params({"rewards": {"bogus": 1}})
    with pytest.raises(KeyError):
        GMTConfig.from_params({"bogus": 1})


# ------------------------------------------------------------------------------- tracking errors
def test_tracking_errors(lib, cfg, idx) -> None:
    from phygile.gmt.mdp import tracking_errors

    ref_cmd, state = _batch(lib, cfg)
    ref = ref_cmd.select(0)
    zero = tracking_errors(state, ref, idx)
    for k, v in zero.items():
        torch.testing.assert_close(v, torch.zeros(4), atol=1e-5, rtol=0, msg=k)
    shift = torch.tensor([0.3, -0.4, 0.0])  # |shift| = 0.5 m
    qpos, qvel = state.qpos.clone(), state.qvel.clone()
    qpos[:, 7 + 5] += 0.29  # one of 29 joints off by 0.29 rad -> MPJAE 0.01
    qvel[:, 6 + 7] += 2.9  # one joint 2.9 rad/s too fast -> MPJVE 0.1
    moved = replace(state, body_pos=state.body_pos + shift, qpos=qpos, qvel=qvel)
    e = tracking_errors(moved, ref, idx)
    torch.testing.assert_close(e["mpjpe"], torch.full((4,), 0.5), atol=1e-5, rtol=0)
    torch.testing.assert_close(e["mpjpe_local"], torch.zeros(4), atol=1e-5, rtol=0)  # the drift is removed
    torch.testing.assert_close(e["mpjae"], torch.full((4,), 0.01), atol=1e-5, rtol=0)
    torch.testing.assert_close(e["mpjve"], torch.full((4,), 0.1), atol=1e-5, rtol=0)
    # one tracked body off by 0.14 m: both MPJPEs see 0.14 / 14 = 0.01 m
    bp = state.body_pos.clone()
    bp[:, int(idx.tracked[3]), 2] += 0.14
    e1 = tracking_errors(replace(state, body_pos=bp), ref, idx)
    torch.testing.assert_close(e1["mpjpe"], torch.full((4,), 0.01), atol=1e-5, rtol=0)
    torch.testing.assert_close(e1["mpjpe_local"], torch.full((4,), 0.01), atol=1e-5, rtol=0)


def test_default_pose(robot) -> None:
    from phygile.gmt.config import DEFAULT_POSE
    from phygile.robot.g1 import JOINT_NAMES

    q = GMTConfig().default_dof(robot)
    names = list(JOINT_NAMES)
    assert q[names.index("left_knee_joint")] == DEFAULT_POSE[r".*_knee_joint"] == q[names.index("right_knee_joint")]
    assert q[names.index("right_shoulder_roll_joint")] == -0.2 and q[names.index("waist_yaw_joint")] == 0.0
    assert np.array_equal(GMTConfig(default_pose={}).default_dof(robot), robot.default_dof)
    with pytest.raises(ValueError, match="matches no joint"):
        GMTConfig(default_pose={"nope_joint": 0.1}).default_dof(robot)
    with pytest.raises(ValueError, match="outside their joint limits"):
        GMTConfig(default_pose={".*_knee_joint": 5.0}).default_dof(robot)
    idx = GMTIndices.from_robot(robot, GMTConfig())
    assert torch.allclose(idx.default_dof, torch.as_tensor(q, dtype=torch.float32))


# ------------------------------------------------------------------- mutation-testing follow-ups (issue #18)
def test_observation_terms_named_and_command_layout(lib, cfg, idx) -> None:
    """The named terms (what a logger or an ablation reads) in order, called without a precomputed command,
    concatenate to the observation; the command frame starts with q̂ − q_default, then q̂̇ (per frame, 65 wide)."""
    from phygile.gmt.mdp import critic_terms

    ref_cmd, state = _batch(lib, cfg, robot_shift=2)
    act = torch.randn(4, 29, generator=torch.Generator().manual_seed(3))
    obs = compute_observations(state, ref_cmd, act, idx, cfg.obs, noise=False)
    pol = policy_terms(state, ref_cmd, act, idx, cfg.obs, noise=False)
    crit = critic_terms(state, ref_cmd, act, idx)
    assert list(pol) == ["command", "anchor_ori", "base_ang_vel", "joint_pos", "joint_vel", "actions"]
    assert list(crit) == ["command", "anchor_pos", "anchor_ori", "body_pos", "body_ori", "base_lin_vel",
                          "base_ang_vel", "joint_pos", "joint_vel", "actions"]
    torch.testing.assert_close(torch.cat(list(pol.values()), -1), obs["policy"])
    torch.testing.assert_close(torch.cat(list(crit.values()), -1), obs["critic"])
    assert crit["command"].shape == (4, 8 * 65)
    frames = obs["policy"][:, :520].reshape(4, 8, 65)
    torch.testing.assert_close(frames[..., :29], ref_cmd.joint_pos - idx.default_dof)
    torch.testing.assert_close(frames[..., 29:58], ref_cmd.joint_vel)
    torch.testing.assert_close(crit["actions"], act)
    torch.testing.assert_close(crit["joint_pos"], state.joint_pos - idx.default_dof)


def test_termination_thresholds_are_strict(lib, cfg, idx) -> None:
    """Failures fire when an error is *above* its threshold (paper: |Δz| > 0.3 m): exactly on it is alive.
    Thresholds and offsets are exact binary fractions (float64) so "exactly on" is exact."""
    from phygile.gmt.config import TerminationConfig

    ref_cmd, state = _batch(lib, cfg)
    ref = ref_cmd.select(0).map(lambda t: t.double())
    s = replace(state, **{k: getattr(state, k).double() for k in ("qpos", "qvel", "body_pos", "body_quat",
                                                                   "body_lin_vel", "body_ang_vel", "contact_force",
                                                                   "time")})
    tc = TerminationConfig(root_z_threshold=0.25, ee_z_threshold=0.25)
    root, ee = idx.root, int(idx.end_effectors[0])
    for body, reason in ((root, "root_z"), (ee, "ee_z")):
        for off, fails in ((0.25, False), (0.25 + 2**-20, True)):
            bp, rp = s.body_pos.clone(), ref.body_pos.clone()
            rp[:, body, 2], bp[:, body, 2] = 0.5, 0.5 + off
            terminated, _, reasons = compute_terminations(replace(s, body_pos=bp), replace(ref, body_pos=rp), idx, tc)
            assert reasons[reason].tolist() == terminated.tolist() == [fails] * 4, (reason, off)


def test_group_shares_are_exact_whatever_the_clip_lengths(lib) -> None:
    """Two clips of different lengths in two groups: each group is drawn with its share, not ∝ its duration."""
    assert int(lib.lengths[0]) != int(lib.lengths[1])
    for by_duration in (True, False):
        s = UniformSampler(lib, by_duration=by_duration)
        s.set_group_shares([0, 1], (0.8, 0.2))
        torch.testing.assert_close(s.probs, torch.tensor([0.8, 0.2], dtype=torch.float64))
    s = UniformSampler(lib, by_duration=False)
    s.set_group_shares([1, 1], (0.8, 0.2))  # group 0 empty: its share goes to the others
    torch.testing.assert_close(s.probs, torch.tensor([0.5, 0.5], dtype=torch.float64))
    s.set_group_shares([0, 1], (1.0, 0.0))  # a zero share excludes its group
    assert float(s.probs[1]) == 0.0
    s.set_group_shares([1, 1], (1.0, 0.0))  # no clip with a positive share: drawn as without groups
    torch.testing.assert_close(s.probs, torch.tensor([0.5, 0.5], dtype=torch.float64))
    with pytest.raises(ValueError, match="one entry per clip"):
        s.set_group_shares([0], (1.0,))
    with pytest.raises(ValueError, match="group ids"):
        s.set_group_shares([0, 2], (0.5, 0.5))
    with pytest.raises(ValueError, match="finite and >= 0"):
        s.set_group_shares([0, 1], (1.2, -0.2))
    # the constructor takes the groups too (train_gmt, finetune_gmt), and only with their shares
    torch.testing.assert_close(UniformSampler(lib, groups=[0, 1], shares=(0.3, 0.7)).probs,
                               torch.tensor([0.3, 0.7], dtype=torch.float64))
    with pytest.raises(ValueError, match="go together"):
        UniformSampler(lib, groups=[0, 1])


def test_group_shares_keep_duration_weighting_inside_a_group(robot, clips) -> None:
    """Three clips, groups [0, 0, 1]: group 0 gets its share, split between its clips ∝ duration."""
    lib3 = MotionLibrary(robot, [*clips, clips[0]])
    s = UniformSampler(lib3)
    s.set_group_shares([0, 0, 1], (0.6, 0.4))
    n0, n1 = (float(v) for v in lib3.lengths[:2] - 1)
    torch.testing.assert_close(s.probs, torch.tensor([0.6 * n0 / (n0 + n1), 0.6 * n1 / (n0 + n1), 0.4],
                                                     dtype=torch.float64))
