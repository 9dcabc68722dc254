"""Inverse dynamics of a reference motion: the joint torques that would make the G1 move exactly along it.

For the tracker's feedforward (:mod:`phygile.gmt.env`, ``feedforward="dynamics"``): the PD law becomes
``τ = kp (q* − q) + kd (q̇_ref − q̇) + τ_ref``, the computed-torque form of Unitree's low-level command
(per motor: q, dq, kp, kd, tau). Per frame:

1. rigid-body inverse dynamics with every constraint off (``mj_inverse``): ``h = M(q) q̈ + c(q, q̇) − f_passive``
   (35 generalized forces: 6 of the floating base, 29 of the joints). Velocities and accelerations come from
   the caller (the motion library's finite differences); the free joint's are MuJoCo's (world linear, local
   angular);
2. the floating base has no actuator: its 6 rows ``h_b`` must come from the ground. The stance feet (a foot
   whose lowest point is within ``contact_height`` of the floor) each get a wrench ``w_k`` (force and moment
   at the sole centre, :data:`~phygile.robot.floor.SOLE_POINT`); the wrenches are the weighted minimum-norm
   solution of ``Σ_k J_b,kᵀ w_k = h_b`` (moments cost ``moment_weight`` × a force's, so a double stance shares
   the load through forces). A foot whose normal force comes out negative (it would pull on the floor) is
   dropped and the rest solved again;
3. ``τ_ref = h_j − Σ_k J_j,kᵀ w_k``, clipped to the motor effort limits. In flight (no stance foot) the base
   rows cannot be met and ``τ_ref = h_j``.

Joint friction loss (0.3 N·m per joint in the Menagerie model) is a constraint, so it is off here too: its
sign flips with the velocity, and the policy's feedback covers it.

A reference that no physical motion matches (a kinematic clip whose feet slide, or a body accelerating with no
foot down) still gets the torques of its joint rows; the tracker's policy corrects the rest.
"""

from __future__ import annotations

import copy
import weakref

import mujoco
import numpy as np

from phygile.robot.floor import FOOT_BODIES, SOLE_POINT
from phygile.robot.g1 import G1, NUM_DOF

_UNCONSTRAINED: weakref.WeakKeyDictionary[G1, mujoco.MjModel] = weakref.WeakKeyDictionary()


def _unconstrained(robot: G1) -> mujoco.MjModel:
    """A copy of the robot's model with every constraint (contacts, limits, friction loss) disabled; made
    once per robot and kept as long as the robot is (as :func:`phygile.robot.contact.surface_sets`)."""
    if robot not in _UNCONSTRAINED:
        m = copy.deepcopy(robot.model)
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        _UNCONSTRAINED[robot] = m
    return _UNCONSTRAINED[robot]


def foot_wrenches(jac_base: np.ndarray, h_base: np.ndarray, moment_weight: float = 100.0) -> np.ndarray:
    """(K, 6) wrenches [force, moment] of K stance feet with ``Σ_k jac_base[k]ᵀ w_k = h_base``, weighted
    minimum norm (moments cost ``moment_weight`` × forces); ``jac_base`` (K, 6, 6) is each foot's wrench
    Jacobian restricted to the floating base's six velocities. Unilateral: feet whose normal force (z) would be
    negative are dropped (zero wrench) and the others solved again; no foot left, all zeros."""
    k = jac_base.shape[0]
    w = np.zeros((k, 6))
    active = list(range(k))
    weight_inv = np.diag(np.r_[np.ones(3), np.full(3, 1.0 / moment_weight)])
    while active:
        a = np.concatenate([jac_base[i].T for i in active], axis=1)  # (6, 6n)
        wi = np.kron(np.eye(len(active)), weight_inv)
        sol = wi @ a.T @ np.linalg.lstsq(a @ wi @ a.T, h_base, rcond=None)[0]
        sol = sol.reshape(len(active), 6)
        if (sol[:, 2] >= 0).all():
            w[active] = sol
            break
        active = [i for i, s in zip(active, sol, strict=True) if s[2] >= 0]
    return w


def reference_torques(robot: G1, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray, foot_low: np.ndarray,
                      contact_height: float = 0.03, moment_weight: float = 100.0) -> np.ndarray:
    """(T, 29) joint torques (N·m) of the reference (module docstring): ``qpos`` (T, 36), ``qvel`` / ``qacc``
    (T, 35), ``foot_low`` (T, 2) each foot's lowest point (m; :func:`phygile.robot.contact.foot_lowest_points`)."""
    m = _unconstrained(robot)
    d = mujoco.MjData(m)
    feet = [robot.body_id(n) for n in FOOT_BODIES]
    effort = robot.effort_limits
    out = np.zeros((qpos.shape[0], NUM_DOF))
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for t in range(qpos.shape[0]):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[t], qvel[t], qacc[t]
        mujoco.mj_inverse(m, d)
        h = d.qfrc_inverse
        tau = h[6:].copy()
        stance = [k for k in range(2) if foot_low[t, k] < contact_height]
        if stance:
            jac = []
            for k in stance:
                b = feet[k]
                point = d.xpos[b] + d.xmat[b].reshape(3, 3) @ SOLE_POINT
                mujoco.mj_jac(m, d, jp, jr, point, b)
                jac.append(np.vstack([jp, jr]))
            w = foot_wrenches(np.stack([j[:, :6] for j in jac]), h[:6], moment_weight)
            for j, wk in zip(jac, w, strict=True):
                tau -= j[:, 6:].T @ wk
        out[t] = np.clip(tau, -effort, effort)
    return out
