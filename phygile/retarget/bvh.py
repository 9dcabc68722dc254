"""BVH (Biovision Hierarchy) motion capture: an exact reader, forward kinematics and a writer.

Conventions (those of the CMU, LaFAN1 and Mixamo exports):

* ``HIERARCHY``: one ``ROOT``, nested ``JOINT`` blocks and ``End Site`` leaves; every joint has an ``OFFSET``
  (its translation in the parent frame at rest) and a ``CHANNELS n <names>`` line in any order of
  ``X/Y/Zposition`` and ``X/Y/Zrotation``. An End Site becomes a channel-less joint named ``<parent>_end``.
* ``MOTION``: ``Frames: N``, ``Frame Time: dt`` and N lines of as many numbers as there are channels.
* Rotation channels are intrinsic Euler angles in degrees applied in the listed order: for
  ``Zrotation Xrotation Yrotation`` the local rotation is ``R = Rz(a) · Rx(b) · Ry(c)``.
* Position channels give the joint's translation in its parent frame on those axes, replacing the
  OFFSET's component (the LaFAN1 / CMU convention; their roots have OFFSET 0 anyway).
* World pose: ``R_w = R_w(parent) · R``, ``p_w = p_w(parent) + R_w(parent) · t``.

Every problem raises :class:`~phygile.data.errors.FormatError` with the file and line (and frame).
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phygile.data.errors import FormatError

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_AXIS = {"X": 0, "Y": 1, "Z": 2}
#: refuse files whose hierarchy nests deeper than this (a malformed file, not a skeleton)
MAX_DEPTH = 128


@dataclass
class Skeleton:
    """Joints in file order (a parent always precedes its children)."""

    names: list[str]
    parents: np.ndarray  # (J,) int, -1 for the root
    offsets: np.ndarray  # (J, 3) rest translation in the parent frame (file units)
    channels: list[tuple[str, ...]]  # per joint, e.g. ('Zrotation', 'Xrotation', 'Yrotation'); () for an End Site

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def index(self, name: str) -> int:
        return self.names.index(name)


@dataclass
class BVH:
    skeleton: Skeleton
    frame_time: float  # s
    values: np.ndarray  # (T, C) channel values in file order (degrees / file units)
    path: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """World joint positions (T, J, 3) and rotations (T, J, 3, 3), in file units and axes."""
        return forward_kinematics(self.skeleton, self.values)

    def rest_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World joint positions (J, 3) and rotations (J, 3, 3) of the rest pose: every rotation channel zero,
        a non-root joint's position channels at its OFFSET, the root at the origin."""
        sk, values, col = self.skeleton, np.zeros((1, self.skeleton.num_channels)), 0
        for j, chans in enumerate(sk.channels):
            for ch in chans:
                if ch.endswith("position") and sk.parents[j] >= 0:
                    values[0, col] = sk.offsets[j][_AXIS[ch[0]]]
                col += 1
        pos, rot = forward_kinematics(sk, values)
        return pos[0], rot[0]


def axis_rotation(axis: int, deg: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) about a coordinate axis (0 = X, 1 = Y, 2 = Z) by ``deg`` degrees."""
    a = np.radians(np.asarray(deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def forward_kinematics(sk: Skeleton, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FK of every frame (module docstring for the conventions)."""
    t = values.shape[0]
    nj = len(sk.names)
    pos = np.zeros((t, nj, 3))
    rot = np.zeros((t, nj, 3, 3))
    col = 0
    for j in range(nj):
        trans = np.repeat(sk.offsets[j][None], t, axis=0)
        local = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        for ch in sk.channels[j]:
            v = values[:, col]
            col += 1
            axis = _AXIS[ch[0]]
            if ch.endswith("position"):
                trans[:, axis] = v
            else:
                local = local @ axis_rotation(axis, v)
        p = sk.parents[j]
        if p < 0:
            pos[:, j] = trans
            rot[:, j] = local
        else:
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", rot[:, p], trans)
            rot[:, j] = rot[:, p] @ local
    return pos, rot


# ------------------------------------------------------------------------------------------ reading
class _Lines:
    """Non-empty lines with their 1-based numbers; ``where`` names the current one."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.items = [(i + 1, ln.split()) for i, ln in enumerate(text.splitlines()) if ln.strip()]
        self.k = 0

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.k >= len(self.items):
            last = self.items[-1][0] if self.items else 0
            raise FormatError(self.path, f"line {last + 1}", f"unexpected end of file (expected {what})")
        item = self.items[self.k]
        self.k += 1
        return item

    def fail(self, line: int, reason: str) -> FormatError:
        return FormatError(self.path, f"line {line}", reason)


def _floats(lines: _Lines, line: int, toks: list[str], n: int, what: str) -> list[float]:
    if len(toks) != n:
        raise lines.fail(line, f"{what}: expected {n} numbers, got {len(toks)}")
    try:
        out = [float(x) for x in toks]
    except ValueError:
        raise lines.fail(line, f"{what}: not a number in {' '.join(toks)!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise lines.fail(line, f"{what}: non-finite value in {' '.join(toks)!r}")
    return out


def _add_joint(lines: _Lines, line: int, sk: dict[str, list], name: str, parent: int, offset: list[float] | None) -> int:
    if name in sk["names"]:
        raise lines.fail(line, f"duplicate joint name {name!r}")
    sk["names"].append(name)
    sk["parents"].append(parent)
    sk["offsets"].append(offset)
    sk["channels"].append(())
    return len(sk["names"]) - 1


def _parse_joint(lines: _Lines, name: str, parent: int, sk: dict[str, list], depth: int) -> None:
    if depth > MAX_DEPTH:
        raise lines.fail(lines.items[lines.k - 1][0], f"hierarchy nested deeper than {MAX_DEPTH}")
    ln, toks = lines.next("'{'")
    if toks != ["{"]:
        raise lines.fail(ln, f"expected '{{' after joint {name!r}, got {' '.join(toks)!r}")
    idx = _add_joint(lines, ln, sk, name, parent, None)
    while True:
        ln, toks = lines.next("OFFSET, CHANNELS, JOINT, End Site or '}'")
        key = toks[0]
        if key == "OFFSET":
            sk["offsets"][idx] = _floats(lines, ln, toks[1:], 3, f"OFFSET of {name!r}")
        elif key == "CHANNELS":
            if len(toks) < 2 or not toks[1].isdigit():
                raise lines.fail(ln, f"CHANNELS of {name!r}: expected a channel count")
            n, chans = int(toks[1]), tuple(toks[2:])
            if n != len(chans):
                raise lines.fail(ln, f"CHANNELS of {name!r}: count says {n}, {len(chans)} channel names follow")
            bad = [c for c in chans if c not in CHANNEL_NAMES]
            if bad:
                raise lines.fail(ln, f"CHANNELS of {name!r}: unknown channel {bad[0]!r} (known: {', '.join(CHANNEL_NAMES)})")
            if len(set(chans)) != len(chans):
                raise lines.fail(ln, f"CHANNELS of {name!r}: a channel is listed twice")
            sk["channels"][idx] = chans
        elif key == "JOINT":
            if len(toks) < 2:
                raise lines.fail(ln, "JOINT without a name")
            _parse_joint(lines, " ".join(toks[1:]), idx, sk, depth + 1)
        elif key == "End" and toks[1:2] == ["Site"]:
            ln2, t2 = lines.next("'{'")
            if t2 != ["{"]:
                raise lines.fail(ln2, "expected '{' after End Site")
            ln3, t3 = lines.next("OFFSET")
            if t3[0] != "OFFSET":
                raise lines.fail(ln3, f"End Site of {name!r}: expected OFFSET, got {' '.join(t3)!r}")
            off = _floats(lines, ln3, t3[1:], 3, f"End Site OFFSET of {name!r}")
            ln4, t4 = lines.next("'}'")
            if t4 != ["}"]:
                raise lines.fail(ln4, "expected '}' closing the End Site")
            _add_joint(lines, ln3, sk, f"{name}_end", idx, off)
        elif key == "}":
            if sk["offsets"][idx] is None:
                raise lines.fail(ln, f"joint {name!r} has no OFFSET")
            return
        else:
            raise lines.fail(ln, f"unexpected {' '.join(toks)!r} in joint {name!r}")


def parse_bvh(text: str, path: str | os.PathLike[str] = "<bvh>", max_frames: int | None = None) -> BVH:
    """Parse BVH text; raises :class:`FormatError` naming ``path`` and the line."""
    p = Path(path)
    lines = _Lines(p, text)
    ln, toks = lines.next("HIERARCHY")
    if toks != ["HIERARCHY"]:
        raise lines.fail(ln, f"expected HIERARCHY, got {' '.join(toks)!r} (not a BVH file?)")
    ln, toks = lines.next("ROOT")
    if toks[0] != "ROOT" or len(toks) < 2:
        raise lines.fail(ln, f"expected 'ROOT <name>', got {' '.join(toks)!r}")
    sk: dict[str, list] = {"names": [], "parents": [], "offsets": [], "channels": []}
    _parse_joint(lines, " ".join(toks[1:]), -1, sk, 0)
    ln, toks = lines.next("MOTION")
    if toks != ["MOTION"]:
        raise lines.fail(ln, f"expected MOTION after the hierarchy, got {' '.join(toks)!r} (a second ROOT?)")
    ln, toks = lines.next("Frames:")
    if toks[:1] != ["Frames:"] or len(toks) != 2 or not toks[1].isdigit():
        raise lines.fail(ln, f"expected 'Frames: <count>', got {' '.join(toks)!r}")
    n = int(toks[1])
    ln, toks = lines.next("Frame Time:")
    if toks[:2] != ["Frame", "Time:"] or len(toks) != 3:
        raise lines.fail(ln, f"expected 'Frame Time: <seconds>', got {' '.join(toks)!r}")
    dt = _floats(lines, ln, toks[2:], 1, "Frame Time")[0]
    if not dt > 0:
        raise lines.fail(ln, f"Frame Time must be > 0, got {dt}")
    skel = Skeleton(sk["names"], np.array(sk["parents"], dtype=np.int64),
                    np.array(sk["offsets"], dtype=np.float64), list(sk["channels"]))
    nc = skel.num_channels
    if n == 0:
        raise lines.fail(ln, "the file has no frames (Frames: 0)")
    n_read = n if max_frames is None else min(n, max_frames)
    values = np.empty((n_read, nc))
    for f in range(n_read):
        ln, toks = lines.next(f"frame {f} of {n} (the file ends early: truncated?)")
        if len(toks) != nc:
            raise FormatError(p, f"line {ln} (frame {f})",
                              f"expected {nc} channel values, got {len(toks)}")
        try:
            row = np.array([float(x) for x in toks])
        except ValueError:
            raise FormatError(p, f"line {ln} (frame {f})", "not a number among the channel values") from None
        if not np.isfinite(row).all():
            c = int(np.flatnonzero(~np.isfinite(row))[0])
            raise FormatError(p, f"line {ln} (frame {f})", f"non-finite value in channel {_channel_label(skel, c)}")
        values[f] = row
    if max_frames is None and lines.k < len(lines.items):
        extra = lines.items[lines.k][0]
        raise FormatError(p, f"line {extra}", f"more frame lines than 'Frames: {n}' says")
    return BVH(skel, dt, values, str(p))


def _channel_label(sk: Skeleton, col: int) -> str:
    for name, chans in zip(sk.names, sk.channels, strict=True):
        if col < len(chans):
            return f"{name}.{chans[col]}"
        col -= len(chans)
    return f"#{col}"


def read_bvh(path: str | os.PathLike[str]) -> BVH:
    """Read a ``.bvh`` file (UTF-8 or Latin-1 text)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise FormatError(p, "", f"cannot read: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return parse_bvh(text, p)


# ------------------------------------------------------------------------------------------ writing
def format_bvh(bvh: BVH, precision: int = 6) -> str:
    """BVH text of ``bvh`` (the inverse of :func:`parse_bvh`, End Sites from ``<parent>_end`` joints)."""
    sk = bvh.skeleton
    children: dict[int, list[int]] = {i: [] for i in range(len(sk.names))}
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[int(p)].append(j)
    out = io.StringIO()
    out.write("HIERARCHY\n")

    def num(x: float) -> str:
        return f"{x:.{precision}f}"

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        if not sk.channels[j] and sk.names[j].endswith("_end") and not children[j]:
            out.write(f"{pad}End Site\n{pad}{{\n{pad}  OFFSET {' '.join(num(v) for v in sk.offsets[j])}\n{pad}}}\n")
            return
        out.write(f"{pad}{'ROOT' if sk.parents[j] < 0 else 'JOINT'} {sk.names[j]}\n{pad}{{\n")
        out.write(f"{pad}  OFFSET {' '.join(num(v) for v in sk.offsets[j])}\n")
        out.write(f"{pad}  CHANNELS {len(sk.channels[j])}{''.join(' ' + c for c in sk.channels[j])}\n")
        for c in children[j]:
            emit(c, depth + 1)
        out.write(f"{pad}}}\n")

    emit(0, 0)
    out.write(f"MOTION\nFrames: {bvh.num_frames}\nFrame Time: {bvh.frame_time:.8f}\n")
    np.savetxt(out, bvh.values, fmt=f"%.{precision}f", delimiter=" ")
    return out.getvalue()


def write_bvh(path: str | os.PathLike[str], bvh: BVH, precision: int = 6) -> None:
    from phygile.core.io import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(format_bvh(bvh, precision), encoding="utf-8")


def euler_from_matrix(rot: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (…, 3) in degrees with ``R = R_a(x) · R_b(y) · R_c(z)`` for ``order`` = 'abc'
    (e.g. 'ZXY'), the inverse of the rotation channels; exact away from gimbal lock."""
    i, j, k = (_AXIS[c] for c in order)
    if len({i, j, k}) != 3:
        raise ValueError(f"Euler order must name three distinct axes, got {order!r}")
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # even permutation of XYZ
    r = np.asarray(rot)
    b = np.arcsin(np.clip(sign * r[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * r[..., j, k], r[..., k, k])
    c = np.arctan2(-sign * r[..., i, j], r[..., i, i])
    return np.degrees(np.stack([a, b, c], axis=-1))
