"""Side canonicalization: one side per action in training, the named side restored by exact mirroring.

A frozen sentence encoder barely separates "left" from "right" (their MiniLM token states are close and
the rest of the sentence dominates), and a small generator trained briefly learns "kick" long before it
learns *which* leg. The robot is mirror-symmetric and the 262-D mirror is exact
(:func:`phygile.features.mirror.mirror_features`), so the side need not be learned at all:

* **training**: a caption that names only the right side ("kicks with the right leg", "turns right") is
  replaced by its mirror ("… left …", :func:`phygile.asfo.mirror.mirror_text`) *and* its motion is mirrored,
  so every side-named action is seen as a left one; captions naming both sides or none are unchanged;
* **inference**: a prompt naming only the right side is mirrored before encoding (and so are its
  negative prompt, prefix and target frame), and the generated features are mirrored back.

The model then only has to produce the left version of an action, for which all its data agrees.
"""

from __future__ import annotations

import re

from phygile.asfo.mirror import mirror_text

_LEFT = re.compile(r"\b(left|lefts|leftward|leftwards|counterclockwise|counter-clockwise|anticlockwise|"
                   r"anti-clockwise)\b", re.IGNORECASE)
#: "right" as a side, not as in "right away", "right after", "all right".
_RIGHT = re.compile(r"(?<!all )(?<!counter-)(?<!anti-)\b(right|rights|rightward|rightwards|clockwise)\b"
                    r"(?!\s+(?:away|after|before|now|then|there|here)\b)", re.IGNORECASE)


def named_sides(text: str) -> tuple[bool, bool]:
    """(names the left side, names the right side); 'clockwise' counts as right, 'counterclockwise' as left."""
    return bool(_LEFT.search(text)), bool(_RIGHT.search(text))


def needs_mirror(text: str) -> bool:
    """True for a caption that names the right side only: its canonical form is the mirrored one."""
    left, right = named_sides(text)
    return right and not left


def canonical(text: str) -> tuple[str, bool]:
    """(canonical caption, mirrored?) — see the module docstring."""
    return (mirror_text(text), True) if needs_mirror(text) else (text, False)
