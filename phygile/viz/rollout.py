"""Tracking rollouts (the MCAP files of ``eval_tracking``) drawn side by side: the executed robot solid, the
reference motion as a translucent ghost on top of it, a caption bar with the clip, the time and the live MPJPE.

The MCAP (:mod:`phygile.gmt.mcap_log`) holds, per control step, world poses of every body of the robot
(``robot/<body>`` frames on ``/tf``) and of the reference (``ref/<body>``), the robot's joint angles on
``/joint_states`` and the step's env id on ``/reward_terms`` (one env id per clip, in order). The executed qpos is
the pelvis pose plus ``/joint_states``; the reference has no joint topic, so its 29 angles are recovered from the
relative rotation of each joint's child body to its parent (:func:`qpos_from_body_poses`, exact for hinges).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phygile.robot.g1 import G1, JOINT_NAMES
from phygile.robot.render import MotionRenderer, write_animation
from phygile.viz.sheet import draw_caption


@dataclass
class TrackedRollout:
    """One clip of a rollout file: executed and reference qpos (T, 36) at ``1 / dt`` Hz, live MPJPE (T,) in m."""

    index: int
    qpos: np.ndarray
    ref_qpos: np.ndarray
    mpjpe: np.ndarray
    dt: float
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return 1.0 / self.dt


# -- quaternion helpers (wxyz) -----------------------------------------------------------------------------------
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qpos_from_body_poses(robot: G1, body_quat: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """MuJoCo qpos (T, 36) from world body quaternions (T, B, 4) wxyz and the pelvis position (T, 3).

    Each hinge angle is the rotation about the joint axis of ``q_body0⁻¹ · q_parent⁻¹ · q_child`` (the body's
    rest orientation in its parent removed), which is exact for a G1 whose bodies carry one hinge each."""
    m = robot.model
    body_quat = np.asarray(body_quat, dtype=np.float64)
    if body_quat.ndim != 3 or body_quat.shape[1:] != (m.nbody, 4):
        raise ValueError(f"body_quat: expected (T, {m.nbody}, 4), got {body_quat.shape}")
    child = robot.joint_bodies
    parent = m.body_parentid[child]
    rel = _qmul(_qconj(m.body_quat[child]), _qmul(_qconj(body_quat[:, parent]), body_quat[:, child]))
    axis = robot.joint_axes
    angles = 2.0 * np.arctan2(np.einsum("tjk,jk->tj", rel[..., 1:], axis), rel[..., 0])
    angles = (angles + np.pi) % (2 * np.pi) - np.pi
    root = body_quat[:, robot.root_body]
    return np.concatenate([np.asarray(root_pos, dtype=np.float64), root, angles], axis=1)


# -- reading ---------------------------------------------------------------------------------------------------
def _poses(tf: dict[str, Any], prefix: str, index: dict[str, int], nbody: int) -> tuple[np.ndarray, np.ndarray]:
    pos, quat = np.zeros((nbody, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (nbody, 1))
    for t in tf["transforms"]:
        name = t["child_frame_id"]
        if not name.startswith(prefix + "/"):
            continue
        b = index.get(name[len(prefix) + 1 :])
        if b is None:
            continue
        tr, ro = t["translation"], t["rotation"]
        pos[b] = [tr["x"], tr["y"], tr["z"]]
        quat[b] = [ro["w"], ro["x"], ro["y"], ro["z"]]
    return pos, quat


def read_tracked_rollouts(path: str | Path, robot: G1, tracked_bodies: Sequence[str],
                          limit: int | None = None) -> list[TrackedRollout]:
    """The clips of one rollout MCAP in file order (the order of ``tracking_clips.json``'s clip list), at most
    ``limit``. Live MPJPE is the mean over ``tracked_bodies`` of the world position error, as in the evaluation.

    Raises:
        ValueError: naming ``path`` when the file lacks the topics or they do not line up.
    """
    from phygile.gmt.mcap_log import read_rollout

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rollout file not found: {path}")
    try:
        msgs = read_rollout(path)
    except Exception as e:
        raise ValueError(f"{path}: not a readable MCAP rollout ({type(e).__name__}: {e})") from None
    tf, joints, terms = (msgs.get(k, []) for k in ("/tf", "/joint_states", "/reward_terms"))
    if not tf or not (len(tf) == len(joints) == len(terms)):
        raise ValueError(f"{path}: expected one /tf, /joint_states and /reward_terms message per step, got "
                         f"{len(tf)}, {len(joints)}, {len(terms)}")
    index = {n: i for i, n in enumerate(robot.body_names)}
    missing = [n for n in tracked_bodies if n not in index]
    if missing:
        raise ValueError(f"tracked bodies not in the robot: {missing}")
    tracked = [index[n] for n in tracked_bodies]
    episodes = {int(e["env_id"]): e.get("metrics", {}) for e in msgs.get("/episode_metrics", [])}
    env_ids = [int(t["env_id"]) for t in terms]
    out: list[TrackedRollout] = []
    for env in dict.fromkeys(env_ids):  # first-seen order
        if limit is not None and len(out) >= limit:
            break
        steps = [i for i, e in enumerate(env_ids) if e == env]
        robot_pose = [_poses(tf[i], "robot", index, robot.model.nbody) for i in steps]
        ref_pose = [_poses(tf[i], "ref", index, robot.model.nbody) for i in steps]
        pos, quat = (np.stack(a) for a in zip(*robot_pose, strict=True))
        rpos, rquat = (np.stack(a) for a in zip(*ref_pose, strict=True))
        names = joints[steps[0]]["names"]
        if list(names) != list(JOINT_NAMES):
            raise ValueError(f"{path}: /joint_states names are not the G1's 29 joints in Unitree order")
        dof = np.array([[np.nan if v is None else v for v in joints[i]["positions"]] for i in steps], dtype=np.float64)
        root = robot.root_body
        qpos = np.concatenate([pos[:, root], quat[:, root], dof], axis=1)
        ref_qpos = qpos_from_body_poses(robot, rquat, rpos[:, root])
        stamps = np.array([tf[i]["transforms"][0]["timestamp"]["sec"] + 1e-9 * tf[i]["transforms"][0]["timestamp"]["nsec"]
                           for i in steps])
        dt = round(float(np.median(np.diff(stamps))), 6) if len(stamps) > 1 else 0.02
        mpjpe = np.linalg.norm(pos[:, tracked] - rpos[:, tracked], axis=-1).mean(-1)
        metrics = {k: float(v) for k, v in episodes.get(env, {}).items() if v is not None}
        out.append(TrackedRollout(len(out), np.nan_to_num(qpos), ref_qpos, mpjpe, dt, metrics))
    return out


# -- drawing ---------------------------------------------------------------------------------------------------
def side_by_side_frames(renderer: MotionRenderer, rollout: TrackedRollout, name: str,
                        frames: Sequence[int] | None = None, every: int = 1) -> list[np.ndarray]:
    """Frames of a rollout: executed robot solid, reference as the renderer's ghost, and a caption bar with
    ``name``, the time and the live MPJPE (mm)."""
    rows = list(range(0, len(rollout.qpos), max(1, every))) if frames is None else list(frames)
    images = renderer.render_motion(rollout.qpos, rollout.fps, ghost_qpos=rollout.ref_qpos, frames=rows)
    return [draw_caption(img, f"{name}  ·  robot vs reference (ghost)",
                         f"t {i * rollout.dt:5.2f} s   MPJPE {1000 * rollout.mpjpe[i]:4.0f} mm")
            for img, i in zip(images, rows, strict=True)]


def slug(name: str) -> str:
    """A file-name-safe form of a clip id (``synth_00079#0`` → ``synth_00079-0``)."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", str(name)).strip("-.")
    return s or "clip"


def render_rollout_videos(rollout_path: str | Path, robot: G1, tracked_bodies: Sequence[str],
                          clip_names: Sequence[str], out_dir: str | Path, ext: str = ".mp4",
                          renderer: MotionRenderer | None = None, video_fps: float = 25.0,
                          prefix: str = "") -> list[Path]:
    """One side-by-side video per clip of ``rollout_path``: ``out_dir/<prefix><clip>.<ext>`` (GIF or MP4);
    ``clip_names`` names the file's clips in order (missing names: ``clip<k>``). Returns the written paths."""
    ext = ext if ext.startswith(".") else f".{ext}"
    rollouts = read_tracked_rollouts(rollout_path, robot, tracked_bodies)
    own = renderer is None
    renderer = renderer or MotionRenderer(robot)
    written = []
    try:
        for r in rollouts:
            name = clip_names[r.index] if r.index < len(clip_names) else f"clip{r.index}"
            every = max(1, round(r.fps / video_fps))
            frames = side_by_side_frames(renderer, r, name, every=every)
            path = Path(out_dir) / f"{prefix}{slug(name)}{ext}"
            write_animation(frames, path, r.fps / every)
            written.append(path)
    finally:
        if own:
            renderer.close()
    return written


__all__ = ["TrackedRollout", "qpos_from_body_poses", "read_tracked_rollouts", "render_rollout_videos",
           "side_by_side_frames", "slug"]
