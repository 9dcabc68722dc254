"""Text-fidelity checks of generated motion: side accuracy and action checks on fixed prompt sets.

**Side accuracy.** For a prompt that names a side, the named limb must move more than its mirror. The
amount of motion of an end effector is the path length of its pelvis-relative position expressed in the
per-frame heading frame (so walking or turning of the whole body does not count); effectors are the palms
(hand/arm prompts), the ankle-roll links (leg/foot/kick prompts) and the knees (knee prompts). Turn
prompts are scored by the sign of the total heading change (left = counter-clockwise about +z), sideways
prompts by the sign of the displacement along the initial heading frame's y axis (left = +y).
``side_accuracy`` = share of (prompt, seed) samples scored on the named side.

**Action checks** (one prompt family each, measured on the post-processed motion):

* jump flight: longest run of frames in which the lowest collision point of each foot is above
  ``flight_height`` (2 cm; a foot standing on its toes or heel is on the floor, whatever its sole centre
  does); ``flight_apex_m`` = the pelvis's highest point in that run above its height in the frame before it
  (take-off). Passes when the run lasts T ≥ ``flight_min_s`` (0.1 s) **and** is ballistic: an airborne body
  rises g·T²/8 in free fall, and the apex must reach at least half of that (``BALLISTIC_SHARE``). Without the
  second rule a body held 3 cm up for a second, with no push-off and no fall (seen in post-processed output
  whose contact channels went off while the feet stayed put), would count as a one-second jump;
* squat: pelvis depth = start height − min height; return = (end height − min height) / depth, clipped to
  [0, 1]; passes with depth ≥ 0.15 m and return ≥ 0.5;
* walk: displacement along the initial heading (m); passes with ≥ 0.5 m;
* turn: total heading change (deg, + = left); passes with |angle| ≥ 45° on the named side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phygile.core.rotations import quat_rotate, quat_yaw, yaw_quat
from phygile.robot.contact import foot_lowest_points, runs
from phygile.robot.g1 import G1, ROOT_BODY
from phygile.robot.kinematics import forward_kinematics

GRAVITY = 9.81  # m/s²
BALLISTIC_SHARE = 0.5  # the share of the free-fall apex g·T²/8 a flight of T seconds must reach


@dataclass(frozen=True)
class SidePrompt:
    text: str
    side: str  # "left" | "right"
    kind: str  # "hand" | "foot" | "knee" | "turn" | "lateral"


def _pairs(kind: str, *templates: str) -> tuple[SidePrompt, ...]:
    return tuple(SidePrompt(t.format(side=s), s, kind) for t in templates for s in ("left", "right"))


#: Fixed side prompt set: hands, arms, legs, kicks, knees, turns and sideways steps, both sides each.
SIDE_PROMPTS: tuple[SidePrompt, ...] = (
    *_pairs("hand", "a person waves the {side} hand", "someone raises their {side} arm above the head",
            "the man waves hello with his {side} hand", "a person lifts the {side} arm to the side"),
    *_pairs("foot", "a person kicks with the {side} leg", "someone kicks forward with the {side} foot",
            "a person stands on one leg and lifts the {side} foot", "a person lunges forward with the {side} leg"),
    *_pairs("knee", "a person raises the {side} knee up high"),
    *_pairs("turn", "a person turns {side}", "someone turns around to the {side}"),
    *_pairs("lateral", "a person steps sideways to the {side}", "someone shuffles to the {side}"),
)

#: Action-check prompts: (family, prompt).
ACTION_PROMPTS: tuple[tuple[str, str], ...] = (
    ("jump", "a person jumps in place"), ("jump", "someone jumps up and down twice"),
    ("squat", "a person squats down and stands up"), ("squat", "someone does a deep squat and rises again"),
    ("walk", "a person walks forward"), ("walk", "someone walks straight ahead at a normal pace"),
    ("turn_left", "a person turns left in place"), ("turn_right", "a person turns right in place"),
)

_EFFECTORS = {"hand": ("left_palm", "right_palm"), "foot": ("left_ankle_roll_link", "right_ankle_roll_link"),
              "knee": ("left_knee_link", "right_knee_link")}


def _points(robot: G1, kin, names: tuple[str, ...]) -> np.ndarray:
    cols = []
    for n in names:
        kind, i = robot.point_ref(n)
        cols.append(kin.site_xpos[:, i] if kind == "site" else kin.xpos[:, i])
    return np.stack(cols, axis=1)  # (T, P, 3)


def heading(qpos: np.ndarray) -> np.ndarray:
    """Unwrapped heading angle (T,) of the root, rad."""
    return np.unwrap(quat_yaw(qpos[:, 3:7]))


def side_score(robot: G1, qpos: np.ndarray, kind: str) -> float:
    """Signed side evidence: > 0 means the motion favours the left side (see module docstring)."""
    if kind == "turn":
        h = heading(qpos)
        return float(h[-1] - h[0])
    if kind == "lateral":
        d = qpos[-1, :3] - qpos[0, :3]
        local = quat_rotate(yaw_quat(-heading(qpos)[0]), d)
        return float(local[1])
    if kind not in _EFFECTORS:
        raise ValueError(f"side_score: unknown kind {kind!r}")
    kin = forward_kinematics(robot, qpos)
    p = _points(robot, kin, _EFFECTORS[kind])
    root = kin.xpos[:, robot.body_id(ROOT_BODY)]
    inv = yaw_quat(-heading(qpos))  # (T, 4)
    rel = quat_rotate(inv[:, None], p - root[:, None])  # (T, 2, 3)
    path = np.linalg.norm(np.diff(rel, axis=0), axis=-1).sum(axis=0)  # (2,) left, right
    return float(path[0] - path[1])


def side_correct(robot: G1, qpos: np.ndarray, prompt: SidePrompt) -> bool:
    s = side_score(robot, qpos, prompt.kind)
    return s > 0 if prompt.side == "left" else s < 0


def longest_span(mask: np.ndarray) -> tuple[int, int]:
    """[start, stop) of the first longest run of True ((0, 0) when there is none)."""
    return max(runs(mask), key=lambda r: r[1] - r[0], default=(0, 0))


def action_values(robot: G1, qpos: np.ndarray, fps: float, flight_height: float = 0.02) -> dict[str, float]:
    """Every action figure of one motion (flight s and apex m, squat depth/return, walk m, turn deg)."""
    kin = forward_kinematics(robot, qpos, with_geoms=True)
    a, b = longest_span((foot_lowest_points(robot, kin) > flight_height).all(axis=1))
    z = qpos[:, 2]
    apex = float(z[a:b].max() - z[max(a - 1, 0)]) if b > a else 0.0
    depth = float(z[0] - z.min())
    ret = float(np.clip((z[-1] - z.min()) / depth, 0.0, 1.0)) if depth > 1e-6 else 0.0
    h = heading(qpos)
    forward = float(quat_rotate(yaw_quat(-h[0]), qpos[-1, :3] - qpos[0, :3])[0])
    return {"flight_s": (b - a) / fps, "flight_apex_m": apex, "squat_depth_m": depth, "squat_return": ret,
            "walk_m": forward, "turn_deg": float(np.degrees(h[-1] - h[0]))}


def ballistic(flight_s: float, apex_m: float) -> bool:
    """Whether a flight of ``flight_s`` seconds rose at least ``BALLISTIC_SHARE`` of the free-fall apex."""
    return apex_m >= BALLISTIC_SHARE * GRAVITY * flight_s**2 / 8.0


def action_pass(family: str, v: dict[str, float], flight_min_s: float = 0.1) -> bool:
    """The pass rule of each action family (module docstring)."""
    if family == "jump":
        return v["flight_s"] >= flight_min_s and ballistic(v["flight_s"], v["flight_apex_m"])
    if family == "squat":
        return v["squat_depth_m"] >= 0.15 and v["squat_return"] >= 0.5
    if family == "walk":
        return v["walk_m"] >= 0.5
    if family == "turn_left":
        return v["turn_deg"] >= 45.0
    if family == "turn_right":
        return v["turn_deg"] <= -45.0
    raise ValueError(f"action_pass: unknown family {family!r}")
