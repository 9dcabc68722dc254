"""MuJoCo Warp backend vs the ``mujoco.batch`` one, on Warp's CPU device (issue #13: parity tests in CI).

Same model, same start states and controls → the same qpos/qvel/body poses and velocities/contact forces within
float32 tolerances; the tracking env gives the same rewards and terminations on a scripted rollout. Skipped with
the reason where ``mujoco_warp`` does not import. The first test pays Warp's kernel compile (cached after).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phygile.data.synth.library import generate_clip
from phygile.gmt import GMTConfig, MotionLibrary
from phygile.gmt.env import TrackingEnv
from phygile.robot import G1
from phygile.sim import make_sim
from phygile.sim.mujoco_backend import MujocoBatchSim
from phygile.sim.randomization import DomainRandConfig, DomainRandomizer
from phygile.sim.warp_backend import MujocoWarpSim, available

ok, why = available()
pytestmark = pytest.mark.skipif(not ok, reason=why)

E = 4
#: max |warp − batch| after 10 control steps (float32 vs float64; measured ≤ 3e-4 rad/s, 0.02 N of ~300 N)
TOL = {"qpos": 1e-4, "qvel": 2e-3, "body_pos": 1e-4, "body_quat": 1e-4, "body_lin_vel": 2e-3,
       "body_ang_vel": 2e-3, "contact_force": 0.5, "time": 1e-6}


def _start(robot: G1, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Stand keyframe with perturbed joints and a small root velocity, one per env."""
    qpos = torch.from_numpy(robot.model.key("stand").qpos.copy()).expand(E, -1).clone()
    qpos[:, 7:] += 0.05 * torch.randn(E, 29, generator=gen, dtype=torch.float64)
    qvel = torch.zeros(E, 35, dtype=torch.float64)
    qvel[:, :6] = 0.1 * torch.randn(E, 6, generator=gen, dtype=torch.float64)
    return qpos, qvel


def _assert_close(a, b, what: str) -> None:
    for name, tol in TOL.items():
        gap = float((getattr(a, name) - getattr(b, name)).abs().max())
        assert gap <= tol, f"{what}: {name} differs by {gap:.3g} (tolerance {tol})"


def test_warp_state_matches_mujoco_batch_with_domain_randomization(robot: G1) -> None:
    cpu, gpu = MujocoBatchSim(robot, E, nthread=1), MujocoWarpSim(robot, E, device="cpu")
    dr = DomainRandConfig(push_enabled=False)
    r_cpu, r_gpu = DomainRandomizer(dr, cpu, seed=3), DomainRandomizer(dr, gpu, seed=3)
    torso = robot.body_id("torso_link")
    np.testing.assert_allclose(gpu.model_field("body_ipos")[:, torso], cpu.batch.expanded("body_ipos")[:, torso],
                               atol=1e-7)
    assert torch.equal(r_cpu.params.friction_dynamic, r_gpu.params.friction_dynamic)
    gen = torch.Generator().manual_seed(0)
    qpos, qvel = _start(robot, gen)
    cpu.reset(torch.arange(E), qpos, qvel)
    gpu.reset(torch.arange(E), qpos, qvel)
    _assert_close(cpu.state(), gpu.state(), "after reset")
    for k in range(10):
        targets = torch.from_numpy(robot.default_dof).float() + 0.1 * torch.randn(E, 29, generator=gen)
        a, da = cpu.step(targets)
        b, db = gpu.step(targets)
        assert not da.any() and not db.any()
        _assert_close(a, b, f"step {k}")
    assert float(b.contact_force.max()) > 100.0  # feet on the floor: the contact forces compared are real
    torch.testing.assert_close(gpu.ctrl(), cpu.ctrl(), rtol=0, atol=1e-6)


def test_warp_divergence_resets_to_fallback_and_counts(robot: G1) -> None:
    sim = MujocoWarpSim(robot, 2, device="cpu")
    start = sim.state()
    sim._t["qvel"][1, 10] = 1e6  # one world explodes
    _, diverged = sim.step(torch.from_numpy(robot.default_dof).float().expand(2, -1))
    assert diverged.tolist() == [False, True]
    assert sim.num_diverged == 1 and sim.diverged_per_env.tolist() == [0, 1]
    after = sim.state()
    torch.testing.assert_close(after.qpos[1], start.qpos[1])
    assert float(after.time[1]) == 0.0 and float(after.time[0]) > 0.0


def test_warp_push_is_world_frame_and_fields_are_checked(robot: G1) -> None:
    sim = MujocoWarpSim(robot, 1, device="cpu")
    qpos = robot.model.key("stand").qpos.copy()
    yaw = np.pi / 2
    qpos[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    sim.reset(torch.tensor([0]), qpos, np.zeros(35))
    sim.add_root_velocity(torch.tensor([0]), torch.tensor([[0.3, 0.0, 0.0]]), torch.tensor([[0.5, 0.0, 0.0]]))
    v = sim.state().qvel[0]
    torch.testing.assert_close(v[:6], torch.tensor([0.3, 0, 0, 0, -0.5, 0]), atol=1e-6, rtol=0)  # body −y at yaw 90°
    with pytest.raises(ValueError, match="geom_rgba"):
        sim.set_model_field("geom_rgba", np.zeros((1, robot.model.ngeom, 4)))
    with pytest.raises(ValueError, match="expected"):
        sim.set_model_field("geom_friction", np.zeros((2, robot.model.ngeom, 3)))
    with pytest.raises(ValueError, match="backend"):
        make_sim("bullet", robot, 1)


def test_tracking_env_rewards_and_terminations_match_across_backends(robot: G1) -> None:
    """A scripted 40-step rollout: same terminations, rewards within 1e-2, joint positions within 2e-2 rad.

    Looser than the bare-physics test: the arms of the wave clip touch the torso, and mesh contacts go through
    another collision pipeline in MuJoCo Warp (its own GJK/EPA), so a joint velocity next to a contact can differ
    by ~1 rad/s in one step (measured: ≤ 0.005 reward, ≤ 0.008 rad joint position over the 40 steps).
    """
    rng = np.random.default_rng(7)
    wave, _ = generate_clip("wave", rng, robot, 30.0, 3.0, cid="wave_0")
    lib = MotionLibrary(robot, [wave])
    cfg = GMTConfig()
    dr = DomainRandConfig()  # startup randomization and pushes on: both backends draw the same parameters
    envs = [TrackingEnv(robot, lib, cfg, E, dr, seed=5, nthread=1, backend=b, action_origin="reference")
            for b in ("mujoco_batch", "mujoco_warp")]
    gen = torch.Generator().manual_seed(1)
    ended = 0
    for _ in range(40):
        actions = 0.3 * torch.randn(E, 29, generator=gen)  # scripted: the same action sequence in both
        (_, rew_a, done_a, ext_a), (_, rew_b, done_b, ext_b) = (env.step(actions) for env in envs)
        assert torch.equal(done_a, done_b) and torch.equal(ext_a["time_outs"], ext_b["time_outs"])
        torch.testing.assert_close(rew_b, rew_a, atol=1e-2, rtol=0)
        qa, qb = (env.sim.state().qpos for env in envs)
        torch.testing.assert_close(qb, qa, atol=2e-2, rtol=0)
        ended += int(done_a.sum())
    assert ended > 0  # the rollout crossed episode ends (auto-resets on both backends)
    assert envs[1].sim.num_diverged == 0 and not envs[1].sim.overflow
