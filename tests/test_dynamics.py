"""Inverse dynamics of references (phygile.robot.dynamics) and the tracker's PD feedforward (phygile.gmt.env)."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
import torch

from phygile.core.params import ParamsError
from phygile.gmt import GMTConfig, MotionLibrary
from phygile.gmt.env import TrackingEnv
from phygile.gmt.evaluate import zero_action_policy
from phygile.gmt.motion_lib import SequentialSampler, standing_clip
from phygile.gmt.policy import env_action_kwargs
from phygile.gmt.train import GMTTrainConfig, action_meta
from phygile.robot.contact import foot_lowest_points
from phygile.robot.dynamics import foot_wrenches, reference_torques
from phygile.robot.floor import FOOT_BODIES, SOLE_POINT
from phygile.robot.kinematics import forward_kinematics
from phygile.sim.randomization import DomainRandConfig


def test_foot_wrenches_by_hand():
    """One foot carries the whole base wrench; two identical feet share it; a foot that would pull is dropped."""
    eye = np.eye(6)[None]
    h = np.array([1.0, -2.0, 300.0, 0.5, 0.2, -0.1])
    np.testing.assert_allclose(foot_wrenches(eye, h), h[None], atol=1e-9)
    both = foot_wrenches(np.concatenate([eye, eye]), h)
    np.testing.assert_allclose(both, np.stack([h / 2, h / 2]), atol=1e-9)
    # foot 1's normal force enters with the opposite sign: sharing would make it pull, so foot 0 takes it all
    flip = np.concatenate([eye, np.diag([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])[None]])
    w = foot_wrenches(flip, h)
    np.testing.assert_allclose(w[0], h, atol=1e-9)
    np.testing.assert_array_equal(w[1], 0.0)
    assert not foot_wrenches(eye, -h).any()  # the floor cannot pull the robot down


def _standing(robot, seconds: float = 1.0):
    clip = standing_clip(robot, seconds, 50.0, GMTConfig().default_dof(robot))
    return clip, MotionLibrary(robot, [clip])


def test_standing_torques_carry_the_weight(robot):
    """A static standing pose: the stance feet's wrenches carry the robot's weight exactly (base rows met),
    the legs get torques, and the joint torques hold the pose in forward dynamics without contacts but with the
    same foot wrenches applied."""
    clip, _ = _standing(robot, 0.2)
    qpos = np.concatenate([clip.root_pos, clip.root_quat, clip.dof_pos], axis=1)[:1]
    zero = np.zeros((1, robot.model.nv))
    low = foot_lowest_points(robot, forward_kinematics(robot, qpos, with_geoms=True))
    assert (low < 0.03).all()  # both feet are in stance
    tau = reference_torques(robot, qpos, zero, zero, low)[0]
    assert np.abs(tau[:12]).max() > 1.0  # legs work against gravity
    # rebuild the wrenches and check the base rows and the forward dynamics
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos[0]
    mujoco.mj_forward(m, d)
    jac = []
    for name in FOOT_BODIES:
        b = robot.body_id(name)
        point = d.xpos[b] + d.xmat[b].reshape(3, 3) @ SOLE_POINT
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, jr, point, b)
        jac.append(np.vstack([jp, jr]))
    w = foot_wrenches(np.stack([j[:, :6] for j in jac]), d.qfrc_bias[:6].copy())
    weight = m.body_subtreemass[robot.root_body] * -m.opt.gravity[2]
    np.testing.assert_allclose(w[:, 2].sum(), weight, rtol=1e-6)
    assert (w[:, 2] > 0.2 * weight).all()  # shared between the feet
    applied = np.concatenate([np.zeros(6), tau]) + sum(j.T @ wk for j, wk in zip(jac, w, strict=True))
    np.testing.assert_allclose(applied, d.qfrc_bias, atol=1e-6)  # M q̈ = applied − bias = 0


def test_flight_torques_are_the_free_body_dynamics(robot):
    """No foot near the floor: the joint torques are the unconstrained inverse dynamics' joint rows."""
    clip, _ = _standing(robot, 0.2)
    qpos = np.concatenate([clip.root_pos, clip.root_quat, clip.dof_pos], axis=1)[:1].copy()
    qpos[0, 2] += 0.5
    rng = np.random.default_rng(0)
    qvel, qacc = rng.normal(size=(1, 35)), rng.normal(size=(1, 35))
    low = foot_lowest_points(robot, forward_kinematics(robot, qpos, with_geoms=True))
    tau = reference_torques(robot, qpos, qvel, qacc, low)[0]
    m = copy.deepcopy(robot.model)
    m.dof_frictionloss[:] = 0.0  # the one constraint the feedforward leaves out (its sign flips with q̇)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.qacc[:] = qpos[0], qvel[0], qacc[0]
    mujoco.mj_inverse(m, d)  # constraints on: no contact this high, no joint at its limit
    np.testing.assert_allclose(tau, np.clip(d.qfrc_inverse[6:], -robot.effort_limits, robot.effort_limits), atol=1e-9)


def _hold(robot, lib, feedforward: str, steps: int) -> tuple[float, int]:
    """(mean joint error over the first 10 steps, steps survived) of the zero action from the clip's frame 0."""
    env = TrackingEnv(robot, lib, GMTConfig(), 1, DomainRandConfig(enabled=False), nthread=1,
                      sampler=SequentialSampler(lib), action_scale=0.25, action_origin="reference",
                      feedforward=feedforward)
    obs, err = env.get_observations(), []
    for step in range(steps):
        obs, _, dones, _ = env.step(zero_action_policy(obs))
        if bool(dones.any()):
            return float(np.mean(err[:10])), step
        err.append(float((env.sim.state().joint_pos - env.reference().joint_pos).abs().mean()))
    return float(np.mean(err[:10])), steps


def test_dynamics_feedforward_holds_a_stance_that_plain_pd_lets_sag(robot):
    """With the reference's torques the zero action holds the bent-knee stance; plain PD (10 Hz) sags under
    gravity at once and falls within 2 s (measured: 0.016 vs 0.0004 rad over the first 0.2 s; a fall at 1.76 s)."""
    _, lib = _standing(robot, 2.5)
    (plain, plain_steps), (dyn, dyn_steps) = _hold(robot, lib, "none", 110), _hold(robot, lib, "dynamics", 110)
    assert dyn < 0.1 * plain, (plain, dyn)
    assert plain_steps < 100 and dyn_steps == 110, (plain_steps, dyn_steps)


def test_velocity_feedforward_targets_and_validation(robot):
    _, lib = _standing(robot, 0.5)
    kw = {"action_scale": 0.25, "action_origin": "reference"}
    env = TrackingEnv(robot, lib, GMTConfig(), 2, DomainRandConfig(enabled=False), nthread=1, **kw)
    vel = TrackingEnv(robot, lib, GMTConfig(), 2, DomainRandConfig(enabled=False), nthread=1, feedforward="velocity",
                      **kw)
    lib._data["joint_vel"][:] = 1.0  # a made-up velocity: the targets lead by kd·q̇/kp
    a = torch.randn(2, 29)
    kp, kd = (torch.as_tensor(g, dtype=torch.float32) for g in robot.actuator_gains)
    torch.testing.assert_close(vel.targets(a) - env.targets(a), (kd / kp).expand(2, 29))
    with pytest.raises(ValueError, match="feedforward"):
        TrackingEnv(robot, lib, GMTConfig(), 1, DomainRandConfig(), nthread=1, feedforward="torque")
    with pytest.raises(ParamsError, match=r"train_gmt\.feedforward"):
        GMTTrainConfig.from_params({"feedforward": "torque"})
    meta = {"action_scale": 0.25, **action_meta(GMTTrainConfig(feedforward="dynamics"))}
    assert env_action_kwargs(meta)["feedforward"] == "dynamics"
    assert env_action_kwargs({"action_scale": 0.25}) == {"action_scale": 0.25, "action_origin": "default",
                                                         "feedforward": "none"}
