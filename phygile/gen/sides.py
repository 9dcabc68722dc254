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

With ``canonical_neutral`` (``train_diffusion.canonical_neutral``) the motions of captions naming no side are
put in a canonical side form too: each training window of such a caption is mirrored when its right limbs
travel farther than its left ones (:func:`limb_dominance`), so *every* one-sided motion the model sees is a
left one and the side of its output no longer depends on the text encoder telling "left" from "right". At
inference a side-neutral prompt's output is mirrored with probability ½ (seeded), which restores the
left/right balance of its samples.
"""

from __future__ import annotations

import re

import numpy as np

from phygile.asfo.mirror import mirror_text
from phygile.features import layout as L
from phygile.robot.g1 import RIC_POINTS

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


def names_no_side(text: str) -> bool:
    """True for a caption that names neither side (its motion is canonicalized by :func:`limb_dominance`)."""
    return not any(named_sides(text))


_LEFT_POINTS = [i for i, n in enumerate(RIC_POINTS) if n.startswith("left_")]
_RIGHT_POINTS = [RIC_POINTS.index("right_" + RIC_POINTS[i][5:]) for i in _LEFT_POINTS]


def limb_dominance(feats: np.ndarray) -> float:
    """Path length of the left limb points minus that of their right counterparts (m), > 0: left-dominant.

    ``feats`` (T, 262) raw features; the points are the ``p_ric`` block (elbows, wrists, palms, knees, ankles:
    root-relative, per-frame heading frame), so walking or turning of the whole body does not count. Exactly
    antisymmetric under :func:`phygile.features.mirror.mirror_features`.
    """
    p = np.asarray(feats, np.float64)[:, L.P_RIC].reshape(len(feats), -1, 3)
    path = np.linalg.norm(np.diff(p, axis=0), axis=-1).sum(axis=0)  # (12,)
    return float(path[_LEFT_POINTS].sum() - path[_RIGHT_POINTS].sum())
