"""Configuration of the GMT MDP (paper "General Motion Tracking" + GMT appendix; BeyondMimic/mjlab style).

Params live under ``gmt`` in ``params.yaml`` with sub-sections ``motion``, ``obs``, ``rewards`` and
``terminations``; every number defaults to the paper's value. :class:`GMTIndices` resolves the body
names against a :class:`~phygile.robot.G1` once, so the MDP functions only see index tensors.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from phygile.core.params import bounded, check_keys, from_params
from phygile.robot.g1 import G1, JOINT_NAMES, NUM_DOF

#: The 14 tracked bodies (paper, GMT appendix "Body Selection"; BeyondMimic's G1 set).
TRACKED_BODIES: tuple[str, ...] = (
    "pelvis",
    "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)
#: End effectors: z-error termination, and the bodies allowed to touch the ground.
END_EFFECTORS: tuple[str, ...] = (
    "left_ankle_roll_link", "right_ankle_roll_link", "left_wrist_yaw_link", "right_wrist_yaw_link",
)

#: The GMT's default joint pose q_default (joint-name regex → rad; unmatched joints keep the robot's
#: 'stand' keyframe): the origin of the actions (q* = q_default + action_scale · a) and of the joint-position
#: observations. Knees bent as in a tracking stance (mjlab's G1 tracking uses a knees-bent home pose too) —
#: close to the median pose of the procedural library (hip −0.36, knee 0.75, ankle −0.39 rad), so the zero
#: action is a stance the references start from, not the keyframe's straight legs.
DEFAULT_POSE: dict[str, float] = {
    r".*_hip_pitch_joint": -0.36,
    r".*_knee_joint": 0.75,
    r".*_ankle_pitch_joint": -0.39,
    r".*_shoulder_pitch_joint": 0.2,
    r"left_shoulder_roll_joint": 0.2,
    r"right_shoulder_roll_joint": -0.2,
    r".*_elbow_joint": 1.12,
}

#: Values per command frame: joint pos 29, joint vel 29, root pos 3, root quat 4.
FRAME_DIM = 2 * NUM_DOF + 3 + 4

#: columns of the env's optional ``route`` observation (a mixture-of-experts actor's routing context,
#: :mod:`phygile.gmt.moe`): the clip's level, the clip's index, then the slots the actor fills
ROUTE_LEVEL, ROUTE_CLIP, ROUTE_SLOTS = 0, 1, 2


def route_width(num_experts: int) -> int:
    """Columns of the ``route`` observation for ``num_experts`` expert slots: level, clip index, candidate
    mask (one per slot), hard-routed expert + 1 (0: none)."""
    return ROUTE_SLOTS + int(num_experts) + 1


@dataclass
class MotionConfig:
    """Motion library (``gmt.motion``)."""

    fps: float = bounded(50.0, gt=0)  # every clip is resampled to the control rate
    weight_by_duration: bool = True  # UniformSampler: clip ∝ duration (else uniform over clips)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> MotionConfig:
        return from_params(cls, p, "gmt.motion")


@dataclass
class ObsConfig:
    """Observation layout and noise (paper, GMT appendix observation table; ``gmt.obs``).

    The command holds the reference at offsets ``(0, *short_horizon, long_stride·1 … long_stride·long_horizon)``
    frames, i.e. (0, 1, 2, 20, 40, 60, 80, 100) at 50 Hz by default.
    """

    anchor_body: str = "torso_link"  # or "pelvis"
    short_horizon: tuple[int, ...] = (1, 2)
    long_horizon: int = bounded(5, ge=0)
    long_stride: int = bounded(20, ge=1)
    # uniform noise half-widths (policy group only)
    noise: bool = True
    noise_anchor_ori: float = bounded(0.05, ge=0)
    noise_ang_vel: float = bounded(0.2, ge=0)
    noise_joint_pos: float = bounded(0.01, ge=0)
    noise_joint_vel: float = bounded(0.5, ge=0)

    def __post_init__(self) -> None:
        self.short_horizon = tuple(int(k) for k in self.short_horizon)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> ObsConfig:
        return from_params(cls, p, "gmt.obs")

    @property
    def command_offsets(self) -> tuple[int, ...]:
        """Frame offsets of the command, current frame first, long-horizon frames last."""
        return (0, *self.short_horizon, *(self.long_stride * (i + 1) for i in range(self.long_horizon)))

    @property
    def num_command_frames(self) -> int:
        return 1 + len(self.short_horizon) + self.long_horizon

    @property
    def command_dim(self) -> int:
        return self.num_command_frames * FRAME_DIM

    @property
    def policy_dim(self) -> int:
        return self.command_dim + 6 + 3 + 3 * NUM_DOF

    @property
    def critic_dim(self) -> int:
        n = len(TRACKED_BODIES)
        return self.command_dim + 3 + 6 + 3 * n + 6 * n + 3 + 3 + 3 * NUM_DOF


@dataclass
class RewardConfig:
    """Reward weights and σ (paper, GMT appendix reward table; ``gmt.rewards``). r = w·exp(−e/σ²).

    ``scale_by_dt``: mjlab multiplies every term by the control step ``dt`` (the env's, passed to
    :func:`~phygile.gmt.mdp.compute_rewards`); the dataclass default is **off**, so a perfectly tracked step earns Σw = 5.3 and terms read as in the paper's
    table; ``params.yaml`` turns it on (returns in the range PPO's absolute value clip is made for).
    """

    anchor_pos_w: float = 0.8
    anchor_pos_sigma: float = bounded(0.2, gt=0)
    anchor_ori_w: float = 0.5
    anchor_ori_sigma: float = bounded(0.4, gt=0)
    body_pos_w: float = 1.0
    body_pos_sigma: float = bounded(0.3, gt=0)
    body_ori_w: float = 1.0
    body_ori_sigma: float = bounded(0.4, gt=0)
    body_lin_vel_w: float = 1.0
    body_lin_vel_sigma: float = bounded(1.0, gt=0)
    body_ang_vel_w: float = 1.0
    body_ang_vel_sigma: float = bounded(3.14, gt=0)
    action_rate_w: float = -0.1
    joint_limit_w: float = -10.0
    joint_limit_tolerance: float = bounded(0.0, ge=0)  # rad beyond the hard limit before a joint counts (MuJoCo soft limits)
    joint_limit_form: Literal["count", "soft"] = "count"  # paper: joints out of range; mjlab: rad past soft limits
    joint_limit_soft_factor: float = bounded(0.9, gt=0, le=1)  # "soft": share of each range that is free (mjlab 0.9)
    undesired_contacts_w: float = -0.1
    contact_threshold: float = bounded(1.0, ge=0)  # N
    scale_by_dt: bool = False

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> RewardConfig:
        return from_params(cls, p, "gmt.rewards")


@dataclass
class TerminationConfig:
    """Early terminations (paper, GMT appendix; mjlab ``tracking`` terminations; ``gmt.terminations``)."""

    root_z_threshold: float = bounded(0.3, gt=0)  # |z_pelvis − z_pelvis_ref| (m)
    anchor_gravity_threshold: float = bounded(0.8, gt=0)  # |g_z(robot anchor) − g_z(ref anchor)|, projected gravity
    ee_z_threshold: float = bounded(0.3, gt=0)  # any end effector |z − z_ref| (m)
    episode_length_s: float = bounded(10.0, gt=0)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> TerminationConfig:
        return from_params(cls, p, "gmt.terminations")


@dataclass
class GMTConfig:
    """The whole GMT MDP config (``params.yaml: gmt``)."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    tracked_bodies: tuple[str, ...] = TRACKED_BODIES
    end_effectors: tuple[str, ...] = END_EFFECTORS
    contact_allowed_bodies: tuple[str, ...] = END_EFFECTORS
    root_body: str = "pelvis"
    default_pose: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_POSE))  # regex → rad

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> GMTConfig:
        p = dict(p or {})
        check_keys(cls, p, "gmt")
        subs = {"motion": MotionConfig, "obs": ObsConfig, "rewards": RewardConfig, "terminations": TerminationConfig}
        kw: dict[str, Any] = {k: c.from_params(p.pop(k, None)) for k, c in subs.items()}
        kw.update({k: tuple(v) if isinstance(v, list | tuple) else v for k, v in p.items()})
        if kw.get("default_pose") is not None:
            kw["default_pose"] = {str(k): float(v) for k, v in kw["default_pose"].items()}
        return cls(**kw)

    def default_dof(self, robot: G1) -> np.ndarray:
        """(29,) q_default: the robot's 'stand' keyframe with the ``default_pose`` patterns applied in order."""
        q = np.array(robot.default_dof, dtype=np.float64)
        names = list(JOINT_NAMES)
        for pattern, value in (self.default_pose or {}).items():
            hits = [i for i, n in enumerate(names) if re.fullmatch(pattern, n)]
            if not hits:
                raise ValueError(f"gmt.default_pose: {pattern!r} matches no joint of the G1")
            q[hits] = value
        lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
        if bool(((q < lo) | (q > hi)).any()):
            bad = [names[i] for i in np.nonzero((q < lo) | (q > hi))[0]]
            raise ValueError(f"gmt.default_pose puts {bad} outside their joint limits")
        return q


@dataclass
class GMTIndices:
    """Body ids and robot constants as tensors (body ids index SimState's B axis, world = 0)."""

    root: int
    anchor: int
    tracked: torch.Tensor  # (14,) long
    anchor_in_tracked: int  # position of the anchor in ``tracked``
    end_effectors: torch.Tensor  # (4,) long
    undesired_contact: torch.Tensor  # (B − 1 − allowed,) long: every body but world and allowed ones
    default_dof: torch.Tensor  # (29,)
    joint_limits: torch.Tensor  # (29, 2)

    @classmethod
    def from_robot(cls, robot: G1, cfg: GMTConfig, device: str | torch.device = "cpu",
                   dtype: torch.dtype = torch.float32) -> GMTIndices:
        tracked = [robot.body_id(n) for n in cfg.tracked_bodies]
        anchor = robot.body_id(cfg.obs.anchor_body)
        if anchor not in tracked:
            raise ValueError(f"anchor body {cfg.obs.anchor_body!r} must be one of the tracked bodies")
        allowed = {robot.body_id(n) for n in cfg.contact_allowed_bodies}
        undesired = [b for b in range(1, robot.model.nbody) if b not in allowed]
        long = {"dtype": torch.long, "device": device}
        return cls(
            root=robot.body_id(cfg.root_body),
            anchor=anchor,
            tracked=torch.tensor(tracked, **long),
            anchor_in_tracked=tracked.index(anchor),
            end_effectors=torch.tensor([robot.body_id(n) for n in cfg.end_effectors], **long),
            undesired_contact=torch.tensor(undesired, **long),
            default_dof=torch.as_tensor(cfg.default_dof(robot), dtype=dtype, device=device),
            joint_limits=torch.as_tensor(robot.joint_limits, dtype=dtype, device=device),
        )
