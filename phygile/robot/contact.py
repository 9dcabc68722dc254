"""Floor contact clean-up of a G1 motion from a stance mask: floor alignment, stance-foot pinning.

Shared by the generator's post-processing (:mod:`phygile.gen.contact`, stance from the contact channels)
and the retargeter (:mod:`phygile.retarget`, stance from the human feet). ``stance`` is (T, 2) bool, left /
right, in the order of :data:`phygile.robot.floor.FOOT_BODIES`.

* **floor alignment** (:func:`align_to_floor`): in a frame with a stance foot, the root is shifted vertically
  so that the lowest collision point of the lowest stance foot is at z = 0; between stance frames (flight)
  the shift is interpolated linearly, so a jump keeps its own height profile; no point of the body may be
  below the floor in any frame (the shift is raised where it would be);
* **stance-foot pinning** (:func:`pin_stance_feet`): damped least-squares IK on the six leg joints holds each
  stance foot's sole point at one place per stance run (joint limits respected; the joint offsets fade in
  over ``blend`` frames before touch-down and out over ``blend`` frames after lift-off): with
  ``plant="start"`` where it was in the run's first frame, with ``plant="floor"`` where the foot is lowest in
  the run, lowered until the foot's lowest collision point is at z = 0 (a contact that begins while the foot
  is still coming down, as generated landings do, holds the foot on the floor, not above it; the fade-in
  carries the foot to that spot instead of in one frame). When the leg cannot reach (IK residual >
  ``max_residual``), the foot is re-planted where the motion puts it (on the floor with ``plant="floor"``).
  The retargeter keeps ``"start"``: on round trips of real G1 clips, ``"floor"`` lowered tilted stance feet
  with a position-only task, the IK turned them, their toes went through the floor, and the whole body was
  lifted (mean joint error 0.021 → 0.031 rad on six G1 Moves round trips; docs/retarget.md);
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


def align_to_floor(robot: G1, qpos: np.ndarray, stance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Root height shifted so the lowest stance foot touches z = 0 (see module docstring); (qpos, shift per
    frame, :func:`foot_lowest_points` of the shifted motion)."""
    qpos = np.array(qpos, dtype=np.float64)
    kin = forward_kinematics(robot, qpos, with_geoms=True)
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


def _fade(offsets: np.ndarray, stance: np.ndarray, stance_runs: list[tuple[int, int]], blend: int) -> np.ndarray:
    """Stance-frame joint offsets faded out over the ``blend`` swing frames after lift-off and in over the
    ``blend`` swing frames before touch-down (weight 1 − k/(blend+1) at k frames away); a swing frame within
    reach of both keeps the fade-out."""
    out = offsets.copy()
    faded = np.zeros(len(offsets), bool)
    for _, stop in stance_runs:
        for k in range(1, blend + 1):
            t = stop - 1 + k
            if t < len(offsets) and not stance[t]:
                out[t], faded[t] = offsets[stop - 1] * (1 - k / (blend + 1)), True
    for start, _ in stance_runs:
        for k in range(1, blend + 1):
            t = start - k
            if t >= 0 and not stance[t] and not faded[t]:
                out[t] = offsets[start] * (1 - k / (blend + 1))
    return out


def pin_stance_feet(robot: G1, qpos: np.ndarray, stance: np.ndarray, blend: int = 3, iters: int = 8,
                    damping: float = 1e-3, tol: float = 1e-5, max_residual: float = 0.02,
                    plant: str = "start", low: np.ndarray | None = None) -> np.ndarray:
    """Leg IK: each stance foot's sole point held at one place per stance run, chosen by ``plant`` (module
    docstring): ``"start"`` its first frame, ``"floor"`` its lowest frame put on the floor (re-planted where
    the motion puts it when the leg cannot reach within ``max_residual`` m). ``low`` (``"floor"``):
    :func:`foot_lowest_points` of ``qpos`` when the caller has it (:func:`align_to_floor` returns it)."""
    import mujoco

    if plant not in ("start", "floor"):
        raise ValueError(f"pin_stance_feet: plant must be 'start' or 'floor', not {plant!r}")
    m = robot.model
    d = mujoco.MjData(m)
    qpos = np.array(qpos, dtype=np.float64)
    out = qpos.copy()
    shape = (len(qpos), len(FOOT_BODIES))
    if plant == "start":
        low = np.zeros(shape)  # the sole point as it is
    elif low is None:
        low = foot_lowest_points(robot, forward_kinematics(robot, qpos, with_geoms=True)) if len(qpos) else \
            np.zeros(shape)
    elif np.shape(low) != shape:
        raise ValueError(f"pin_stance_feet: low has shape {np.shape(low)}, expected {shape}")
    jacp = np.zeros((3, m.nv))
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    for side, body_name in enumerate(FOOT_BODIES):
        prefix = body_name.split("_")[0] + "_"
        joints = np.array([i for i, n in enumerate(JOINT_NAMES) if n.startswith(prefix)
                           and any(k in n for k in ("hip", "knee", "ankle"))])
        body = robot.body_id(body_name)
        qcols, vcols = robot.qpos_adr[joints], robot.dof_adr[joints]
        offsets = np.zeros((len(qpos), len(joints)))
        stance_runs = runs(stance[:, side])
        for start, stop in stance_runs:
            ref = start + int(np.argmin(low[start:stop, side])) if plant == "floor" else start
            target = _sole_point(m, d, out[ref], body) - [0.0, 0.0, low[ref, side]]
            for t in range(start, stop):
                d.qpos[:] = out[t]
                err = np.zeros(3)
                for _ in range(iters):
                    mujoco.mj_kinematics(m, d)
                    mujoco.mj_comPos(m, d)
                    point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ SOLE_POINT
                    err = target - point
                    if np.linalg.norm(err) < tol:
                        break
                    mujoco.mj_jac(m, d, jacp, None, point, body)
                    j = jacp[:, vcols]
                    dq = j.T @ np.linalg.solve(j @ j.T + damping * np.eye(3), err)
                    d.qpos[qcols] = np.clip(d.qpos[qcols] + dq, lo[joints], hi[joints])
                if np.linalg.norm(err) > max_residual:  # out of reach: re-plant the foot where it is now
                    target = _sole_point(m, d, out[t], body) - [0.0, 0.0, low[t, side]]
                offsets[t] = d.qpos[qcols] - out[t, qcols]
        offsets = _fade(offsets, stance[:, side], stance_runs, blend)
        out[:, qcols] = np.clip(out[:, qcols] + offsets, lo[joints], hi[joints])
    return out


def lift_above_floor(robot: G1, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raise the root where any collision point is below z = 0; (qpos, lift per frame)."""
    q = np.array(qpos, dtype=np.float64)
    body_low = lowest_point(robot, forward_kinematics(robot, q, with_geoms=True), surface_sets(robot)[0])
    lift = np.maximum(0.0, -body_low)
    q[:, 2] += lift
    return q, lift
