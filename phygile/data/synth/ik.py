"""Leg inverse kinematics: 6-DoF ankle-roll-link pose targets for both legs given the pelvis pose.

Damped least squares (Levenberg–Marquardt style) per frame with ``mj_kinematics`` + ``mj_jacBody``,
warm-started from the previous frame's solution and clamped to the (margin-shrunk) joint limits.
The two legs are decoupled once the pelvis pose is given, so each solve is two 6×6 systems.
"""

from __future__ import annotations

import mujoco
import numpy as np

from phygile.core.rotations import quat_to_mat
from phygile.robot.g1 import G1

LEG_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
#: Sole sphere centres in the ankle_roll_link frame (x, z) and their radius (Menagerie G1).
SOLE_X = (-0.05, 0.12)
SOLE_Z = -0.03
SOLE_RADIUS = 0.005


def ankle_height(pitch: np.ndarray | float) -> np.ndarray:
    """Ankle-roll-link origin height that puts the lowest sole sphere bottom on z = 0 for a foot pitch."""
    p = np.asarray(pitch, dtype=np.float64)
    zs = np.stack([-x * np.sin(p) + SOLE_Z * np.cos(p) for x in SOLE_X], axis=-1)
    return -(zs.min(axis=-1) - SOLE_RADIUS)


def safe_limits(robot: G1, margin: float = 0.02) -> np.ndarray:
    """Joint limits (29, 2) shrunk by ``margin`` rad on each side."""
    lim = robot.joint_limits.copy()
    lim[:, 0] += margin
    lim[:, 1] -= margin
    return lim


class LegIK:
    """Per-frame damped-least-squares IK for both legs (joints 0..11 in Unitree order)."""

    def __init__(self, robot: G1, margin: float = 0.02, damping: float = 1e-4, iters: int = 20,
                 tol: float = 1e-6) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = mujoco.MjData(self.model)
        self.bodies = [robot.body_id(n) for n in LEG_BODIES]
        self.dofs = [robot.dof_adr[0:6], robot.dof_adr[6:12]]
        self.lim = safe_limits(robot, margin)[:12]
        self.damping = damping
        self.iters = iters
        self.tol = tol
        self.guess = np.clip(np.array([-0.3, 0.0, 0.0, 0.6, -0.3, 0.0] * 2), self.lim[:, 0], self.lim[:, 1])
        self.retry_tol = 1e-2
        self.max_step = 0.25
        self._e = np.empty(6)
        self._jac = np.empty((6, 6))
        self._jp = np.zeros((3, self.model.nv))
        self._jr = np.zeros((3, self.model.nv))

    def solve(self, root_pos: np.ndarray, root_quat: np.ndarray, foot_pos: np.ndarray, foot_quat: np.ndarray,
              q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Leg angles (T, 12) and the final task-space residual norm per frame (T,).

        ``root_quat`` and ``foot_quat`` are wxyz; ``foot_pos``/``foot_quat`` are (T, 2, ·) for (left, right).
        """
        t = root_pos.shape[0]
        rmat = quat_to_mat(foot_quat)  # (T, 2, 3, 3)
        out = np.empty((t, 12))
        res = np.empty(t)
        q = np.clip(np.asarray(q0, dtype=np.float64).copy(), self.lim[:, 0], self.lim[:, 1])
        d = self.data
        d.qpos[:] = 0.0
        prev = q.copy()
        for i in range(t):
            d.qpos[0:3] = root_pos[i]
            d.qpos[3:7] = root_quat[i]
            start = np.clip(2 * q - prev, self.lim[:, 0], self.lim[:, 1])  # constant-velocity warm start
            prev = q.copy()
            q, res[i] = self._solve_frame(start, foot_pos[i], rmat[i])
            if res[i] > self.retry_tol:  # lost the branch: restart from the previous frame / the guess
                for start in (prev, self.guess):
                    q2, r2 = self._solve_frame(start.copy(), foot_pos[i], rmat[i], iters=2 * self.iters)
                    if r2 < res[i]:
                        q, res[i] = q2, r2
            out[i] = q
        return out, res

    def _solve_frame(self, q: np.ndarray, tpos: np.ndarray, tmat: np.ndarray,
                     iters: int | None = None) -> tuple[np.ndarray, float]:
        m, d = self.model, self.data
        lam = self.damping * np.eye(6)
        err_norm = np.inf
        for _ in range(iters or self.iters):
            d.qpos[7:19] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err_norm = 0.0
            for leg, (b, dofs) in enumerate(zip(self.bodies, self.dofs, strict=True)):
                e = self._e
                e[:3] = tpos[leg] - d.xpos[b]
                r = tmat[leg] @ d.xmat[b].reshape(3, 3).T
                e[3], e[4], e[5] = 0.5 * (r[2, 1] - r[1, 2]), 0.5 * (r[0, 2] - r[2, 0]), 0.5 * (r[1, 0] - r[0, 1])
                en = float(np.sqrt(e @ e))
                err_norm = max(err_norm, en)
                if en < self.tol:
                    continue
                mujoco.mj_jacBody(m, d, self._jp, self._jr, b)
                jac = self._jac
                jac[:3] = self._jp[:, dofs]
                jac[3:] = self._jr[:, dofs]
                dq = jac.T @ np.linalg.solve(jac @ jac.T + lam, e)
                scale = min(1.0, self.max_step / (np.abs(dq).max() + 1e-12))
                q[6 * leg: 6 * leg + 6] += scale * dq
            np.clip(q, self.lim[:, 0], self.lim[:, 1], out=q)
            if err_norm < self.tol:
                break
        return q, err_norm
