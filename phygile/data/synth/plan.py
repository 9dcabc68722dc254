"""The kinematic plan of a synthetic clip and its conversion to a :class:`MotionClip` by leg IK.

A :class:`Plan` is the task-space description the motion families write: pelvis pose, both
ankle-roll-link (foot) targets with contact flags, planned flight frames and the 17 upper-body
joints (waist 3 + arms 14). Every primitive starts and ends in the neutral stance of its
:class:`Style`, so primitives chain into "A then B" composites by a planar rigid transform.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phygile.core.rotations import quat_mul, yaw_quat
from phygile.data.motion import MotionClip
from phygile.data.synth.ik import LegIK, ankle_height, safe_limits
from phygile.robot.g1 import G1

#: Hip-pitch-joint height above the pelvis origin plus the sole thickness (m), and the usable
#: hip-to-ankle length (~98 % of the straight leg, fitted to IK reachability) used to keep every stance target reachable.
HIP_DROP = 0.103
SOLE = 0.035
LEG_REACH = 0.645
HIP_HALF_WIDTH = 0.1185


@dataclass(frozen=True)
class Style:
    """Per-clip constants shared by all segments (so composites stay continuous)."""

    stand_z: float = 0.755
    half_width: float = 0.12
    shoulder_roll: float = 0.2
    shoulder_pitch: float = 0.2
    elbow: float = 1.15

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Style:
        return cls(stand_z=float(rng.uniform(0.745, 0.765)), half_width=float(rng.uniform(0.11, 0.13)),
                   shoulder_roll=float(rng.uniform(0.15, 0.25)), shoulder_pitch=float(rng.uniform(0.1, 0.3)),
                   elbow=float(rng.uniform(1.0, 1.28)))

    def rest_upper(self) -> np.ndarray:
        """Rest pose of waist (3) + left arm (7) + right arm (7), mjlab-like."""
        arm_l = [self.shoulder_pitch, self.shoulder_roll, 0.0, self.elbow, 0.0, 0.0, 0.0]
        arm_r = [self.shoulder_pitch, -self.shoulder_roll, 0.0, self.elbow, 0.0, 0.0, 0.0]
        return np.array([0.0, 0.0, 0.0, *arm_l, *arm_r])


def reach_height(offset: np.ndarray | float, reach: float = LEG_REACH) -> np.ndarray:
    """Highest pelvis z that keeps a flat foot at horizontal hip offset ``offset`` reachable."""
    e = np.minimum(np.asarray(offset, dtype=np.float64), 0.95 * reach)
    return HIP_DROP + SOLE + np.sqrt(reach**2 - e**2)


@dataclass
class Plan:
    fps: float
    pelvis_pos: np.ndarray  # (T, 3)
    pelvis_rpy: np.ndarray  # (T, 3) roll, pitch, yaw
    foot_pos: np.ndarray  # (T, 2, 3) ankle_roll_link origin targets (left, right)
    foot_yaw: np.ndarray  # (T, 2)
    foot_pitch: np.ndarray  # (T, 2)
    contact: np.ndarray  # (T, 2) bool, planned stance
    flight: np.ndarray  # (T,) bool, planned ballistic phase
    upper: np.ndarray  # (T, 17) waist + arms
    segments: list[dict] = field(default_factory=list)  # {"family", "start", "end"} in frames

    @property
    def num_frames(self) -> int:
        return int(self.pelvis_pos.shape[0])

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.num_frames) / self.fps


def num_frames(fps: float, seconds: float) -> int:
    return round(seconds * fps) + 1


def neutral_plan(style: Style, fps: float, seconds: float, family: str) -> Plan:
    """Quiet standing at the origin facing +x; families edit it in place."""
    n = num_frames(fps, seconds)
    w = style.half_width
    feet = np.array([[0.0, w, float(ankle_height(0.0))], [0.0, -w, float(ankle_height(0.0))]])
    return Plan(
        fps=fps,
        pelvis_pos=np.tile([0.0, 0.0, style.stand_z], (n, 1)),
        pelvis_rpy=np.zeros((n, 3)),
        foot_pos=np.tile(feet, (n, 1, 1)),
        foot_yaw=np.zeros((n, 2)),
        foot_pitch=np.zeros((n, 2)),
        contact=np.ones((n, 2), dtype=bool),
        flight=np.zeros(n, dtype=bool),
        upper=np.tile(style.rest_upper(), (n, 1)),
        segments=[{"family": family, "start": 0, "end": n - 1}],
    )


def _rot2(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def transformed(plan: Plan, theta: float, offset: np.ndarray) -> Plan:
    """Plan rotated by ``theta`` about z and translated by ``offset`` (2,) in the ground plane."""
    r = _rot2(theta)
    pp = plan.pelvis_pos.copy()
    pp[:, :2] = pp[:, :2] @ r.T + offset
    fp = plan.foot_pos.copy()
    fp[..., :2] = fp[..., :2] @ r.T + offset
    rpy = plan.pelvis_rpy.copy()
    rpy[:, 2] += theta
    return Plan(plan.fps, pp, rpy, fp, plan.foot_yaw + theta, plan.foot_pitch.copy(), plan.contact.copy(),
                plan.flight.copy(), plan.upper.copy(), [dict(s) for s in plan.segments])


def concat(plans: list[Plan]) -> Plan:
    """Chain plans: each next plan starts at the previous end pose; the junction frame is shared."""
    out = plans[0]
    for nxt in plans[1:]:
        yaw = float(out.pelvis_rpy[-1, 2] - nxt.pelvis_rpy[0, 2])
        nxt = transformed(nxt, yaw, np.zeros(2))
        nxt = transformed(nxt, 0.0, out.pelvis_pos[-1, :2] - nxt.pelvis_pos[0, :2])
        off = out.num_frames - 1
        segs = out.segments + [{"family": s["family"], "start": s["start"] + off, "end": s["end"] + off}
                               for s in nxt.segments]
        out = Plan(
            out.fps,
            np.concatenate([out.pelvis_pos, nxt.pelvis_pos[1:]]),
            np.concatenate([out.pelvis_rpy, nxt.pelvis_rpy[1:]]),
            np.concatenate([out.foot_pos, nxt.foot_pos[1:]]),
            np.concatenate([out.foot_yaw, nxt.foot_yaw[1:]]),
            np.concatenate([out.foot_pitch, nxt.foot_pitch[1:]]),
            np.concatenate([out.contact, nxt.contact[1:]]),
            np.concatenate([out.flight, nxt.flight[1:]]),
            np.concatenate([out.upper, nxt.upper[1:]]),
            segs,
        )
    return out


def rpy_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """wxyz quaternion of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    qx = np.stack([np.cos(roll / 2), np.sin(roll / 2), 0 * roll, 0 * roll], -1)
    qy = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], -1)
    return quat_mul(yaw_quat(yaw), quat_mul(qy, qx))


#: Initial leg guess: slightly bent knees (the IK then stays on the knee-forward branch).
LEG_GUESS = np.array([-0.3, 0.0, 0.0, 0.6, -0.3, 0.0] * 2)


def plan_to_clip(plan: Plan, robot: G1, clip_id: str, ik: LegIK | None = None,
                 margin: float = 0.02) -> tuple[MotionClip, np.ndarray]:
    """Solve the legs by IK and assemble the clip; returns (clip, IK residual per frame)."""
    ik = ik or LegIK(robot, margin=margin)
    rpy = plan.pelvis_rpy
    root_quat = rpy_quat(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    zero = np.zeros_like(plan.foot_yaw)
    foot_quat = rpy_quat(zero, plan.foot_pitch, plan.foot_yaw)
    legs, res = ik.solve(plan.pelvis_pos, root_quat, plan.foot_pos, foot_quat, LEG_GUESS)
    lim = safe_limits(robot, margin)
    dof = np.concatenate([legs, plan.upper], axis=1)
    dof = np.clip(dof, lim[:, 0], lim[:, 1])
    clip = MotionClip(clip_id, plan.fps, plan.pelvis_pos, root_quat, dof, source=f"synth:{plan.segments[0]['family']}")
    return clip, res
