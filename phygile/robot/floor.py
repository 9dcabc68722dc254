"""Floor-contact physics metrics of a G1 motion (used for the procedural library and generated motion).

* penetration (mm): mean over frames of max(0, −z_low), z_low the lowest collision-surface point;
* floating (mm): mean over frames of max(0, z_low − tol), tol = 5 mm (optionally over a frame mask);
* skating ratio: fraction of frames where a foot sole point (ankle_roll_link, sole centre) that is
  within ``contact_height`` of the floor in both adjacent frames moves horizontally faster than
  ``speed_threshold``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from phygile.robot.g1 import G1
from phygile.robot.kinematics import forward_kinematics, lowest_point

FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
#: Sole centre in the ankle_roll_link frame: between the heel/toe spheres, on their bottoms.
SOLE_POINT = np.array([0.035, 0.0, -0.035])


@dataclass(frozen=True)
class FloorMetrics:
    penetration_mm: float
    floating_mm: float
    skating_ratio: float
    num_frames: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def sole_points(robot: G1, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """World sole-centre points of both feet (T, 2, 3) from FK body poses."""
    ids = [robot.body_id(n) for n in FOOT_BODIES]
    return xpos[:, ids] + np.einsum("tbij,j->tbi", xmat[:, ids], SOLE_POINT)


def skating_ratio(feet: np.ndarray, fps: float, contact_height: float = 0.05, speed_threshold: float = 0.5) -> float:
    """Share of frames (of T−1 transitions) in which some near-floor foot slides faster than the threshold."""
    if feet.shape[0] < 2:
        return 0.0
    low = feet[..., 2] < contact_height  # (T, 2)
    both = low[1:] & low[:-1]
    speed = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1) * fps
    skate = (both & (speed > speed_threshold)).any(axis=1)
    return float(skate.mean())


def floor_metrics(robot: G1, qpos: np.ndarray, fps: float, float_tol: float = 0.005, contact_height: float = 0.05,
                  speed_threshold: float = 0.5, mask: np.ndarray | None = None) -> FloorMetrics:
    """Penetration / floating / skating of a clip ``qpos`` (T, 36); ``mask`` restricts floating frames."""
    kin = forward_kinematics(robot, qpos, with_geoms=True)
    z = lowest_point(robot, kin)
    pen = np.maximum(0.0, -z)
    flo = np.maximum(0.0, z - float_tol)
    if mask is not None:
        flo = flo[np.asarray(mask, dtype=bool)]
    feet = sole_points(robot, kin.xpos, kin.xmat)
    return FloorMetrics(
        penetration_mm=float(1000 * pen.mean()),
        floating_mm=float(1000 * flo.mean()) if flo.size else 0.0,
        skating_ratio=skating_ratio(feet, fps, contact_height, speed_threshold),
        num_frames=int(qpos.shape[0]),
    )
