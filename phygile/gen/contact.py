"""Contact-consistent output: floor alignment and stance-foot clean-up of a generated G1 motion.

The features inverse (:func:`phygile.features.inverse.features_to_motion`) takes the root height straight
from the root-height channel and integrates the root's horizontal path from the predicted velocities, so a
generated motion can sink into the floor and its stance feet can slide. Both are fixed here from the
motion's own foot-contact channels (262-D layout dims 256–259, paper "Robot Motion Representation"):

* **stance** per side: either of the side's two contact channels > 0.5, cleaned of one-frame flicker
  (a 3-frame majority filter); except in **flight** frames (:func:`airborne_frames`), where both feet are
  more than ``flight_height`` (2 cm) above the motion's own floor level: the generated channels stay on
  through short flights, and the floor alignment then pulled the jumping feet down to the floor (3 of the 4
  flights of the jump action checks' samples were lost that way, measured 2026-12-24, docs/generator.md);
* **floor alignment**: in a frame with a stance foot, the root is shifted vertically so that the lowest
  collision point of the lowest stance foot is at z = 0; between stance frames (flight) the shift is
  interpolated linearly, so a jump keeps its own height profile; finally no point of the body may be below
  the floor in any frame (the shift is raised where it would be);
* **stance-foot sliding**: damped least-squares IK on the six leg joints puts each stance foot's lowest
  point on the floor in every stance frame and holds its sole point's xy where the foot is lowest in its
  stance run, the foot's orientation kept near the generated one (:func:`phygile.robot.contact.pin_stance_feet`:
  the contact channels often switch on while a landing foot is still coming down, and pinning the first
  frame held it there, up to 4 cm above the floor for the whole run, even on ground-truth walks); joint
  limits respected; the joint offsets fade in over ``blend`` frames before touch-down and out over ``blend``
  frames after lift-off (without the fade-in, a foot flagged early jumped to its landing spot in one frame).
  When the generated root has moved so far that the leg cannot reach the pinned point (IK residual >
  ``max_residual``), the foot is re-planted where the motion puts it: one visible re-plant instead of a
  slide through the whole run, and the root path keeps its locomotion.
* optionally (``root_from_feet``) the root's horizontal path is first re-integrated from the stance feet
  (root displacement corrected by the mean slide of the stance soles). Off by default: with the CPU-budget
  generator it erased locomotion (a "walks forward" prompt: 0.5 m raw → ≈ 0 m), because its stance legs
  do not push the body along — the predicted root velocity carries the walk, not the legs.

The clean-up itself is robot-level (:mod:`phygile.robot.contact`, shared with the retargeter); this module
derives the stance from the features and composes the steps. FK by MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phygile.features.layout import SLICES
from phygile.robot.contact import foot_lowest_points, majority3, plant_on_floor, remove_foot_sliding
from phygile.robot.g1 import G1
from phygile.robot.kinematics import Kinematics, forward_kinematics


@dataclass(frozen=True)
class ContactResult:
    """Post-processed ``qpos`` (T, 36) and what was done to it."""

    qpos: np.ndarray
    stance: np.ndarray  # (T, 2) bool, left / right
    height_shift: np.ndarray  # (T,) m added to the root height
    slide_removed_m: float  # total horizontal stance-foot travel removed from the root path


def stance_from_features(feats: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(T, 2) bool left/right stance from the four foot-contact channels, one-frame flicker removed."""
    c = np.asarray(feats)[:, SLICES["foot_contact"]] > threshold  # L pitch, L roll, R pitch, R roll
    return majority3(np.stack([c[:, 0] | c[:, 1], c[:, 2] | c[:, 3]], axis=1))


def airborne_frames(robot: G1, qpos: np.ndarray, height: float = 0.02, kin: Kinematics | None = None) -> np.ndarray:
    """(T,) bool: frames in which the lowest collision point of each foot is more than ``height`` above the
    motion's own floor level, the median over frames of the lower foot's lowest point (the raw motion's root
    height is not yet aligned to z = 0, and sinks or floats by a few millimetres from frame to frame); a
    one-frame blip (a rattle of the root height, not a flight) is removed as the channels' flicker is.
    ``kin``: ``qpos``'s forward kinematics with geoms where the caller has it (computed otherwise)."""
    q = np.asarray(qpos, np.float64)
    if not len(q):
        return np.zeros(0, bool)
    kin = forward_kinematics(robot, q, with_geoms=True) if kin is None else kin
    feet = foot_lowest_points(robot, kin)  # (T, 2)
    return majority3((feet > np.median(feet.min(axis=1)) + height).all(axis=1))


def make_contact_consistent(robot: G1, qpos: np.ndarray, feats: np.ndarray, ik: bool = True,
                            root_from_feet: bool = False, flight_height: float | None = 0.02) -> ContactResult:
    """Optional root re-integration from the feet, floor alignment, stance feet pinned by leg IK (``ik``),
    and a last pass that keeps every point above the floor (module docstring). Stance is the contact
    channels' except in :func:`airborne_frames` (``flight_height``; None: the channels alone)."""
    stance = stance_from_features(feats)
    if len(stance) != len(qpos):
        raise ValueError(f"contact: {len(stance)} feature frames for {len(qpos)} motion frames")
    q, slid = np.array(qpos, np.float64), 0.0
    kin = forward_kinematics(robot, q, with_geoms=True) if len(q) else None  # one FK for the flights and the floor
    if flight_height is not None:
        stance &= ~airborne_frames(robot, q, flight_height, kin)[:, None]
    if root_from_feet:
        q, slid = remove_foot_sliding(robot, q, stance)
        kin = None  # the root moved
    q, shift = plant_on_floor(robot, q, stance, pin=ik, kin=kin)
    return ContactResult(q, stance, shift, slid)
