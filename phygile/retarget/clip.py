"""One clip through the retargeter: stance → IK → floor and stance-foot clean-up → quality → gate.

* **stance** (from the human, before the solve): per side, the lowest of the map's foot joints, its height
  above that foot's own planted level (the clip's 5th percentile) below ``stance_height`` and its
  horizontal speed below ``stance_speed``; one-frame flicker removed (3-frame majority);
* **clean-up** (:mod:`phygile.robot.contact`): root height aligned so the lowest stance foot touches the
  floor, stance soles pinned by leg IK, nothing below the floor;
* **quality** (``metrics``): keypoint error (mm, after scaling, before the floor shift), joint-limit
  violations (frame × joint beyond the model's range), self-collision frames (any contact between two robot
  bodies deeper than ``self_collision_depth``), penetration / floating / skating of the output
  (:func:`phygile.robot.floor.floor_metrics`, the generation metrics' definitions) and the skating of the
  input feet with the same definition; no timing (the solver's speed is ``bench/retarget_speed.py``'s, so the
  report is the same bytes on every run);
* **gate**: a clip over any of the ``gate`` bounds is rejected with the reason and the frame range.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from phygile.core.params import bounded, from_params
from phygile.data.motion import MotionClip
from phygile.retarget.human import HumanMotion
from phygile.retarget.solver import Retargeter
from phygile.robot.contact import majority3, plant_on_floor
from phygile.robot.floor import floor_metrics, skating_ratio
from phygile.robot.g1 import G1


@dataclass
class GateConfig:
    """Params ``retarget.gate``: a clip beyond any bound is rejected (reason and frames in the report)."""

    max_keypoint_error_mm: float = bounded(60.0, gt=0.0)  # mean over frames and position tasks
    max_joint_limit_violations: int = bounded(0, ge=0)
    max_self_collision_frames: int = bounded(0, ge=0)
    max_penetration_mm: float = bounded(2.0, ge=0.0)

    @classmethod
    def from_params(cls, p: dict | None) -> GateConfig:
        return from_params(cls, p, "retarget.gate")


@dataclass
class CleanupConfig:
    """Params ``retarget.cleanup``."""

    stance_height: float = bounded(0.03, gt=0.0)  # m above the foot's planted level (scaled)
    stance_speed: float = bounded(0.4, gt=0.0)  # m/s horizontal
    pin_feet: bool = True
    self_collision_depth: float = bounded(0.005, ge=0.0)  # m of contact depth that counts as self-collision

    @classmethod
    def from_params(cls, p: dict | None) -> CleanupConfig:
        return from_params(cls, p, "retarget.cleanup")


@dataclass
class Retargeted:
    clip: MotionClip | None  # None when rejected
    metrics: dict[str, Any]
    rejected: dict[str, str] | None = None
    stance: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), bool))
    qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 36)))  # the cleaned-up output, also when rejected
    solve_seconds: float = 0.0  # wall time of the IK (kept out of ``metrics``: reports stay byte-reproducible)


def foot_points(human: HumanMotion, feet: dict[str, tuple[str, ...]], scale: float = 1.0) -> np.ndarray:
    """(T, 2, 3) lowest foot joint per side (left, right), relative to that side's planted level."""
    out = []
    for side in ("left", "right"):
        pts = np.stack([human.joint(j) for j in feet[side]], axis=1) * scale  # (T, k, 3)
        low = pts[np.arange(len(pts)), np.argmin(pts[..., 2], axis=1)]  # fancy indexing: a copy
        low[:, 2] -= np.percentile(low[:, 2], 5)
        out.append(low)
    return np.stack(out, axis=1)


def detect_stance(feet: np.ndarray, fps: float, height: float, speed: float) -> np.ndarray:
    """(T, 2) stance per side from :func:`foot_points` (module docstring)."""
    v = np.zeros(feet.shape[:2])
    if len(feet) > 1:
        step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1) * fps
        v[1:] = step
        v[0] = step[0]
    st = (feet[..., 2] < height) & (v < speed)
    return majority3(st)


def self_collision_frames(robot: G1, qpos: np.ndarray, depth: float) -> np.ndarray:
    """Indices of frames where two robot bodies (not parent and child) touch deeper than ``depth``."""
    m = robot.model
    d = mujoco.MjData(m)
    hits = []
    for t in range(len(qpos)):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for c in d.contact[: d.ncon]:
            if m.geom_bodyid[c.geom1] and m.geom_bodyid[c.geom2] and c.dist < -depth:
                hits.append(t)
                break
    return np.asarray(hits, dtype=np.int64)


def _ranges(frames: np.ndarray) -> str:
    if frames.size == 0:
        return ""
    runs, start, prev = [], int(frames[0]), int(frames[0])
    for f in frames[1:]:
        if f != prev + 1:
            runs.append((start, prev))
            start = int(f)
        prev = int(f)
    runs.append((start, prev))
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:5])
    return f"frames {text}" + (f" (+{len(runs) - 5} more runs)" if len(runs) > 5 else "")


def retarget_clip(human: HumanMotion, rt: Retargeter, cleanup: CleanupConfig, gate: GateConfig) -> Retargeted:
    """Retarget one human clip (module docstring); never raises for a bad clip, rejects it instead."""
    robot = rt.robot
    scale = rt.scale_of(human)
    feet_in = foot_points(human, rt.jmap.feet, scale)
    stance = detect_stance(feet_in, human.fps, cleanup.stance_height, cleanup.stance_speed)
    solved = rt.solve(human, stance, scale)
    q, shift = plant_on_floor(robot, solved.qpos, stance, pin=cleanup.pin_feet)
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    viol = (q[:, 7:] < lo - 1e-9) | (q[:, 7:] > hi + 1e-9)
    coll = self_collision_frames(robot, q, cleanup.self_collision_depth)
    fm = floor_metrics(robot, q, human.fps, mask=stance.any(axis=1) if stance.any() else None)
    kp = solved.keypoint_error
    per_frame = np.nanmean(kp, axis=1)
    metrics = {
        "frames": int(human.num_frames), "fps": float(human.fps), "seconds": round((human.num_frames - 1) / human.fps, 3),
        "scale": round(solved.scale, 4),
        "keypoint_error_mm": round(float(1000 * np.nanmean(kp)), 2),
        "keypoint_error_max_mm": round(float(1000 * np.nanmax(kp)), 2),
        "joint_limit_violations": int(viol.sum()),
        "self_collision_frames": int(coll.size),
        "penetration_mm": round(fm.penetration_mm, 3),
        "floating_mm": round(fm.floating_mm, 3),
        "skating": round(fm.skating_ratio, 4),
        "input_skating": round(skating_ratio(feet_in, human.fps), 4),
        "stance_share": round(float(stance.any(axis=1).mean()), 3),
        "iterations_per_frame": round(solved.iterations / human.num_frames, 2),
    }
    reasons = []
    if metrics["keypoint_error_mm"] > gate.max_keypoint_error_mm:
        worst = np.flatnonzero(per_frame > gate.max_keypoint_error_mm / 1000)
        reasons.append((f"keypoint error {metrics['keypoint_error_mm']} mm > {gate.max_keypoint_error_mm} "
                        "(wrong joint map, units or up axis?)", _ranges(worst)))
    if viol.sum() > gate.max_joint_limit_violations:
        reasons.append((f"{int(viol.sum())} joint-limit violations", _ranges(np.flatnonzero(viol.any(axis=1)))))
    if coll.size > gate.max_self_collision_frames:
        reasons.append((f"{coll.size} self-collision frames", _ranges(coll)))
    if fm.penetration_mm > gate.max_penetration_mm:
        reasons.append((f"penetration {fm.penetration_mm:.1f} mm > {gate.max_penetration_mm}", ""))
    if reasons:
        return Retargeted(None, metrics, {"file": human.source, "where": reasons[0][1],
                                          "reason": "; ".join(r for r, _ in reasons)}, stance, q,
                          solved.solve_seconds)
    clip = MotionClip(human.clip_id, human.fps, q[:, :3], q[:, 3:7], q[:, 7:], source=human.source)
    metrics["height_shift_mm"] = round(float(1000 * np.mean(shift)), 2)
    return Retargeted(clip, metrics, None, stance, q, solved.solve_seconds)
