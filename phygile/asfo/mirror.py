"""Mirroring a whole training sample for ASFO's rarity-dependent augmentation.

Motion (:func:`phygile.data.mirror.mirror_clip`), 262-D features
(:func:`phygile.features.mirror.mirror_features`), captions (left ↔ right words swapped) and
side-specific tags (``*_left`` ↔ ``*_right``) are mirrored together so the sample stays consistent.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from phygile.data.mirror import mirror_clip
from phygile.data.motion import Caption, MotionClip
from phygile.features.mirror import mirror_features
from phygile.robot.g1 import G1

_SIDE = re.compile(r"\b(left|right|lefts|rights|leftward|rightward|leftwards|rightwards|clockwise|counterclockwise|"
                   r"counter-clockwise|anticlockwise|anti-clockwise)\b", re.IGNORECASE)
_SWAP = {"left": "right", "right": "left", "lefts": "rights", "rights": "lefts", "leftward": "rightward",
         "rightward": "leftward", "leftwards": "rightwards", "rightwards": "leftwards",
         "clockwise": "counterclockwise", "counterclockwise": "clockwise", "counter-clockwise": "clockwise",
         "anticlockwise": "clockwise", "anti-clockwise": "clockwise"}


def _match_case(src: str, word: str) -> str:
    if src.isupper():
        return word.upper()
    if src[0].isupper():
        return word[0].upper() + word[1:]
    return word


def mirror_text(text: str) -> str:
    """Swap side words ('left' ↔ 'right', 'clockwise' ↔ 'counterclockwise'), keeping case."""
    return _SIDE.sub(lambda m: _match_case(m.group(0), _SWAP[m.group(0).lower()]), text)


def mirror_captions(captions: list[Caption]) -> list[Caption]:
    return [Caption(mirror_text(c.text), c.start, c.end) for c in captions]


def mirror_tag(tag: str) -> str:
    for a, b in (("_left", "_right"), ("_right", "_left")):
        if tag.endswith(a):
            return tag[: -len(a)] + b
    return tag


def mirror_tags(tags: list[str]) -> list[str]:
    return sorted(mirror_tag(t) for t in tags)


@dataclass
class Sample:
    """One ASFO training draw: the motion, its 262-D features, captions and action tags."""

    clip: MotionClip
    features: np.ndarray | None
    captions: list[Caption]
    tags: list[str]


def mirror_sample(robot: G1, sample: Sample) -> Sample:
    """The whole sample mirrored left↔right, every part consistently (paper, ASFO paragraph)."""
    caps = mirror_captions(sample.captions)
    return Sample(
        clip=mirror_clip(robot, sample.clip, captions=mirror_captions(sample.clip.captions)),
        features=None if sample.features is None else mirror_features(sample.features),
        captions=caps,
        tags=mirror_tags(sample.tags),
    )


def maybe_mirror(robot: G1, sample: Sample, p_mir: float, rng: np.random.Generator) -> Sample:
    """Use the mirrored sample with probability p_mir, the original otherwise."""
    return mirror_sample(robot, sample) if rng.random() < p_mir else sample
