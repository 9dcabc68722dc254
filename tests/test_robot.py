"""G1 model: joint order, PD gains from armature, effort limits, named body sets, MJCF override."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from phygile.robot import FOOT_CONTACT_BODIES, G1, HAND_CONTACT_POINTS, JOINT_NAMES, RIC_POINTS, VEL_POINTS, G1Config
from phygile.robot.g1 import default_mjcf_path

W = 2 * math.pi * 10.0


def test_joint_order_matches_menagerie_qpos(robot):
    m = robot.model
    assert m.nq == 36 and m.nu == 29 and m.opt.timestep == 0.005
    for i, name in enumerate(JOINT_NAMES):
        assert m.jnt_qposadr[m.joint(name).id] == 7 + i
        assert m.actuator(name).trnid[0] == m.joint(name).id
    assert robot.cfg.control_dt == pytest.approx(0.02)


@pytest.mark.parametrize(("joint", "armature", "effort"), [
    ("left_knee_joint", 0.0251019, 139.0),
    ("right_hip_roll_joint", 0.0251019, 139.0),
    ("left_hip_pitch_joint", 0.0101775, 88.0),
    ("waist_yaw_joint", 0.0101775, 88.0),
    ("left_elbow_joint", 0.0036097, 25.0),
    ("right_wrist_roll_joint", 0.0036097, 25.0),
    ("left_wrist_pitch_joint", 0.00425, 5.0),
    ("right_wrist_yaw_joint", 0.00425, 5.0),
    ("waist_pitch_joint", 2 * 0.0036097, 50.0),
    ("left_ankle_roll_joint", 2 * 0.0036097, 50.0),
])
def test_pd_gains_from_armature(robot, joint, armature, effort):
    m = robot.model
    a = m.actuator(joint)
    kp, kd = armature * W * W, 2 * 2.0 * armature * W
    assert a.gainprm[0] == pytest.approx(kp) and a.biasprm[1] == pytest.approx(-kp)
    assert a.biasprm[2] == pytest.approx(-kd)
    assert m.dof_armature[m.joint(joint).dofadr[0]] == pytest.approx(armature)
    np.testing.assert_allclose(a.forcerange, [-effort, effort])
    np.testing.assert_allclose(a.ctrlrange, m.joint(joint).range)


def test_named_sets_resolve(robot):
    assert len(RIC_POINTS) == 12 and len(VEL_POINTS) == 13 and VEL_POINTS[-1] == "pelvis"
    for name in (*VEL_POINTS, *FOOT_CONTACT_BODIES, *HAND_CONTACT_POINTS):
        kind, idx = robot.point_ref(name)
        assert idx >= 0 and kind in ("body", "site")
    assert robot.point_ref("left_palm")[0] == "site"
    assert [robot.model.body(b).name for b in robot.joint_bodies][:2] == ["left_hip_pitch_link", "left_hip_roll_link"]
    assert robot.default_dof.shape == (29,)
    assert np.all((robot.default_dof >= robot.joint_limits[:, 0]) & (robot.default_dof <= robot.joint_limits[:, 1]))


def test_params_override_gains_and_mjcf(tmp_path):
    g = G1(G1Config.from_params({"natural_freq_hz": 5.0, "damping_ratio": 1.0, "mjcf": str(default_mjcf_path())}))
    kp = 0.0251019 * (2 * math.pi * 5.0) ** 2
    assert g.model.actuator("left_knee_joint").gainprm[0] == pytest.approx(kp)
    with pytest.raises(FileNotFoundError, match="MJCF not found"):
        G1(G1Config(mjcf=str(tmp_path / "nope.xml")))
    with pytest.raises(KeyError, match="unknown key"):
        G1Config.from_params({"kp": 1})


def test_pd_holds_default_pose_in_simulation(robot):
    """The compiled actuators really are PD position servos: a pinned-base robot settles at its targets."""
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[7:] = robot.default_dof
    d.ctrl[:] = robot.default_dof + 0.1 * np.sign(np.mean(robot.joint_limits, axis=1) - robot.default_dof)
    for _ in range(400):
        d.qpos[:7] = [0, 0, 1.2, 1, 0, 0, 0]  # hold the base in the air
        d.qvel[:6] = 0
        mujoco.mj_step(m, d)
    err = np.abs(d.qpos[7:] - d.ctrl)
    assert np.median(err) < 0.05
