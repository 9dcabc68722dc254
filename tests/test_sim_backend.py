"""MuJoCo batch backend and domain randomization (paper, GMT appendix: simulation and domain randomization)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from phygile.robot import G1
from phygile.sim.mujoco_backend import MujocoBatchSim
from phygile.sim.randomization import (
    DomainRandConfig,
    DomainRandomizer,
    PushScheduler,
    collision_geoms,
    restitution_to_damping_ratio,
)
from phygile.sim.state import SimState

E = 4


def stand_qpos(robot: G1) -> np.ndarray:
    """'stand' keyframe: default_dof with the pelvis height at which the feet touch the floor."""
    return robot.model.key("stand").qpos.copy()


def hold_targets(robot: G1, n: int = E) -> torch.Tensor:
    return torch.from_numpy(robot.default_dof).float().expand(n, -1).clone()


@pytest.fixture
def sim(robot: G1) -> MujocoBatchSim:
    return MujocoBatchSim(robot, E, nthread=1)


def test_stand_keyframe_feet_touch_floor(robot: G1) -> None:
    d = mujoco.MjData(robot.model)
    d.qpos[:] = stand_qpos(robot)
    mujoco.mj_kinematics(robot.model, d)
    np.testing.assert_allclose(d.qpos[7:], robot.default_dof)
    feet = [g for g in collision_geoms(robot.model) if robot.model.geom_bodyid[g] != 0]
    lowest = min(d.geom_xpos[g, 2] - robot.model.geom_size[g, 0] for g in feet)
    assert abs(lowest) < 5e-3


def test_state_shapes_dtypes(sim: MujocoBatchSim, robot: G1) -> None:
    s = sim.state()
    assert isinstance(s, SimState)
    nb = robot.model.nbody
    shapes = {
        "qpos": (E, 36), "qvel": (E, 35), "body_pos": (E, nb, 3), "body_quat": (E, nb, 4),
        "body_lin_vel": (E, nb, 3), "body_ang_vel": (E, nb, 3), "contact_force": (E, nb), "time": (E,),
    }  # fmt: skip
    for name, shape in shapes.items():
        t = getattr(s, name)
        assert tuple(t.shape) == shape, name
        assert t.dtype == torch.float32 and t.device.type == "cpu", name
    assert s.joint_pos.shape == (E, 29) and s.num_envs == E


def test_reset_sets_exact_state(sim: MujocoBatchSim, robot: G1) -> None:
    rng = np.random.default_rng(0)
    qpos = np.tile(stand_qpos(robot), (2, 1))
    qpos[:, 7:] += rng.uniform(-0.1, 0.1, (2, 29))
    qpos[:, :2] = [[1.0, 2.0], [-3.0, 0.5]]
    qvel = rng.normal(0, 0.1, (2, 35))
    sim.reset(torch.tensor([3, 1]), torch.from_numpy(qpos), torch.from_numpy(qvel))  # unsorted ids
    np.testing.assert_array_equal(sim.batch.qpos[3], qpos[0])
    np.testing.assert_array_equal(sim.batch.qpos[1], qpos[1])
    np.testing.assert_array_equal(sim.batch.qvel[3], qvel[0])
    s = sim.state()
    torch.testing.assert_close(s.qpos[3], torch.from_numpy(qpos[0]).float())
    # forward ran: the root body's world position is the new root position
    torch.testing.assert_close(s.body_pos[1, robot.root_body], torch.from_numpy(qpos[1, :3]).float())
    assert (s.time == 0).all()


def test_standing_robot_stays_up(sim: MujocoBatchSim, robot: G1) -> None:
    targets = hold_targets(robot)
    steps = round(1.0 / sim.dt)
    for _ in range(steps):
        s, diverged = sim.step(targets)
        assert not diverged.any()
    assert (s.qpos[:, 2] > 0.6).all()
    torch.testing.assert_close(s.time, torch.full((E,), steps * sim.dt))


def test_body_velocities_match_mj_object_velocity(sim: MujocoBatchSim, robot: G1) -> None:
    m = robot.model
    rng = np.random.default_rng(1)
    qpos = stand_qpos(robot)
    qpos[7:] += rng.uniform(-0.2, 0.2, 29)
    qpos[3:7] = [0.96, 0.1, -0.2, 0.15]
    qpos[3:7] /= np.linalg.norm(qpos[3:7])
    qvel = rng.normal(0, 1.0, 35)
    sim.reset(torch.tensor([0]), torch.from_numpy(qpos[None]), torch.from_numpy(qvel[None]))
    s = sim.state()
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    ref = np.zeros((m.nbody, 6))
    for b in range(m.nbody):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, ref[b], 0)
    np.testing.assert_allclose(s.body_ang_vel[0].numpy(), ref[:, :3], atol=1e-4)
    np.testing.assert_allclose(s.body_lin_vel[0].numpy(), ref[:, 3:], atol=1e-4)
    torch.testing.assert_close(s.body_lin_vel[0, robot.root_body], s.qvel[0, :3])  # free joint: origin velocity
    # and after a physics step, against a single MjData stepped identically (bit-identical physics)
    targets = hold_targets(robot)
    s, _ = sim.step(targets)
    d.ctrl[:] = targets[0].double().numpy()
    for _ in range(sim.decimation):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    for b in range(m.nbody):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, ref[b], 0)
    np.testing.assert_allclose(s.body_lin_vel[0].numpy(), ref[:, 3:], atol=1e-4)
    np.testing.assert_allclose(s.body_pos[0].numpy(), d.xpos, atol=1e-5)


def test_contact_forces_standing(sim: MujocoBatchSim, robot: G1) -> None:
    targets = hold_targets(robot)
    for _ in range(10):
        s, _ = sim.step(targets)
    f = s.contact_force
    weight = robot.model.body_subtreemass[robot.root_body] * 9.81
    feet = [robot.body_id("left_ankle_roll_link"), robot.body_id("right_ankle_roll_link")]
    assert (f[:, feet] > 50.0).all()
    assert (f[:, robot.body_id("torso_link")] < 1e-6).all()
    torch.testing.assert_close(f[:, feet].sum(1), torch.full((E,), weight, dtype=torch.float32), rtol=0.1, atol=0)


def test_divergence_detected_and_reset(sim: MujocoBatchSim, robot: G1) -> None:
    fallback = stand_qpos(robot)
    fallback[0] = 5.0
    sim.set_fallback_state(fallback, np.zeros(35))
    targets = hold_targets(robot)
    sim.step(targets)
    sim.batch.qvel[2] = 1e6
    sim.batch.qpos[1, 10] = np.nan
    s, diverged = sim.step(targets)
    assert diverged.tolist() == [False, True, True, False]
    assert sim.num_diverged == 2 and sim.diverged_per_env.tolist() == [0, 1, 1, 0]
    torch.testing.assert_close(s.qpos[2], torch.from_numpy(fallback).float())
    assert (s.qvel[1:3] == 0).all() and (s.time[1:3] == 0).all()
    s, diverged = sim.step(targets)  # the reset envs run on normally
    assert not diverged.any() and torch.isfinite(s.qvel).all()


def test_actions_clamped_to_ctrlrange(sim: MujocoBatchSim, robot: G1) -> None:
    lo, hi = robot.model.actuator_ctrlrange.T
    targets = torch.full((E, 29), 10.0)
    targets[1] = -10.0
    sim.step(targets)
    np.testing.assert_allclose(sim.batch.ctrl[0], hi)
    np.testing.assert_allclose(sim.batch.ctrl[1], lo)
    np.testing.assert_allclose(sim.ctrl()[2].numpy(), hi.astype(np.float32))


def test_randomization_deterministic_and_in_range(robot: G1) -> None:
    cfg = DomainRandConfig()
    runs = []
    for _ in range(2):
        sim = MujocoBatchSim(robot, 8, nthread=1)
        rand = DomainRandomizer(cfg, sim, seed=7)
        runs.append((sim, rand))
    (s1, r1), (s2, r2) = runs
    p = r1.params
    for name in vars(p):
        torch.testing.assert_close(getattr(p, name), getattr(r2.params, name), rtol=0, atol=0)
    other = DomainRandomizer(cfg, MujocoBatchSim(robot, 8, nthread=1), seed=8).params
    assert not torch.equal(other.friction_dynamic, p.friction_dynamic)
    assert ((p.friction_static >= 0.3) & (p.friction_static <= 1.6)).all()
    assert ((p.friction_dynamic >= 0.3) & (p.friction_dynamic <= 1.2)).all()
    assert ((p.restitution >= 0) & (p.restitution <= 0.5)).all()
    assert p.joint_offset.abs().max() <= 0.01 and r1.joint_offset.shape == (8, 29)
    assert (p.torso_com_offset.abs() <= torch.tensor([0.025, 0.05, 0.05], dtype=torch.float64)).all()
    # written per env into the batch's model fields
    geoms = collision_geoms(robot.model)
    np.testing.assert_allclose(s1.batch.expanded("geom_friction")[:, geoms[0], 0], p.friction_dynamic.numpy())
    np.testing.assert_allclose(s1.batch.expanded("geom_solref")[:, geoms[-1], 1], p.damping_ratio.numpy())
    torso = robot.body_id("torso_link")
    ipos = s1.batch.expanded("body_ipos")[:, torso]
    np.testing.assert_allclose(ipos - robot.model.body_ipos[torso], p.torso_com_offset.numpy(), atol=1e-12)
    # same parameters → bit-identical physics; the randomized robots still stand
    for _ in range(25):
        st1, d1 = s1.step(hold_targets(robot, 8))
        st2, _ = s2.step(hold_targets(robot, 8))
    assert torch.equal(st1.qpos, st2.qpos) and not d1.any() and (st1.qpos[:, 2] > 0.6).all()
    # pushes: same schedule for the same seed
    masks = [[r.push() for _ in range(150)] for r in (r1, r2)]
    for a, b in zip(*masks, strict=True):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(s1.batch.qvel, s2.batch.qvel)


def test_restitution_mapping() -> None:
    z = restitution_to_damping_ratio(torch.tensor([0.0, 0.5]))
    assert z[0] == 1.0
    e = torch.exp(-z[1] * torch.pi / torch.sqrt(1 - z[1] ** 2))
    assert abs(float(e) - 0.5) < 1e-9


def test_push_schedule_intervals() -> None:
    cfg = DomainRandConfig()
    sched = PushScheduler(cfg, 16, dt=0.02, gen=torch.Generator().manual_seed(0))
    last = torch.zeros(16)
    gaps: list[float] = []
    for k in range(1, 400):
        ids, lin, ang = sched.step()
        assert lin.shape == ang.shape == (ids.numel(), 3)
        assert (lin.abs() <= 0.5).all() and (ang.abs() <= 0.78).all()
        t = k * 0.02
        gaps += [t - float(last[i]) for i in ids if last[i] > 0]
        last[ids] = t
    assert gaps and min(gaps) >= 1.0 - 1e-6 and max(gaps) <= 3.0 + 0.02 + 1e-6


def test_push_changes_root_velocity_in_world_frame(sim: MujocoBatchSim, robot: G1) -> None:
    qpos = stand_qpos(robot)
    yaw = np.pi / 2
    qpos[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    sim.reset(torch.tensor([0]), qpos, np.zeros(35))
    sim.add_root_velocity(torch.tensor([0]), torch.tensor([[0.3, 0.0, 0.0]]), torch.tensor([[0.5, 0.0, 0.0]]))
    np.testing.assert_allclose(sim.batch.qvel[0, :3], [0.3, 0, 0])
    np.testing.assert_allclose(sim.batch.qvel[0, 3:6], [0, -0.5, 0], atol=1e-12)  # world x = body −y at yaw 90°


def test_randomization_disabled_and_params(robot: G1) -> None:
    cfg = DomainRandConfig.from_params({"enabled": False, "friction_static": [0.5, 0.5]})
    assert cfg.friction_static == (0.5, 0.5)
    sim = MujocoBatchSim(robot, 2, nthread=1)
    rand = DomainRandomizer(cfg, sim, seed=0)
    assert sim.batch.expanded("geom_friction") is None and (rand.joint_offset == 0).all()
    assert not rand.push().any()
    with pytest.raises(KeyError):
        DomainRandConfig.from_params({"friction": 1.0})
    with pytest.raises(ValueError):
        DomainRandConfig(restitution=(0.5, 0.1))


MJLAB_RESET = {"reset_pos": [0.05, 0.05, 0.01], "reset_rpy": [0.1, 0.1, 0.2], "reset_lin_vel": [0.5, 0.5, 0.2],
               "reset_ang_vel": [0.52, 0.52, 0.78], "reset_joint_pos": 0.1}


def test_reset_noise_stays_in_its_ranges_and_frames(robot: G1) -> None:
    from phygile.core.rotations_torch import quat_conj, quat_mul, quat_rotate
    from phygile.sim.randomization import perturb_reset_state

    cfg = DomainRandConfig.from_params(MJLAB_RESET)
    n = 256
    g = torch.Generator().manual_seed(0)
    qpos = torch.from_numpy(stand_qpos(robot)).double().expand(n, -1).clone()
    yaw = torch.rand(n, generator=g, dtype=torch.float64) * 6.0
    qpos[:, 3:7] = torch.stack([(yaw / 2).cos(), 0 * yaw, 0 * yaw, (yaw / 2).sin()], -1)  # any heading
    qvel = torch.randn(n, 35, generator=g, dtype=torch.float64)
    rng = torch.from_numpy(robot.model.jnt_range[1:30].copy())
    q, v = perturb_reset_state(cfg, qpos, qvel, rng, torch.Generator().manual_seed(1))
    dp = (q[:, :3] - qpos[:, :3]).abs().amax(0)
    assert (dp <= torch.tensor(cfg.reset_pos, dtype=torch.float64)).all() and (dp > 0.6 * torch.tensor(cfg.reset_pos)).all()
    assert torch.allclose(q[:, 3:7].norm(dim=-1), torch.ones(n, dtype=torch.float64))
    delta = quat_mul(q[:, 3:7], quat_conj(qpos[:, 3:7]))  # the world-frame rotation applied
    angle = 2 * torch.atan2(delta[:, 1:].norm(dim=-1), delta[:, 0].abs())
    assert float(angle.max()) <= float(np.linalg.norm(cfg.reset_rpy)) + 1e-9 and float(angle.min()) > 0
    dv = (v[:, :3] - qvel[:, :3]).abs().amax(0)
    assert (dv <= torch.tensor(cfg.reset_lin_vel, dtype=torch.float64)).all()
    dw = (quat_rotate(q[:, 3:7], v[:, 3:6]) - quat_rotate(qpos[:, 3:7], qvel[:, 3:6])).abs().amax(0)
    assert (dw <= torch.tensor(cfg.reset_ang_vel, dtype=torch.float64) + 1e-9).all()
    assert (dw > 0.6 * torch.tensor(cfg.reset_ang_vel, dtype=torch.float64)).all()
    dj = q[:, 7:] - qpos[:, 7:]
    assert float(dj.abs().max()) <= 0.1 + 1e-12 and float(dj.abs().max()) > 0.09
    assert ((q[:, 7:] >= rng[:, 0]) & (q[:, 7:] <= rng[:, 1])).all()
    assert torch.equal(v[:, 6:], qvel[:, 6:])  # joint velocities untouched
    q2, v2 = perturb_reset_state(cfg, qpos, qvel, rng, torch.Generator().manual_seed(1))
    assert torch.equal(q, q2) and torch.equal(v, v2)
    with pytest.raises(ValueError, match=r"domain_rand\.reset_rpy"):
        DomainRandConfig.from_params({"reset_rpy": [0.1, -0.1, 0.0]})
    with pytest.raises(ValueError, match=r"domain_rand\.reset_joint_pos"):
        DomainRandConfig.from_params({"reset_joint_pos": -0.1})


def test_reset_noise_off_by_default_and_with_randomization(robot: G1) -> None:
    qpos = torch.from_numpy(stand_qpos(robot)).double().expand(2, -1).clone()
    qvel = torch.zeros(2, 35, dtype=torch.float64)
    for cfg in (DomainRandConfig(), DomainRandConfig.from_params({**MJLAB_RESET, "enabled": False})):
        q, v = DomainRandomizer(cfg, MujocoBatchSim(robot, 2, nthread=1), seed=0).reset_state(qpos, qvel)
        assert q is qpos and v is qvel
    plain = DomainRandomizer(DomainRandConfig(), MujocoBatchSim(robot, 2, nthread=1), seed=0)
    noisy = DomainRandomizer(DomainRandConfig.from_params(MJLAB_RESET), MujocoBatchSim(robot, 2, nthread=1), seed=0)
    q, _ = noisy.reset_state(qpos, qvel)
    assert not torch.equal(q, qpos)
    # its own random stream: the startup parameters and the push schedule are those of the run without it
    assert torch.equal(plain.params.joint_offset, noisy.params.joint_offset)
    assert [plain.pushes.step()[1].tolist() for _ in range(200)] == [noisy.pushes.step()[1].tolist() for _ in range(200)]
