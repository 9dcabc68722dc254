"""Left↔right mirroring of 262-D features, consistent with :func:`phygile.data.mirror.mirror_clip`.

Reflection S = diag(1, −1, 1) through the x–z plane. Because every vector feature lives in the
per-frame heading frame and the mirrored clip's heading is −ψ, mirroring is a fixed signed permutation
of the 262 dims (precomputed once): position / velocity vectors v → S v of the counterpart point; root
angular velocity (a pseudo-vector) ω → −S ω; body rotations R → S R S of the counterpart body, i.e. in
6D the first column c0 → S c0 and the second c1 → −S c1; contact channels swap sides.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from phygile.features import layout as L
from phygile.robot.g1 import (
    FOOT_CONTACT_BODIES,
    HAND_CONTACT_POINTS,
    JOINT_NAMES,
    RIC_POINTS,
    VEL_POINTS,
    swap_side,
)


def _point_block(names: tuple[str, ...], start: int, perm: np.ndarray, sign: np.ndarray) -> None:
    for i, n in enumerate(names):
        j = names.index(swap_side(n))
        perm[start + 3 * i : start + 3 * i + 3] = start + 3 * j + np.arange(3)
        sign[start + 3 * i + 1] = -1.0


@lru_cache(maxsize=1)
def mirror_map() -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign), both (262,): ``mirrored[..., d] = sign[d] * feats[..., perm[d]]``."""
    perm = np.arange(L.DIM)
    sign = np.ones(L.DIM)
    sign[L.ROOT_ANGVEL.start + 0] = -1.0  # ω → −Sω: x and z flip
    sign[L.ROOT_ANGVEL.start + 2] = -1.0
    sign[L.ROOT_LINVEL.start + 1] = -1.0  # v → Sv
    _point_block(RIC_POINTS, L.P_RIC.start, perm, sign)
    _point_block(VEL_POINTS, L.LOCAL_VEL.start, perm, sign)
    r0 = L.ROT6D.start
    for i, n in enumerate(JOINT_NAMES):
        j = JOINT_NAMES.index(swap_side(n))
        perm[r0 + 6 * i : r0 + 6 * i + 6] = r0 + 6 * j + np.arange(6)
        sign[r0 + 6 * i : r0 + 6 * i + 6] = [1.0, -1.0, 1.0, -1.0, 1.0, -1.0]
    for names, block in ((FOOT_CONTACT_BODIES, L.FOOT_CONTACT), (HAND_CONTACT_POINTS, L.HAND_CONTACT)):
        for i, n in enumerate(names):
            perm[block.start + i] = block.start + names.index(swap_side(n))
    return perm, sign


def mirror_features(feats: np.ndarray) -> np.ndarray:
    """Mirror features (..., 262) left↔right (numpy; torch tensors: index with the same map)."""
    perm, sign = mirror_map()
    return feats[..., perm] * sign.astype(feats.dtype)
