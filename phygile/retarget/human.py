"""Human motion as retargeting input: named world joint positions (T, J, 3) in metres, z up.

Two readers feed it: BVH files (:mod:`phygile.retarget.bvh`, FK of the hierarchy) and arrays of world joint
positions, e.g. from a video pose estimator:

* ``.npz`` with ``positions`` (T, J, 3), ``joint_names`` (J,) and optionally ``fps``;
* ``.npy`` (T, J, 3) with a sidecar ``<stem>.json`` holding ``{"joint_names": [...], "fps": 30}``.

:func:`to_robot_frame` applies the source's unit scale and up axis (``y`` up is turned to ``z`` up by a
+90° rotation about x: (x, y, z) → (x, −z, y)). Namespaces such as ``mixamorig:`` are stripped from joint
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
from phygile.retarget.bvh import read_bvh

HUMAN_FORMATS = ("bvh", "positions")


@dataclass
class HumanMotion:
    clip_id: str
    fps: float
    names: list[str]
    positions: np.ndarray  # (T, J, 3) m, z up
    source: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    def joint(self, name: str) -> np.ndarray:
        return self.positions[:, self.names.index(name)]


def strip_namespace(name: str) -> str:
    """'mixamorig:LeftArm' → 'LeftArm'."""
    return name.rsplit(":", 1)[-1]


def to_robot_frame(positions: np.ndarray, unit_scale: float, up_axis: str) -> np.ndarray:
    """Positions in metres with z up (module docstring)."""
    p = np.asarray(positions, dtype=np.float64) * unit_scale
    if up_axis == "z":
        return p
    if up_axis == "y":
        return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
    raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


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
        bvh = read_bvh(p)
        pos, _ = bvh.forward_kinematics()
        names = [strip_namespace(n) for n in bvh.skeleton.names]
        rate = fps if fps is not None else bvh.fps
    elif fmt == "positions":
        names, pos, rate = read_positions(p, fps)
    else:
        raise ValueError(f"unknown human motion format {fmt!r} (known: {', '.join(HUMAN_FORMATS)})")
    return HumanMotion(p.stem, float(rate), names, to_robot_frame(pos, unit_scale, up_axis), str(p))
