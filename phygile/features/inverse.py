"""262-D features → robot motion (root pose + 29 joint angles) in the canonical frame.

Inverse of :mod:`phygile.features.extract` (paper, "Robot Motion Representation": the generated
features are converted back to joint-space references for the tracker). Tolerates slightly
non-orthonormal 6D rotations from a network (Gram–Schmidt in :func:`sixd_to_mat`).

* **Pelvis tilt** (pelvis orientation in H_t). For a direct child c of the pelvis with hinge axis a
  (child frame) and fixed parent→child rotation R_off (``model.body_quat``), R_c = R_p R_off Rot(a, q),
  hence R_c a = R_p (R_off a) whatever q. With b_i = R_c,i a_i (from the features) and u_i = R_off,i a_i
  (from the model) for the hip-pitch links and the waist-yaw link, R_p^H is the weighted Kabsch/SVD fit
  (det +1); its residual yaw is removed (the heading frame has none by definition).
* **Joint angles**: Q = R_offᵀ R_parentᵀ R_child, q = signed twist of Q about a, 2·atan2(vec·a, w)
  (+ ``qpos0``), parents resolved through ``model.body_parentid``; optional clamp to joint limits.
* **Heading** by integration: R_0 = R_p^H(0) (ψ_0 = 0); R'_{t+1} = exp(H_t ω_t dt) R_t,
  ψ_{t+1} = yaw(R'_{t+1}); R_{t+1} = Rz(ψ_{t+1}) R_p^H(t+1) (tilt from the rotation features, heading
  from the integration, so no tilt drift accumulates).
* **Root**: xy by p_{t+1} = p_t + (H_t v_t dt)_xy from the origin; z = the root-height feature.
"""

from __future__ import annotations

import numpy as np

from phygile.core.rotations import (
    mat_to_quat,
    quat_exp,
    quat_mul,
    quat_normalize,
    quat_to_mat,
    quat_yaw,
    sixd_to_mat,
    yaw_quat,
)
from phygile.data.motion import MotionClip
from phygile.features import layout as L
from phygile.robot.g1 import G1, NUM_DOF


def kabsch(u: np.ndarray, b: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotations R (T, 3, 3), det +1, minimising Σ_i w_i |R u_i − b_i|²; u (K, 3), b (T, K, 3)."""
    w = np.ones(u.shape[0]) if w is None else np.asarray(w, dtype=np.float64)
    h = np.einsum("k,tki,kj->tij", w, b, u)
    uu, _, vt = np.linalg.svd(h)
    det = np.linalg.det(uu @ vt)
    fix = np.ones(h.shape[:-1])
    fix[:, 2] = np.sign(det) + (det == 0)
    return (uu * fix[:, None, :]) @ vt


def remove_yaw(rot: np.ndarray) -> np.ndarray:
    """Rz(−ψ) R, ψ = heading of R (atan2 of its x-axis projected on the ground)."""
    psi = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    r0, r1 = rot[..., 0, :], rot[..., 1, :]
    return np.stack([c * r0 + s * r1, c * r1 - s * r0, rot[..., 2, :]], axis=-2)


def twist_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle of the twist of quaternions q (..., 4) about unit ``axis`` (..., 3), in (−π, π]."""
    ang = 2.0 * np.arctan2(np.sum(q[..., 1:] * axis, axis=-1), q[..., 0])
    return np.where(ang > np.pi, ang - 2 * np.pi, np.where(ang <= -np.pi, ang + 2 * np.pi, ang))


def _joint_structure(robot: G1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_off (29,3,3), parent index into [29 joint bodies, pelvis] (29,), pelvis-children mask (29,))."""
    m = robot.model
    bodies = [int(b) for b in robot.joint_bodies]
    slot = {b: i for i, b in enumerate(bodies)} | {int(robot.root_body): NUM_DOF}
    parents = []
    for b in bodies:
        p = int(m.body_parentid[b])
        if p not in slot:
            raise ValueError(f"body {robot.body_names[b]}: parent {robot.body_names[p]} is neither a joint body nor the root")
        parents.append(slot[p])
    r_off = quat_to_mat(m.body_quat[bodies])
    parents_arr = np.asarray(parents)
    return r_off, parents_arr, parents_arr == NUM_DOF


def pelvis_tilt(robot: G1, body_rot: np.ndarray) -> np.ndarray:
    """Pelvis orientation in the heading frame (T, 3, 3) from the 29 child-body rotations (T, 29, 3, 3)."""
    r_off, _, direct = _joint_structure(robot)
    axes = robot.joint_axes / np.linalg.norm(robot.joint_axes, axis=-1, keepdims=True)
    u = np.einsum("kij,kj->ki", r_off[direct], axes[direct])
    b = np.einsum("tkij,kj->tki", body_rot[:, direct], axes[direct])
    return remove_yaw(kabsch(u, b))


def joint_angles(robot: G1, body_rot: np.ndarray, pelvis_rot: np.ndarray, clamp: bool = False) -> np.ndarray:
    """Joint angles (T, 29) from child-body rotations (T, 29, 3, 3) and the pelvis rotation (T, 3, 3)."""
    r_off, parents, _ = _joint_structure(robot)
    all_rot = np.concatenate([body_rot, pelvis_rot[:, None]], axis=1)
    parent_rot = all_rot[:, parents]
    rel = np.einsum("kji,tklj,tklm->tkim", r_off, parent_rot, body_rot)  # R_offᵀ R_pᵀ R_c
    axes = robot.joint_axes / np.linalg.norm(robot.joint_axes, axis=-1, keepdims=True)
    q = twist_angle(mat_to_quat(rel), axes) + robot.model.qpos0[robot.qpos_adr]
    if clamp:
        q = np.clip(q, robot.joint_limits[:, 0], robot.joint_limits[:, 1])
    return q


def integrate_root(
    tilt_quat: np.ndarray, angvel: np.ndarray, linvel: np.ndarray, height: np.ndarray, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Root position (T, 3) and wxyz quaternion (T, 4) from heading-frame velocities (see module doc)."""
    t = tilt_quat.shape[0]
    dt = 1.0 / fps
    psi = np.zeros(t)
    quat = np.empty((t, 4))
    quat[0] = tilt_quat[0]
    for i in range(t - 1):
        c, s = np.cos(psi[i]), np.sin(psi[i])
        wx, wy, wz = angvel[i]
        w_world = np.array([c * wx - s * wy, s * wx + c * wy, wz])
        psi[i + 1] = quat_yaw(quat_mul(quat_exp(w_world * dt), quat[i]))
        quat[i + 1] = quat_mul(yaw_quat(psi[i + 1]), tilt_quat[i + 1])
    c, s = np.cos(psi), np.sin(psi)
    step = np.stack([c * linvel[:, 0] - s * linvel[:, 1], s * linvel[:, 0] + c * linvel[:, 1]], -1) * dt
    pos = np.zeros((t, 3))
    pos[1:, :2] = np.cumsum(step[:-1], axis=0)
    pos[:, 2] = height
    return pos, quat_normalize(quat)


def features_to_motion(
    robot: G1, feats: np.ndarray, fps: float, clamp: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root_pos (T,3), root_quat (T,4) wxyz, dof_pos (T,29)) in the canonical frame from (T, 262)."""
    f = np.asarray(feats, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != L.DIM:
        raise ValueError(f"features must be (T, {L.DIM}), got {f.shape}")
    t = f.shape[0]
    body_rot = sixd_to_mat(f[:, L.ROT6D].reshape(t, NUM_DOF, 6))
    tilt = pelvis_tilt(robot, body_rot)
    dof = joint_angles(robot, body_rot, tilt, clamp=clamp)
    pos, quat = integrate_root(mat_to_quat(tilt), f[:, L.ROOT_ANGVEL], f[:, L.ROOT_LINVEL], f[:, L.ROOT_HEIGHT], fps)
    return pos, quat, dof


def features_to_clip(
    robot: G1, feats: np.ndarray, fps: float, clip_id: str = "generated", clamp: bool = False
) -> MotionClip:
    """:func:`features_to_motion` packed as a :class:`MotionClip`."""
    pos, quat, dof = features_to_motion(robot, feats, fps, clamp=clamp)
    return MotionClip(clip_id, fps, pos, quat, dof)
