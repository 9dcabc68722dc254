"""Floor contact clean-up of a G1 motion from a stance mask: floor alignment, stance-foot pinning.

Shared by the generator's post-processing (:mod:`phygile.gen.contact`, stance from the contact channels)
and the retargeter (:mod:`phygile.retarget`, stance from the human feet). ``stance`` is (T, 2) bool, left /
right, in the order of :data:`phygile.robot.floor.FOOT_BODIES`.

* **floor alignment** (:func:`align_to_floor`): in a frame with a stance foot, the root is shifted vertically
  so that the lowest collision point of the lowest stance foot is at z = 0; between stance frames (flight)
  the shift is interpolated linearly, so a jump keeps its own height profile; no point of the body may be
  below the floor in any frame (the shift is raised where it would be);
* **stance-foot pinning** (:func:`pin_stance_feet`): damped least-squares IK on the six leg joints puts
  each stance foot's lowest collision point on the floor in every stance frame and holds its sole point's
  xy where the foot is lowest in the run, the foot's orientation kept near the motion's own (joint limits
  respected; the joint offsets fade in over ``blend`` frames before touch-down and out over ``blend``
  frames after lift-off). The floor row is the exact lowest point with a heel/toe-blended direction, so the
  IK cannot flip between heel and toe, and the orientation rows stop it from tipping a foot to reach (a
  position-only task put a toe 6 cm through the floor under a 4 cm pelvis dip). A contact that begins while
  the foot is still coming down, as generated landings do, is held on the floor, not above it. When the leg
  cannot reach (IK residual > ``max_residual``), the foot is re-planted where the motion puts it. Measured on
  round trips of 12 procedural and 6 real G1 clips against the earlier sole-point passes in docs/retarget.md;
* :func:`plant_on_floor` runs the three passes in order (alignment, pinning, then nothing below the floor);
* **root from feet** (:func:`remove_foot_sliding`): the root's horizontal path re-integrated so stance soles
  do not move.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from phygile.robot.floor import FOOT_BODIES, SOLE_POINT, sole_points
from phygile.robot.g1 import G1, JOINT_NAMES
from phygile.robot.kinematics import Kinematics, forward_kinematics, lowest_point, surface_points

_POINTS: weakref.WeakKeyDictionary[G1, tuple[tuple[np.ndarray, np.ndarray], list[tuple[np.ndarray, np.ndarray]]]] = \
    weakref.WeakKeyDictionary()


def surface_sets(robot: G1) -> tuple[tuple[np.ndarray, np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """Collision surface points (geom ids, local points) of the whole body and of each foot (left, right);
    computed once per robot (the mesh sampling costs ≈ 0.2 s, a clip's clean-up needs them three times)."""
    if robot not in _POINTS:
        gid, local = surface_points(robot)
        feet = [(gid[sel], local[sel]) for sel in
                (robot.model.geom_bodyid[gid] == robot.body_id(name) for name in FOOT_BODIES)]
        _POINTS[robot] = ((gid, local), feet)
    return _POINTS[robot]


def _interpolate(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` over frames where ``known`` is False (held at the ends)."""
    t = np.arange(len(values))
    if not known.any():
        return values.copy()
    return np.interp(t, t[known], values[known])


def foot_lowest_points(robot: G1, kin: Kinematics) -> np.ndarray:
    """(T, 2) height of each foot's lowest collision point, left / right (:data:`FOOT_BODIES` order)."""
    return np.stack([lowest_point(robot, kin, p) for p in surface_sets(robot)[1]], axis=1)


def align_to_floor(robot: G1, qpos: np.ndarray, stance: np.ndarray, kin: Kinematics | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Root height shifted so the lowest stance foot touches z = 0 (see module docstring); (qpos, shift per
    frame, :func:`foot_lowest_points` of the shifted motion). ``kin``: ``qpos``'s forward kinematics with
    geoms where the caller has it (computed otherwise)."""
    qpos = np.array(qpos, dtype=np.float64)
    kin = forward_kinematics(robot, qpos, with_geoms=True) if kin is None else kin
    feet = foot_lowest_points(robot, kin)  # (T, 2)
    body_low = lowest_point(robot, kin, surface_sets(robot)[0])
    in_stance = stance.any(axis=1)
    stance_low = np.where(stance, feet, np.inf).min(axis=1)
    shift = _interpolate(np.where(in_stance, -stance_low, 0.0), in_stance)
    if not in_stance.any():  # no contact predicted at all: rest the lowest point on the floor
        shift = -body_low
    shift = np.maximum(shift, -body_low)  # nothing below the floor
    qpos[:, 2] += shift
    return qpos, shift, feet + shift[:, None]


def remove_foot_sliding(robot: G1, qpos: np.ndarray, stance: np.ndarray) -> tuple[np.ndarray, float]:
    """Root xy re-integrated so that feet in stance in two consecutive frames do not move horizontally."""
    qpos = np.array(qpos, dtype=np.float64)
    if len(qpos) < 2:
        return qpos, 0.0
    kin = forward_kinematics(robot, qpos)
    soles = sole_points(robot, kin.xpos, kin.xmat)[..., :2]  # (T, 2, 2)
    held = stance[1:] & stance[:-1]  # (T-1, 2)
    slide = np.diff(soles, axis=0)  # (T-1, 2 feet, xy)
    n = held.sum(axis=1, keepdims=True)
    correction = np.where(n > 0, (slide * held[..., None]).sum(axis=1) / np.maximum(n, 1), 0.0)  # (T-1, xy)
    qpos[1:, :2] -= np.cumsum(correction, axis=0)
    return qpos, float(np.linalg.norm(correction, axis=1).sum())


def majority3(mask: np.ndarray) -> np.ndarray:
    """A frame mask (T, ...) cleaned of one-frame flicker: each frame takes the majority of itself and its two
    neighbours (the ends count twice); masks of under 3 frames are returned as they are."""
    m = np.asarray(mask, bool)
    if len(m) < 3:
        return m
    p = np.concatenate([m[:1], m, m[-1:]]).astype(int)
    return (p[:-2] + p[1:-1] + p[2:]) >= 2


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a 1-D mask, in order."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _sole_point(m: Any, d: Any, qpos: np.ndarray, body: int) -> np.ndarray:
    """The sole point of ``body`` at ``qpos`` (``mj_kinematics`` on ``d``, which is left at that pose)."""
    import mujoco

    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return d.xpos[body] + d.xmat[body].reshape(3, 3) @ SOLE_POINT


def _fade(offsets: np.ndarray, stance: np.ndarray, blend: int) -> np.ndarray:
    """Stance-frame joint offsets faded out over the ``blend`` swing frames after lift-off and in over the
    ``blend`` swing frames before touch-down (weight 1 − k/(blend+1) at k frames from the nearest stance frame
    on that side); a swing frame within reach of both keeps the fade-out."""
    n, t = len(offsets), np.arange(len(offsets))
    last = np.maximum.accumulate(np.where(stance, t, -1))  # the latest stance frame at or before t (-1: none)
    nxt = np.minimum.accumulate(np.where(stance, t, n)[::-1])[::-1]  # the next one at or after t (n: none)
    k_out, k_in = t - last, nxt - t
    fade_out = ~stance & (last >= 0) & (k_out <= blend)
    fade_in = ~stance & ~fade_out & (nxt < n) & (k_in <= blend)
    out = offsets.copy()
    out[fade_out] = offsets[last[fade_out]] * (1 - k_out[fade_out] / (blend + 1))[:, None]
    out[fade_in] = offsets[nxt[fade_in]] * (1 - k_in[fade_in] / (blend + 1))[:, None]
    return out


def _foot_points(m: Any, d: Any, points: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """World positions (P, 3) of a foot's collision points at ``d``'s kinematics and their lowest heights (P,)
    (a sphere's bottom, as :func:`phygile.robot.kinematics.lowest_point` counts it)."""
    import mujoco

    gid, local = points
    world = d.geom_xpos[gid] + np.einsum("pij,pj->pi", d.geom_xmat[gid].reshape(-1, 3, 3), local)
    radius = np.where(m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE, m.geom_size[gid, 0], 0.0)
    return world, world[:, 2] - radius


def _foot_contact_row(m: Any, d: Any, points: tuple[np.ndarray, np.ndarray], body: int, jac: np.ndarray,
                      softness: float) -> tuple[float, np.ndarray]:
    """Height of the foot's lowest collision point at ``d``'s pose and a z Jacobian row for it (1, nv).

    The value is the exact minimum over the foot's points; the row is the z Jacobian at their soft-min
    weighted mean (weights softmax(−(z − z_min) / ``softness``)), so it blends heel and toe where they are
    level instead of flipping between them (Jacobians are affine in the point for one rigid body)."""
    import mujoco

    world, z = _foot_points(m, d, points)
    w = np.exp(-(z - z.min()) / softness)
    mujoco.mj_jac(m, d, jac, None, (w / w.sum()) @ world, body)
    return float(z.min()), jac[2:3].copy()


def _orientation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking ``current`` towards ``target`` (3×3 matrices; small-angle form)."""
    return 0.5 * np.cross(current.T, target.T).sum(axis=0)


def pin_stance_feet(robot: G1, qpos: np.ndarray, stance: np.ndarray, low: np.ndarray | None = None,
                    blend: int = 3, iters: int = 12, damping: float = 1e-3, tol: float = 1e-4,
                    max_residual: float = 0.02, softness: float = 0.002, orientation_weight: float = 0.1,
                    knee_start: float = 0.1) -> np.ndarray:
    """Leg IK: each stance foot on the floor, its sole point's xy held per stance run (module docstring).

    Per stance frame, damped least-squares on the side's six leg joints (limits respected) with six rows:
    the sole point's xy at the run's plant (the sole where the foot is lowest in the run, ``low`` its
    :func:`foot_lowest_points`, recomputed when not given), the foot's lowest collision point at z = 0
    (:func:`_foot_contact_row`: the exact minimum, a heel/toe-blended direction), and the foot's orientation
    kept at the motion's own (× ``orientation_weight`` m/rad: a foot rolls onto its heel or toe as the
    motion does, with that edge on the floor). A foot below the floor starts the iteration with its knee
    bent at least ``knee_start`` rad, off the straight-knee singularity where a leg has no first-order
    vertical reach (a foot above the floor on a straight leg is out of reach either way).
    A foot the leg cannot put there (position residual > ``max_residual``) is re-planted where the motion
    puts it. The joint offsets fade in over ``blend`` frames before touch-down and out after lift-off."""
    import mujoco

    m = robot.model
    d = mujoco.MjData(m)
    qpos = np.array(qpos, dtype=np.float64)
    out = qpos.copy()
    shape = (len(qpos), len(FOOT_BODIES))
    if low is None:
        low = foot_lowest_points(robot, forward_kinematics(robot, qpos, with_geoms=True)) if len(qpos) else \
            np.zeros(shape)
    elif np.shape(low) != shape:
        raise ValueError(f"pin_stance_feet: low has shape {np.shape(low)}, expected {shape}")
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for side, body_name in enumerate(FOOT_BODIES):
        prefix = body_name.split("_")[0] + "_"
        joints = np.array([i for i, n in enumerate(JOINT_NAMES) if n.startswith(prefix)
                           and any(k in n for k in ("hip", "knee", "ankle"))])
        body, points = robot.body_id(body_name), surface_sets(robot)[1][side]
        qcols, vcols = robot.qpos_adr[joints], robot.dof_adr[joints]
        knee = int(robot.qpos_adr[JOINT_NAMES.index(prefix + "knee_joint")])
        offsets = np.zeros((len(qpos), len(joints)))
        for start, stop in runs(stance[:, side]):
            xy = _sole_point(m, d, out[start + int(np.argmin(low[start:stop, side]))], body)[:2]
            for t in range(start, stop):
                d.qpos[:] = out[t]
                mujoco.mj_kinematics(m, d)
                rot_in = d.xmat[body].reshape(3, 3).copy()
                if _foot_points(m, d, points)[1].min() < -tol:  # the foot must rise
                    d.qpos[knee] = max(d.qpos[knee], knee_start)
                pos_err = np.zeros(3)
                for _ in range(iters):
                    mujoco.mj_kinematics(m, d)
                    mujoco.mj_comPos(m, d)
                    rot = d.xmat[body].reshape(3, 3)
                    sole = d.xpos[body] + rot @ SOLE_POINT
                    z_low, jz = _foot_contact_row(m, d, points, body, jacp, softness)
                    pos_err = np.array([xy[0] - sole[0], xy[1] - sole[1], -z_low])
                    rot_err = orientation_weight * _orientation_error(rot_in, rot)
                    if np.linalg.norm(pos_err) < tol and np.linalg.norm(rot_err) < tol:
                        break
                    mujoco.mj_jac(m, d, jacp, jacr, sole, body)
                    j = np.concatenate([jacp[:2], jz, orientation_weight * jacr])[:, vcols]
                    dq = j.T @ np.linalg.solve(j @ j.T + damping * np.eye(6), np.concatenate([pos_err, rot_err]))
                    d.qpos[qcols] = np.clip(d.qpos[qcols] + dq, lo[joints], hi[joints])
                if np.linalg.norm(pos_err) > max_residual:  # out of reach: re-plant where the motion puts it
                    xy = _sole_point(m, d, out[t], body)[:2]
                offsets[t] = d.qpos[qcols] - out[t, qcols]
        offsets = _fade(offsets, stance[:, side], blend)
        out[:, qcols] = np.clip(out[:, qcols] + offsets, lo[joints], hi[joints])
    return out


def plant_on_floor(robot: G1, qpos: np.ndarray, stance: np.ndarray, pin: bool = True,
                   kin: Kinematics | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The clean-up in order (module docstring): :func:`align_to_floor` (``kin`` as there),
    :func:`pin_stance_feet` (``pin``), :func:`lift_above_floor`. Returns (qpos, root height added per frame)."""
    q, shift, low = align_to_floor(robot, qpos, stance, kin)
    if pin:
        q = pin_stance_feet(robot, q, stance, low=low)
    q, lift = lift_above_floor(robot, q)
    return q, shift + lift


def lift_above_floor(robot: G1, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raise the root where any collision point is below z = 0; (qpos, lift per frame)."""
    q = np.array(qpos, dtype=np.float64)
    body_low = lowest_point(robot, forward_kinematics(robot, q, with_geoms=True), surface_sets(robot)[0])
    lift = np.maximum(0.0, -body_low)
    q[:, 2] += lift
    return q, lift
