"""Procedural upper-body motion (waist 3 + arms 14 in Unitree order) layered on a plan's rest pose.

Column indices into ``Plan.upper``: 0–2 waist yaw/roll/pitch; left arm 3–9 and right arm 10–16 as
(shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw). Shoulder pitch < 0 moves the arm forward;
shoulder roll > 0 raises the left arm sideways (< 0 for the right arm).
"""

from __future__ import annotations

import numpy as np

from phygile.data.synth.gait import envelope
from phygile.data.synth.plan import Plan

WAIST_YAW, WAIST_ROLL, WAIST_PITCH = 0, 1, 2
ARM = {0: 3, 1: 10}  # side -> first column
SH_PITCH, SH_ROLL, SH_YAW, ELBOW = 0, 1, 2, 3


def col(side: int, joint: int) -> int:
    return ARM[side] + joint


def side_sign(side: int) -> float:
    """+1 for the left arm, −1 for the right (roll/yaw joints mirror)."""
    return 1.0 if side == 0 else -1.0


def hold_envelope(plan: Plan, t0: float, t1: float, ramp: float = 0.5) -> np.ndarray:
    return envelope(plan.t, t0, t1, ramp)


def arm_swing(plan: Plan, amp: float) -> None:
    """Arm swing counter-phase to the legs: the arm opposite the forward foot swings forward."""
    yaw = plan.pelvis_rpy[:, 2]
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    rel = ((plan.foot_pos[:, 0, :2] - plan.foot_pos[:, 1, :2]) * fwd).sum(-1)  # left ahead of right
    sig = np.clip(rel / 0.4, -1.0, 1.0)
    plan.upper[:, col(0, SH_PITCH)] += amp * sig  # left leg ahead → left arm back
    plan.upper[:, col(1, SH_PITCH)] -= amp * sig
    plan.upper[:, WAIST_YAW] += -0.15 * amp * sig


def raise_arms(plan: Plan, sides: tuple[int, ...], pitch: float, roll: float, env: np.ndarray) -> None:
    """Raise arms forward (``pitch`` < 0) and/or sideways (``roll`` > 0), elbows straightening."""
    for s in sides:
        plan.upper[:, col(s, SH_PITCH)] += (pitch - plan.upper[:, col(s, SH_PITCH)]) * env
        plan.upper[:, col(s, SH_ROLL)] += (side_sign(s) * roll - plan.upper[:, col(s, SH_ROLL)]) * env
        plan.upper[:, col(s, ELBOW)] += (0.15 - plan.upper[:, col(s, ELBOW)]) * env


def wave(plan: Plan, side: int, freq: float, amp: float, env: np.ndarray) -> None:
    """Hand raised beside the head, forearm swinging side to side (shoulder yaw + elbow)."""
    ph = 2 * np.pi * freq * plan.t
    c = lambda j: col(side, j)  # noqa: E731
    sg = side_sign(side)
    plan.upper[:, c(SH_PITCH)] += (-0.4 - plan.upper[:, c(SH_PITCH)]) * env
    plan.upper[:, c(SH_ROLL)] += (sg * 1.35 - plan.upper[:, c(SH_ROLL)]) * env
    plan.upper[:, c(SH_YAW)] += sg * amp * np.sin(ph) * env
    plan.upper[:, c(ELBOW)] += (0.5 + 0.25 * np.sin(ph) - plan.upper[:, c(ELBOW)]) * env


def clap(plan: Plan, freq: float, env: np.ndarray) -> None:
    """Both arms forward, hands meeting and parting in front of the chest."""
    open_ = 0.5 * (1 + np.cos(2 * np.pi * freq * plan.t))
    for s in (0, 1):
        sg = side_sign(s)
        plan.upper[:, col(s, SH_PITCH)] += (-1.0 - plan.upper[:, col(s, SH_PITCH)]) * env
        plan.upper[:, col(s, SH_ROLL)] += (sg * (0.05 + 0.35 * open_) - plan.upper[:, col(s, SH_ROLL)]) * env
        plan.upper[:, col(s, SH_YAW)] += -sg * 0.4 * env
        plan.upper[:, col(s, ELBOW)] += (0.6 - plan.upper[:, col(s, ELBOW)]) * env


def swim(plan: Plan, freq: float, env: np.ndarray) -> None:
    """Breaststroke-like strokes in the air: reach forward, sweep out, pull in; torso leaning forward."""
    ph = 2 * np.pi * freq * plan.t
    for s in (0, 1):
        sg = side_sign(s)
        plan.upper[:, col(s, SH_PITCH)] += (-1.3 + 0.5 * np.cos(ph) - plan.upper[:, col(s, SH_PITCH)]) * env
        plan.upper[:, col(s, SH_ROLL)] += (sg * (0.5 + 0.45 * np.sin(ph)) - plan.upper[:, col(s, SH_ROLL)]) * env
        plan.upper[:, col(s, ELBOW)] += (0.6 - 0.5 * np.cos(ph) - plan.upper[:, col(s, ELBOW)]) * env
    plan.upper[:, WAIST_PITCH] += 0.3 * env


def flap(plan: Plan, freq: float, amp: float, env: np.ndarray) -> None:
    """Flapping: both arms up and down sideways with straight elbows."""
    ph = np.sin(2 * np.pi * freq * plan.t)
    for s in (0, 1):
        sg = side_sign(s)
        plan.upper[:, col(s, SH_ROLL)] += (sg * (0.9 + amp * ph) - plan.upper[:, col(s, SH_ROLL)]) * env
        plan.upper[:, col(s, SH_PITCH)] += (0.0 - plan.upper[:, col(s, SH_PITCH)]) * env
        plan.upper[:, col(s, ELBOW)] += (0.2 - plan.upper[:, col(s, ELBOW)]) * env


def tuck_arms(plan: Plan, env: np.ndarray) -> None:
    """Arms pulled in with bent elbows (spins)."""
    for s in (0, 1):
        plan.upper[:, col(s, SH_ROLL)] += (side_sign(s) * 0.1 - plan.upper[:, col(s, SH_ROLL)]) * env
        plan.upper[:, col(s, ELBOW)] += (1.6 - plan.upper[:, col(s, ELBOW)]) * env
        plan.upper[:, col(s, SH_PITCH)] += (-0.3 - plan.upper[:, col(s, SH_PITCH)]) * env
