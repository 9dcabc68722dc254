"""The 36-D per-frame robot representation the evaluator (and every generation metric) works in.

Paper, "Evaluation": the metrics are "trained in the same robot representation space (3 root
translations + 4D root orientation + 29 DoF)". Per frame, float32, in this order::

    [0:3]   root (pelvis) position, metres, canonical frame
    [3:7]   root orientation, unit quaternion **wxyz**, canonical frame, sign-canonicalized (w >= 0)
    [7:36]  the 29 joint angles, radians, Unitree order (:data:`phygile.robot.JOINT_NAMES`)

i.e. exactly a MuJoCo ``qpos`` of the G1 (:func:`representation_to_qpos` only renormalizes the quaternion).

**Canonical frame** (:func:`phygile.features.extract.canonicalize`): the whole sequence is rotated about
world z so frame 0 has pelvis heading 0 (faces +X) and shifted so the frame-0 root xy is the origin; root
height, pitch and roll are kept. :func:`robot_representation` always canonicalizes (idempotent on an
already canonical input), so a window cut from a longer clip must be passed through it again
(:func:`canonicalize_representation`) to be in the same frame as the training crops.

**One path for ground truth and generated motion.** Ground truth comes from a :class:`MotionClip`
(:func:`representation_from_clip`); generated 262-D features go through the tracker's own inverse
:func:`phygile.features.inverse.features_to_motion` (:func:`representation_from_features`); both then go
through :func:`robot_representation`. On a clip, the two agree to ~1e-4 over a few seconds (the inverse
integrates the root from velocities, so the root xy error grows slowly with length, < 1 cm over 10 s).

Caveat of ``w >= 0``: a heading of ±180° relative to frame 0 gives w ≈ 0, where the sign flip makes the
quaternion channels jump (q and −q are the same rotation). The evaluator sees the same convention for
ground truth and generated motion, so this is consistent, just not continuous.
"""

from __future__ import annotations

import numpy as np

from phygile.data.motion import MotionClip
from phygile.features.extract import canonicalize
from phygile.features.inverse import features_to_motion
from phygile.robot.g1 import G1, NUM_DOF

REPR_DIM = 3 + 4 + NUM_DOF  # 36
ROOT_POS = slice(0, 3)
ROOT_QUAT = slice(3, 7)
DOF = slice(7, REPR_DIM)
REPR_VERSION = "robot36/1"


def robot_representation(root_pos: np.ndarray, root_quat: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """(T, 36) float32: canonical root position (3), root quaternion wxyz with w >= 0 (4), joint angles (29).

    Inputs in any world frame: root_pos (T, 3) m, root_quat (T, 4) wxyz (need not be exactly unit), dof (T, 29).
    """
    root_pos = np.asarray(root_pos, dtype=np.float64)
    root_quat = np.asarray(root_quat, dtype=np.float64)
    dof = np.asarray(dof, dtype=np.float64)
    t = root_pos.shape[0]
    if root_pos.shape != (t, 3) or root_quat.shape != (t, 4) or dof.shape != (t, NUM_DOF):
        raise ValueError(f"want root_pos (T,3), root_quat (T,4), dof (T,{NUM_DOF}); got "
                         f"{root_pos.shape}, {root_quat.shape}, {dof.shape}")
    if t == 0:
        return np.zeros((0, REPR_DIM), dtype=np.float32)
    pos, quat = canonicalize(root_pos, root_quat)
    quat = np.where(quat[:, :1] < 0, -quat, quat)
    return np.concatenate([pos, quat, dof], axis=1).astype(np.float32)


def canonicalize_representation(rep: np.ndarray) -> np.ndarray:
    """Re-canonicalize a (T, 36) representation (e.g. a window cut from a longer one) at its own frame 0."""
    rep = np.asarray(rep)
    if rep.ndim != 2 or rep.shape[1] != REPR_DIM:
        raise ValueError(f"representation must be (T, {REPR_DIM}), got {rep.shape}")
    return robot_representation(rep[:, ROOT_POS], rep[:, ROOT_QUAT], rep[:, DOF])


def representation_from_clip(clip: MotionClip) -> np.ndarray:
    """Ground truth: a :class:`MotionClip` (any world frame) → (T, 36), canonicalized at its frame 0."""
    return robot_representation(clip.root_pos, clip.root_quat, clip.dof_pos)


def representation_from_features(robot: G1, feats: np.ndarray, fps: float, clamp: bool = False) -> np.ndarray:
    """Generated (or ground-truth) 262-D features → (T, 36) via :func:`features_to_motion` (the tracker's path)."""
    pos, quat, dof = features_to_motion(robot, feats, fps, clamp=clamp)
    return robot_representation(pos, quat, dof)


def representation_to_qpos(rep: np.ndarray) -> np.ndarray:
    """(T, 36) representation → MuJoCo qpos (T, 36) float64 (the quaternion renormalized)."""
    q = np.asarray(rep, dtype=np.float64).copy()
    if q.ndim != 2 or q.shape[1] != REPR_DIM:
        raise ValueError(f"representation must be (T, {REPR_DIM}), got {q.shape}")
    q[:, ROOT_QUAT] /= np.maximum(np.linalg.norm(q[:, ROOT_QUAT], axis=1, keepdims=True), 1e-12)
    return q
