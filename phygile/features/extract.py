"""Motion clip → 262-D robot features (paper, "Robot Motion Representation"; layout in :mod:`.layout`).

Conventions (world z up, quaternions wxyz, rotation matrices map body → world):

* **Canonical heading** (appendix "Canonical Heading"). The whole clip is rotated about world z so
  the first frame's pelvis heading is 0 (pelvis faces +X) and shifted so the root's xy is the origin at
  frame 0. Only yaw is removed; pitch and roll are kept. Heading ψ = :func:`quat_yaw` = atan2 of the
  pelvis x-axis projected on the ground (undefined only when that axis is vertical). FK (MuJoCo
  ``mj_kinematics``) runs on the canonical clip.
* **Heading frame** H_t = Rz(ψ_t), ψ_t the pelvis heading of frame t. Every vector feature is expressed
  in H_t, so the features are invariant to a global yaw rotation + xy translation of the input.
* **Velocities** are forward differences with dt = 1/fps, each expressed in the frame-t heading frame:
  root linear v_t = H_tᵀ (p_{t+1} − p_t)/dt; root angular ω_t = H_tᵀ log(R_{t+1} R_tᵀ)/dt (the world
  angular velocity, rotated into H_t); the 13 VEL_POINTS likewise H_tᵀ (x_{t+1} − x_t)/dt. The last frame
  repeats the previous frame's velocities; a single-frame clip gets zeros.
* **Root height** = pelvis z (world). **p_ric** = H_tᵀ (x_point − p_root), full 3D, for the 12 RIC_POINTS.
* **R_6d**: for each of the 29 joint child bodies (JOINT_NAMES order), the first two columns
  (:func:`mat_to_6d`) of H_tᵀ R_body — its orientation in the heading frame, pitch/roll included.
* **Contacts.** The paper thresholds "ankle height < 0.05 m", but the G1 ankle_pitch origin is 5.4 cm
  and the ankle_roll origin 3.6 cm above the floor when standing, so raw origin height would never (or
  always) fire. We threshold the height above the body's own *flat-foot stance height* instead:
  a foot channel is 1 when ``z_origin − offset < foot_height`` and the origin's horizontal speed (the
  forward-difference velocity above, m/s) ``< foot_speed``. ``offset`` is the origin's height above the
  lowest collision point of the body's subtree (the sole) in the all-zero joint pose, computed from the
  model (≈ 0.035 m for ankle_roll, ≈ 0.035 + 0.0176 m for ankle_pitch). A hand channel is 1 when the
  palm site's absolute z ``< hand_height``.

Speed: FK is one ``mj_kinematics`` per frame on a reused ``MjData`` copying only body ``xpos``/``xmat``
(sites are recomputed from their parent bodies); everything after FK is vectorized numpy.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from phygile.core.params import bounded, from_params
from phygile.core.rotations import quat_conj, quat_log, quat_mul, quat_rotate, quat_yaw, yaw_quat
from phygile.data.motion import MotionClip
from phygile.features import layout as L
from phygile.robot.g1 import FOOT_CONTACT_BODIES, G1, HAND_CONTACT_POINTS, RIC_POINTS, VEL_POINTS
from phygile.robot.kinematics import surface_points


@dataclass
class FeatureConfig:
    """Feature params (``params.yaml: features``). Thresholds in metres and m/s."""

    fps: float = bounded(30.0, gt=0)
    foot_height: float = bounded(0.05, gt=0)
    foot_speed: float = bounded(0.01, gt=0)
    hand_height: float = bounded(0.10, gt=0)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> FeatureConfig:
        return from_params(cls, p, "features")


# -- canonical heading ---------------------------------------------------------------------------

def canonical_transform(root_pos: np.ndarray, root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The yaw quaternion (4,) and translation (3,) that canonicalize a clip: x' = q ⊗ x + shift."""
    q = yaw_quat(-quat_yaw(root_quat[0]))
    shift = -quat_rotate(q, root_pos[0])
    shift[2] = 0.0
    return q, shift


def canonicalize(root_pos: np.ndarray, root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate about z so frame 0 has heading 0 and shift so the frame-0 root xy is the origin."""
    q, shift = canonical_transform(root_pos, root_quat)
    pos = quat_rotate(q, root_pos) + shift
    quat = quat_mul(np.broadcast_to(q, root_quat.shape), root_quat)
    return pos, quat / np.linalg.norm(quat, axis=-1, keepdims=True)


def canonicalize_clip(clip: MotionClip) -> MotionClip:
    """:func:`canonicalize` applied to a :class:`MotionClip` (joint angles unchanged)."""
    pos, quat = canonicalize(clip.root_pos, clip.root_quat)
    return MotionClip(clip.clip_id, clip.fps, pos, quat, clip.dof_pos, clip.source, list(clip.captions))


# -- kinematics helpers --------------------------------------------------------------------------

def body_fk(robot: G1, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body positions (T, nbody, 3) and rotation matrices (T, nbody, 3, 3), one mj_kinematics per frame."""
    m = robot.model
    d = mujoco.MjData(m)
    q = np.ascontiguousarray(qpos, dtype=np.float64)
    t = q.shape[0]
    xpos = np.empty((t, m.nbody, 3))
    xmat = np.empty((t, m.nbody, 9))
    qv, pv, mv, kin = d.qpos, d.xpos, d.xmat, mujoco.mj_kinematics
    for qi, pi, mi in zip(q, xpos, xmat, strict=True):
        qv[:] = qi
        kin(m, d)
        pi[:] = pv
        mi[:] = mv
    return xpos, xmat.reshape(t, m.nbody, 3, 3)


def point_positions(robot: G1, names: Iterable[str], xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """World positions (T, P, 3) of named bodies / sites from body FK (site = body pose ∘ site_pos)."""
    m = robot.model
    refs = [robot.point_ref(n) for n in names]
    bodies = np.array([int(m.site_bodyid[i]) if k == "site" else i for k, i in refs])
    out = xpos[:, bodies]
    for p, (kind, idx) in enumerate(refs):
        if kind == "site":
            out[:, p] += xmat[:, bodies[p]] @ m.site_pos[idx]
    return out


def _subtree(model: mujoco.MjModel, body: int) -> set[int]:
    out = {body}
    for b in range(body + 1, model.nbody):
        if int(model.body_parentid[b]) in out:
            out.add(b)
    return out


def stance_offsets(robot: G1, names: Iterable[str] = FOOT_CONTACT_BODIES) -> np.ndarray:
    """Height (m) of each body's origin above its subtree's lowest collision point, all-zero joint pose."""
    cache = robot.__dict__.setdefault("_phygile_stance_offsets", {})
    key = tuple(names)
    if key in cache:
        return cache[key]
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    d.qpos[3] = 1.0
    mujoco.mj_kinematics(m, d)
    gid, local = surface_points(robot)
    z = d.geom_xpos[gid, 2] + np.einsum("pj,pj->p", d.geom_xmat[gid].reshape(-1, 3, 3)[:, 2, :], local)
    z -= np.where(m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE, m.geom_size[gid, 0], 0.0)
    out = []
    for name in key:
        b = robot.body_id(name)
        sub = np.isin(m.geom_bodyid[gid], sorted(_subtree(m, b)))
        if not np.any(sub):
            raise ValueError(f"body '{name}' has no collision geometry in its subtree")
        out.append(d.xpos[b, 2] - z[sub].min())
    cache[key] = np.asarray(out)
    return cache[key]


# -- small pure pieces ---------------------------------------------------------------------------

def to_heading(v: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """H_tᵀ v for vectors v (T, ..., 3); cos/sin of ψ_t shaped (T,) ."""
    shape = (-1,) + (1,) * (v.ndim - 2)
    c, s = cos.reshape(shape), sin.reshape(shape)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x + s * y, c * y - s * x, v[..., 2]], axis=-1)


def forward_diff(x: np.ndarray, dt: float) -> np.ndarray:
    """(x_{t+1} − x_t)/dt along axis 0, last frame repeating the previous one (zeros if T == 1)."""
    out = np.zeros_like(x)
    if x.shape[0] > 1:
        out[:-1] = (x[1:] - x[:-1]) / dt
        out[-1] = out[-2]
    return out


def angular_velocity(quat: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity log(R_{t+1} R_tᵀ)/dt (T, 3), forward difference as :func:`forward_diff`."""
    out = np.zeros((*quat.shape[:-1], 3))
    if quat.shape[0] > 1:
        out[:-1] = quat_log(quat_mul(quat[1:], quat_conj(quat[:-1]))) / dt
        out[-1] = out[-2]
    return out


def foot_contacts(
    height: np.ndarray, vel: np.ndarray, offsets: np.ndarray, cfg: FeatureConfig
) -> np.ndarray:
    """Foot flags (T, F): height above stance < foot_height and horizontal speed < foot_speed."""
    speed = np.linalg.norm(vel[..., :2], axis=-1)
    return ((height - offsets < cfg.foot_height) & (speed < cfg.foot_speed)).astype(np.float32)


def hand_contacts(height: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """Hand flags (T, H): palm-site absolute z < hand_height."""
    return (height < cfg.hand_height).astype(np.float32)


# -- extraction ----------------------------------------------------------------------------------

def _index(ids: np.ndarray) -> slice | np.ndarray:
    """A slice when ``ids`` is a contiguous ascending run (a view instead of a gather)."""
    ids = np.asarray(ids)
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


def _heading_into(out: np.ndarray, v: np.ndarray, c: np.ndarray, s: np.ndarray) -> None:
    """out[...] = H_tᵀ v, writing straight into a (float32) feature view; c, s broadcastable to v[..., 0]."""
    x, y = v[..., 0], v[..., 1]
    out[..., 0] = c * x + s * y
    out[..., 1] = c * y - s * x
    out[..., 2] = v[..., 2]


def extract_features(robot: G1, clip: MotionClip, cfg: FeatureConfig | None = None) -> np.ndarray:
    """Features (T, 262) float32 of a clip already at ``cfg.fps`` (see module docstring)."""
    cfg = cfg or FeatureConfig()
    if abs(clip.fps - cfg.fps) > 1e-6 * cfg.fps:
        raise ValueError(f"clip {clip.clip_id}: fps {clip.fps} != features fps {cfg.fps} (resample at ingest)")
    t = clip.num_frames
    if t == 0:
        return np.zeros((0, L.DIM), dtype=np.float32)
    dt = 1.0 / cfg.fps
    root_pos, root_quat = canonicalize(clip.root_pos, clip.root_quat)
    xpos, xmat = body_fk(robot, np.concatenate([root_pos, root_quat, clip.dof_pos], axis=1))
    psi = quat_yaw(root_quat)
    c, s = np.cos(psi), np.sin(psi)
    c1, s1 = c[:, None], s[:, None]

    feats = np.empty((t, L.DIM), dtype=np.float32)
    _heading_into(feats[:, L.ROOT_ANGVEL], angular_velocity(root_quat, dt), c, s)
    _heading_into(feats[:, L.ROOT_LINVEL], forward_diff(root_pos, dt), c, s)
    feats[:, L.ROOT_HEIGHT] = root_pos[:, 2]

    pts = point_positions(robot, VEL_POINTS, xpos, xmat)  # the 12 RIC_POINTS, then the root
    n_ric = len(RIC_POINTS)
    _heading_into(feats[:, L.P_RIC].reshape(t, n_ric, 3), pts[:, :n_ric] - root_pos[:, None], c1, s1)

    # 6D of H_tᵀ R: columns 0, 1 of each body matrix; its rows 0 and 1 are rotated by −ψ_t, row 2 kept.
    rot = xmat[:, _index(robot.joint_bodies), :, :2]  # (T, 29, row, column)
    nb = rot.shape[1]
    r0 = np.ascontiguousarray(rot[:, :, 0]).reshape(t, -1)
    r1 = np.ascontiguousarray(rot[:, :, 1]).reshape(t, -1)
    out = feats[:, L.ROT6D].reshape(t, nb, 2, 3)  # (T, 29, column, row) = mat_to_6d order
    out[..., 0] = (c1 * r0 + s1 * r1).reshape(t, nb, 2)
    out[..., 1] = (c1 * r1 - s1 * r0).reshape(t, nb, 2)
    out[..., 2] = rot[:, :, 2]

    world_vel = forward_diff(pts, dt)
    _heading_into(feats[:, L.LOCAL_VEL].reshape(t, len(VEL_POINTS), 3), world_vel, c1, s1)

    foot = [VEL_POINTS.index(n) for n in FOOT_CONTACT_BODIES]
    feats[:, L.FOOT_CONTACT] = foot_contacts(pts[:, foot, 2], world_vel[:, foot], stance_offsets(robot), cfg)
    hand = [VEL_POINTS.index(n) for n in HAND_CONTACT_POINTS]
    feats[:, L.HAND_CONTACT] = hand_contacts(pts[:, hand, 2], cfg)
    return feats


def extract_features_batch(
    robot: G1, clips: Iterable[MotionClip], cfg: FeatureConfig | None = None
) -> dict[str, np.ndarray]:
    """``{clip_id: features (T, 262) float32}`` for many clips (input order kept)."""
    cfg = cfg or FeatureConfig()
    out: dict[str, np.ndarray] = {}
    for clip in clips:
        if clip.clip_id in out:
            raise ValueError(f"duplicate clip id {clip.clip_id}")
        out[clip.clip_id] = extract_features(robot, clip, cfg)
    return out
