"""Batched torch quaternion helpers (the GMT MDP, the MuJoCo Warp backend). Quaternions are **wxyz** (MuJoCo's order).

Same conventions as the numpy :mod:`phygile.core.rotations`: ``a ⊗ b`` applies b then a; rotation
matrices act on column vectors (``v_world = R @ v_body``); the 6D rotation is the first two *columns*
of R ordered (R00, R10, R20, R01, R11, R21). Every function broadcasts over leading dimensions.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor


def quat_normalize(q: Tensor) -> Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_conj(q: Tensor) -> Tensor:
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a ⊗ b (apply b, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (...,3) by unit quaternions q (...,4): body → world."""
    w = q[..., :1]
    u = q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def quat_rotate_inv(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors by the inverse of q: world → body."""
    return quat_rotate(quat_conj(q), v)


def quat_to_mat(q: Tensor) -> Tensor:
    w, x, y, z = q.unbind(-1)
    m = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def quat_to_6d(q: Tensor) -> Tensor:
    """6D rotation (Zhou et al. 2019): first two columns of R, ordered (R00, R10, R20, R01, R11, R21)."""
    m = quat_to_mat(q)
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def quat_yaw(q: Tensor) -> Tensor:
    """Heading angle of the body x-axis projected on the ground plane (rad)."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def axis_quat(axis: int, angle: Tensor) -> Tensor:
    """Quaternion (wxyz) of a rotation by ``angle`` about the coordinate axis ``axis`` (0 = x, 1 = y, 2 = z);
    the argument order of :func:`phygile.core.rotations.quat_from_axis_angle`."""
    h = 0.5 * angle
    zero = torch.zeros_like(h)
    xyz = [zero, zero, zero]
    xyz[axis] = torch.sin(h)
    return torch.stack([torch.cos(h), *xyz], dim=-1)


def yaw_to_quat(yaw: Tensor) -> Tensor:
    """Quaternion of a rotation by ``yaw`` about world +Z."""
    return axis_quat(2, yaw)


def yaw_quat(q: Tensor) -> Tensor:
    """The yaw-only (heading) part of q."""
    return yaw_to_quat(quat_yaw(q))


def quat_log(q: Tensor) -> Tensor:
    """Rotation vector (axis·angle, angle ∈ [0, π]) of unit quaternions (sign-invariant)."""
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-9, angle / s.clamp_min(1e-9), torch.full_like(s, 2.0))
    return v * scale


def quat_angle(q: Tensor) -> Tensor:
    """Rotation angle ∈ [0, π] of unit quaternions."""
    return 2 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0].abs())


def quat_error_angle(a: Tensor, b: Tensor) -> Tensor:
    """Angle ∈ [0, π] of the relative rotation a⁻¹ ⊗ b (mjlab ``quat_error_magnitude``)."""
    return quat_angle(quat_mul(quat_conj(a), b))


def axis_angle_error(a: Tensor, b: Tensor) -> Tensor:
    """Rotation vector (world frame) taking orientation b to a: log(a ⊗ b⁻¹)."""
    return quat_log(quat_mul(a, quat_conj(b)))


def projected_gravity(q: Tensor) -> Tensor:
    """Unit gravity (0, 0, −1) expressed in the body frame of q."""
    g = torch.zeros(q.shape[:-1] + (3,), dtype=q.dtype, device=q.device)
    g[..., 2] = -1.0
    return quat_rotate_inv(q, g)


def frame_transform(pos: Tensor, quat: Tensor, p: Tensor, q: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
    """Express world pose (p, q) in the frame (pos, quat): (R⁻¹(p − pos), quat⁻¹ ⊗ q)."""
    p_rel = quat_rotate_inv(quat, p - pos)
    q_rel = None if q is None else quat_mul(quat_conj(quat).expand(q.shape), q)
    return p_rel, q_rel
