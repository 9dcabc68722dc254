"""Left↔right mirroring of a motion record through the world x–z plane (y → −y).

Joints: counterpart swap + sign flip of roll/yaw joints (``G1.mirror_dof``). Root: y negated;
orientation R' = S R S with S = diag(1, −1, 1), i.e. quaternion (w, x, y, z) → (w, −x, y, −z).
Valid because Menagerie's G1 is built mirror-symmetric (tested: FK of the mirrored motion equals the
reflected FK of the original, body by body).
"""

from __future__ import annotations

import numpy as np

from phygile.core.rotations import mirror_quat_xz
from phygile.data.motion import MotionClip
from phygile.robot.g1 import G1

REFLECT = np.array([1.0, -1.0, 1.0])


def mirror_clip(robot: G1, clip: MotionClip, clip_id: str | None = None, captions=None) -> MotionClip:
    """The mirrored clip (captions unchanged unless given: see :mod:`phygile.asfo.mirror`)."""
    return MotionClip(
        clip_id or clip.clip_id,
        clip.fps,
        clip.root_pos * REFLECT,
        mirror_quat_xz(clip.root_quat),
        robot.mirror_dof(clip.dof_pos),
        clip.source,
        list(clip.captions) if captions is None else captions,
    )
