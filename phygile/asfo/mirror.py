"""Mirroring a whole training sample for ASFO's rarity-dependent augmentation.

Motion (:func:`phygile.data.mirror.mirror_clip`), 262-D features
(:func:`phygile.features.mirror.mirror_features`), captions (left ↔ right words swapped) and
side-specific tags (``*_left`` ↔ ``*_right``) are mirrored together so the sample stays consistent.
"""

from __future__ import annotations

import re

from phygile.data.motion import Caption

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
