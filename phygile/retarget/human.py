"""Human motion as retargeting input: named world joint positions (T, J, 3) in metres, z up, and — from a
BVH file — each joint's world rotation (T, J, 3, 3) with the skeleton's rest pose (every channel zero).

Two readers feed it: BVH files (:mod:`phygile.retarget.bvh`, FK of the hierarchy) and arrays of world joint
positions, e.g. from a video pose estimator (positions only: no rotations, no rest pose):

* ``.npz`` with ``positions`` (T, J, 3), ``joint_names`` (J,) and optionally ``fps``;
* ``.npy`` (T, J, 3) with a sidecar ``<stem>.json`` holding ``{"joint_names": [...], "fps": 30}``.

:func:`to_robot_frame` applies the source's unit scale and up axis (``y`` up is turned to ``z`` up by a
+90° rotation about x: (x, y, z) → (x, −z, y)); :func:`rotations_to_robot_frame` turns the world rotations
with it (a joint's own axes stay the file's: only the world side of each rotation changes). Namespaces such as ``mixamorig:`` are stripped from joint
names so one joint map serves several exports.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phygile.data.errors import FormatError
from phygile.retarget.bvh import BVH, read_bvh

HUMAN_FORMATS = ("bvh", "positions")


@dataclass
class HumanMotion:
    clip_id: str
    fps: float
    names: list[str]
    positions: np.ndarray  # (T, J, 3) m, z up
    source: str = ""
    rotations: np.ndarray | None = None  # (T, J, 3, 3) joint axes -> world (z up); BVH only
    rest_positions: np.ndarray | None = None  # (J, 3) m, z up: the skeleton with every channel zero; BVH only
    rest_rotations: np.ndarray | None = None  # (J, 3, 3) the same pose's world rotations; BVH only

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    def joint(self, name: str) -> np.ndarray:
        return self.positions[:, self.names.index(name)]

    @property
    def has_rotations(self) -> bool:
        return self.rotations is not None and self.rest_positions is not None and self.rest_rotations is not None


def strip_namespace(name: str) -> str:
    """'mixamorig:LeftArm' → 'LeftArm'."""
    return name.rsplit(":", 1)[-1]


#: file axes -> z-up axes, per up axis: y up is +90° about x, (x, y, z) -> (x, -z, y)
UP_AXES = {"z": np.eye(3), "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])}


def _up(up_axis: str) -> np.ndarray:
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")
    return UP_AXES[up_axis]


def to_robot_frame(positions: np.ndarray, unit_scale: float, up_axis: str) -> np.ndarray:
    """Positions in metres with z up (module docstring)."""
    _up(up_axis)
    p = np.asarray(positions, dtype=np.float64) * unit_scale
    return p if up_axis == "z" else np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def rotations_to_robot_frame(rotations: np.ndarray, up_axis: str) -> np.ndarray:
    """World rotations (…, 3, 3) of joints in file axes → z-up world axes (the joint's own axes unchanged)."""
    return _up(up_axis) @ np.asarray(rotations, dtype=np.float64)


def _names(path: Path, raw: list, where: str, j: int) -> list[str]:
    names = [strip_namespace(str(n)) for n in raw]
    if len(names) != j:
        raise FormatError(path, where, f"{len(names)} joint names for {j} joints")
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FormatError(path, where, f"joint name {dup!r} appears twice")
    return names


def _check_positions(path: Path, pos: np.ndarray) -> np.ndarray:
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 2:
        raise FormatError(path, "key 'positions'", f"expected (T >= 2, J, 3), got {pos.shape}")
    bad = ~np.isfinite(pos).all(axis=(1, 2))
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise FormatError(path, f"frame {f}", "non-finite joint position")
    return pos.astype(np.float64)


def read_positions(path: str | os.PathLike[str], fps: float | None = None) -> tuple[list[str], np.ndarray, float]:
    """(joint names, positions (T, J, 3) in file units, fps) of a positions file (module docstring)."""
    p = Path(path)
    rate: float | None = None
    if p.suffix == ".npz":
        if not zipfile.is_zipfile(p):
            raise FormatError(p, "", "not a valid npz/zip file")
        with np.load(p, allow_pickle=False) as d:
            for key in ("positions", "joint_names"):
                if key not in d:
                    raise FormatError(p, f"key '{key}'", "missing")
            pos = _check_positions(p, np.asarray(d["positions"], dtype=np.float64))
            names = _names(p, list(d["joint_names"]), "key 'joint_names'", pos.shape[1])
            if "fps" in d:
                rate = float(np.asarray(d["fps"]).reshape(-1)[0])
    elif p.suffix == ".npy":
        side = p.with_suffix(".json")
        if not side.exists():
            raise FormatError(p, "", f"a .npy positions file needs its joint names in {side.name}")
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise FormatError(side, "", f"not readable JSON: {e}") from None
        if not isinstance(meta, dict) or not isinstance(meta.get("joint_names"), list):
            raise FormatError(side, "key 'joint_names'", "missing or not a list")
        try:
            arr = np.load(p, allow_pickle=False)
        except ValueError as e:
            raise FormatError(p, "", f"not a plain numeric .npy array: {e}") from None
        pos = _check_positions(p, np.asarray(arr, dtype=np.float64))
        names = _names(side, meta["joint_names"], "key 'joint_names'", pos.shape[1])
        rate = meta.get("fps")
    else:
        raise FormatError(p, "", f"unknown positions file type {p.suffix!r} (want .npz or .npy)")
    rate = fps if fps is not None else rate
    if rate is None or not (isinstance(rate, int | float) and np.isfinite(rate) and rate > 0):
        raise FormatError(p, "key 'fps'", f"needs a positive frame rate (in the file or the source's fps), got {rate!r}")
    return names, pos, float(rate)


def read_human(path: str | os.PathLike[str], fmt: str = "auto", fps: float | None = None,
               unit_scale: float = 1.0, up_axis: str = "z") -> HumanMotion:
    """Read a BVH or positions file into a :class:`HumanMotion` (metres, z up)."""
    p = Path(path)
    if fmt == "auto":
        fmt = "bvh" if p.suffix.lower() == ".bvh" else "positions"
    if fmt == "bvh":
        return bvh_to_human(read_bvh(p), p.stem, str(p), fps, unit_scale, up_axis)
    if fmt == "positions":
        names, pos, rate = read_positions(p, fps)
        return HumanMotion(p.stem, float(rate), names, to_robot_frame(pos, unit_scale, up_axis), str(p))
    raise ValueError(f"unknown human motion format {fmt!r} (known: {', '.join(HUMAN_FORMATS)})")


def bvh_to_human(bvh: BVH, clip_id: str, source: str = "", fps: float | None = None, unit_scale: float = 1.0,
                 up_axis: str = "z") -> HumanMotion:
    """A parsed BVH as :class:`HumanMotion`: FK positions and rotations of every frame, and the rest pose."""
    pos, rot = bvh.forward_kinematics()
    rest_pos, rest_rot = bvh.rest_pose()
    return HumanMotion(clip_id, float(fps if fps is not None else bvh.fps), [strip_namespace(n) for n in bvh.skeleton.names],
                       to_robot_frame(pos, unit_scale, up_axis), source,
                       rotations=rotations_to_robot_frame(rot, up_axis),
                       rest_positions=to_robot_frame(rest_pos, unit_scale, up_axis),
                       rest_rotations=rotations_to_robot_frame(rest_rot, up_axis))
