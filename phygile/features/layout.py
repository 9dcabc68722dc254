"""The 262-D per-frame robot feature layout — defined here once, used by every stage.

Paper, method section "Robot Motion Representation" (and appendix "Block-wise Normalization")::

    dims      block        size   content (all vectors in the per-frame heading frame H_t)
    0–2       root_angvel    3    root angular velocity (rad/s)
    3–5       root_linvel    3    root linear velocity (m/s)
    6         root_height    1    pelvis z, world (m)
    7–42      p_ric         36    12 RIC_POINTS × 3, root-relative positions (m)
    43–216    rot6d        174    29 joint child bodies × 6D orientation (Zhou et al.)
    217–255   local_vel     39    13 VEL_POINTS × 3, linear velocities (m/s)
    256–259   foot_contact   4    FOOT_CONTACT_BODIES order, {0, 1}
    260–261   hand_contact   2    HAND_CONTACT_POINTS order, {0, 1}

Blocks 0–2, 3–5, 6, 7–42 and 217–255 are z-scored by :mod:`phygile.features.stats`; the 6D
rotations and the contact flags are left untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phygile.robot.g1 import FOOT_CONTACT_BODIES, HAND_CONTACT_POINTS, NUM_DOF, RIC_POINTS, VEL_POINTS

#: Bumped whenever the meaning of any dimension changes (written into stats and datasets).
LAYOUT_VERSION = "g1-262/1"


@dataclass(frozen=True)
class Block:
    """A named contiguous range ``[start, stop)`` of the feature vector."""

    name: str
    start: int
    stop: int
    normalized: bool

    @property
    def size(self) -> int:
        return self.stop - self.start

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


_WIDTHS: tuple[tuple[str, int, bool], ...] = (
    ("root_angvel", 3, True),
    ("root_linvel", 3, True),
    ("root_height", 1, True),
    ("p_ric", 3 * len(RIC_POINTS), True),
    ("rot6d", 6 * NUM_DOF, False),
    ("local_vel", 3 * len(VEL_POINTS), True),
    ("foot_contact", len(FOOT_CONTACT_BODIES), False),
    ("hand_contact", len(HAND_CONTACT_POINTS), False),
)


def _build_blocks() -> tuple[Block, ...]:
    blocks, start = [], 0
    for name, width, norm in _WIDTHS:
        blocks.append(Block(name, start, start + width, norm))
        start += width
    return tuple(blocks)


BLOCKS: tuple[Block, ...] = _build_blocks()
#: Total feature dimension (262).
DIM: int = BLOCKS[-1].stop
#: name → (start, stop).
DIM_MAP: dict[str, tuple[int, int]] = {b.name: (b.start, b.stop) for b in BLOCKS}
#: name → slice, for indexing ``feats[..., SLICES["p_ric"]]``.
SLICES: dict[str, slice] = {b.name: b.slice for b in BLOCKS}
#: Names of the z-scored blocks (appendix "Block-wise Normalization").
NORMALIZED_BLOCKS: tuple[str, ...] = tuple(b.name for b in BLOCKS if b.normalized)

ROOT_ANGVEL = SLICES["root_angvel"]
ROOT_LINVEL = SLICES["root_linvel"]
ROOT_HEIGHT = BLOCKS[2].start  # a single index
P_RIC = SLICES["p_ric"]
ROT6D = SLICES["rot6d"]
LOCAL_VEL = SLICES["local_vel"]
FOOT_CONTACT = SLICES["foot_contact"]
HAND_CONTACT = SLICES["hand_contact"]

assert DIM == 262, DIM
assert DIM_MAP["rot6d"] == (43, 217) and DIM_MAP["local_vel"] == (217, 256), DIM_MAP


def normalized_mask() -> np.ndarray:
    """(262,) bool: True on the dimensions of the z-scored blocks."""
    mask = np.zeros(DIM, dtype=bool)
    for b in BLOCKS:
        if b.normalized:
            mask[b.slice] = True
    return mask


def normalized_dims() -> np.ndarray:
    """Indices (int64) of the z-scored dimensions, ascending."""
    return np.flatnonzero(normalized_mask())


def block_of(dim: int) -> Block:
    """The block that dimension ``dim`` belongs to."""
    for b in BLOCKS:
        if b.start <= dim < b.stop:
            return b
    raise IndexError(f"feature dim {dim} outside [0, {DIM})")
