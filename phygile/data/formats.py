"""Readers for retargeted G1 motion files. Each returns a :class:`MotionClip` or raises :class:`FormatError`.

Formats (see README "Bring your own data"):

* ``mjlab_csv`` — mjlab / BeyondMimic / LAFAN1-on-G1 CSV: no header, 36 columns per frame: root
  position xyz (m), root quaternion **xyzw**, 29 joint angles (rad, Unitree order). The file has
  no fps: it comes from the source entry in params (30 for LAFAN1, often 50/60 elsewhere).
* ``mjlab_npz`` — mjlab motion ``.npz``: ``fps``, ``joint_pos`` (T,29), ``body_pos_w`` (T,nb,3),
  ``body_quat_w`` (T,nb,4) wxyz, optional ``body_names``; the root is the pelvis body (index 0, or
  the index of "pelvis" in ``body_names``). The file must be a zip archive (checked before numpy
  sees it, and never unpickled).
* ``gmr_pkl`` — GMR retargeting pickle: a dict with ``fps``, ``root_pos`` (T,3), ``root_rot``
  (T,4) **xyzw**, ``dof_pos`` (T,29). Pickle runs code, so it is read only through
  :class:`SafeUnpickler`, which admits numpy arrays/dtypes/scalars and plain containers and
  rejects every other global *before* anything is called.

In npz and pkl files a stored ``fps`` must be one positive finite number even where the source's
``fps`` in params overrides it (a stored 0, negative or NaN rate means a broken export).
"""

from __future__ import annotations

import io
import math
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.rotations import xyzw_to_wxyz
from phygile.data.errors import FormatError
from phygile.data.motion import MotionClip
from phygile.robot.g1 import G1, NUM_DOF

CSV_COLUMNS = 7 + NUM_DOF
FORMATS = ("mjlab_csv", "mjlab_npz", "gmr_pkl")
_EXT = {".csv": "mjlab_csv", ".npz": "mjlab_npz", ".pkl": "gmr_pkl", ".pickle": "gmr_pkl"}


def detect_format(path: str | os.PathLike[str]) -> str:
    fmt = _EXT.get(Path(path).suffix.lower())
    if fmt is None:
        raise FormatError(path, "", f"cannot infer the format from the extension (known: {sorted(_EXT)})")
    return fmt


def read_motion(path: str | os.PathLike[str], fmt: str = "auto", fps: float | None = None,
                clip_id: str | None = None) -> MotionClip:
    """Read one motion file. ``fps`` is required for CSV and overrides nothing in npz/pkl unless given."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "", "no such file")
    fmt = detect_format(path) if fmt == "auto" else fmt
    cid = clip_id or path.stem
    if fmt == "mjlab_csv":
        if fps is None:
            raise FormatError(path, "", "CSV motions carry no frame rate: set 'fps' on the source in params")
        return read_mjlab_csv(path, fps, cid)
    if fmt == "mjlab_npz":
        return read_mjlab_npz(path, cid, fps)
    if fmt == "gmr_pkl":
        return read_gmr_pkl(path, cid, fps)
    raise FormatError(path, "", f"unknown format '{fmt}' (known: {', '.join(FORMATS)})")


# --------------------------------------------------------------------------------------- CSV
def read_mjlab_csv(path: Path, fps: float, clip_id: str) -> MotionClip:
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise FormatError(path, f"line {line}", f"not a text CSV (undecodable byte at offset {e.start})") from None
    if "\x00" in text:
        raise FormatError(path, f"line {text[: text.index(chr(0))].count(chr(10)) + 1}", "not a text CSV (NUL byte)")
    rows: list[list[float]] = []
    lines = text.splitlines()
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            if n == len(lines):
                break
            raise FormatError(path, f"line {n}", "empty line inside the data")
        cells = line.split(",")
        if len(cells) != CSV_COLUMNS:
            last = " (truncated last line?)" if n == len(lines) and len(cells) < CSV_COLUMNS else ""
            raise FormatError(path, f"line {n}", f"expected {CSV_COLUMNS} columns, got {len(cells)}{last}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            col = next(i for i, c in enumerate(cells) if not _is_float(c))
            raise FormatError(path, f"line {n}, column {col + 1}", f"not a number: {cells[col]!r}") from None
    if not rows:
        raise FormatError(path, "", "empty file")
    a = np.asarray(rows, dtype=np.float64)
    return MotionClip(clip_id, float(fps), a[:, 0:3], xyzw_to_wxyz(a[:, 3:7]), a[:, 7:], source=str(path))


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_mjlab_csv(path: str | os.PathLike[str], clip: MotionClip) -> None:
    """Write the 36-column mjlab CSV (quaternion xyzw) — the inverse of :func:`read_mjlab_csv`."""
    from phygile.core.io import atomic_path
    from phygile.core.rotations import wxyz_to_xyzw

    a = np.concatenate([clip.root_pos, wxyz_to_xyzw(clip.root_quat), clip.dof_pos], axis=1)
    buf = io.StringIO()
    np.savetxt(buf, a, delimiter=",", fmt="%.9g")
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")


def write_mjlab_npz(path: str | os.PathLike[str], robot: G1, clip: MotionClip) -> None:
    """mjlab motion ``.npz`` (fps, joint_pos/vel, body_pos/quat/lin_vel/ang_vel_w, body_names) of a clip."""
    from phygile.core.io import atomic_path
    from phygile.core.rotations import mat_to_quat
    from phygile.robot.kinematics import forward_kinematics

    kin = forward_kinematics(robot, clip.qpos)
    fps = clip.fps
    body_pos = kin.xpos[:, 1:]
    body_quat = mat_to_quat(kin.xmat[:, 1:])
    lin = np.gradient(body_pos, 1.0 / fps, axis=0) if clip.num_frames > 1 else np.zeros_like(body_pos)
    rel = np.einsum("tbji,tbjk->tbik", kin.xmat[:-1, 1:], kin.xmat[1:, 1:])  # R_t^T R_{t+1}
    ang_local = np.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0],
                          rel[..., 1, 0] - rel[..., 0, 1]], -1) * 0.5 * fps
    ang = np.einsum("tbij,tbj->tbi", kin.xmat[:-1, 1:], ang_local)
    ang = np.concatenate([ang, ang[-1:]], axis=0) if len(ang) else np.zeros_like(body_pos)
    names = np.array([robot.model.body(i).name for i in range(1, robot.model.nbody)])
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, fps=np.array([fps]), joint_pos=clip.dof_pos,
                     joint_vel=np.gradient(clip.dof_pos, 1.0 / fps, axis=0) if clip.num_frames > 1 else 0 * clip.dof_pos,
                     body_pos_w=body_pos, body_quat_w=body_quat, body_lin_vel_w=lin, body_ang_vel_w=ang,
                     body_names=names)


# --------------------------------------------------------------------------------------- NPZ
def _require(d: Any, key: str, path: Path, ndim: int | None = None) -> np.ndarray:
    if key not in d:
        raise FormatError(path, f"key '{key}'", "missing")
    try:
        v = np.asarray(d[key])
    except Exception as e:  # object arrays refused with allow_pickle=False; a corrupt zip member
        raise FormatError(path, f"key '{key}'", f"unreadable: {type(e).__name__}: {e}") from None
    if ndim is not None and v.ndim != ndim:
        raise FormatError(path, f"key '{key}'", f"expected {ndim}-D array, got shape {v.shape}")
    return v


def _fps_of(d: Any, path: Path, override: float | None) -> float:
    """The source's ``fps`` if given, else the file's; a stored ``fps`` is checked either way."""
    if override is None:
        return _stored_fps(d, path)
    if "fps" in d:
        _stored_fps(d, path)  # a broken stored rate rejects the file even where params override it
    return float(override)


def _stored_fps(d: Any, path: Path) -> float:
    v = np.asarray(_require(d, "fps", path)).reshape(-1)
    try:
        rate = float(v[0]) if v.size == 1 else math.nan
    except (TypeError, ValueError):
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(path, "key 'fps'", f"expected one positive number, got {v.tolist()}")
    return rate


def _check_zip(path: Path) -> None:
    """An .npz is a zip archive: anything else is refused before numpy (which would try pickle) opens it."""
    with open(path, "rb") as f:
        head = f.read(4)
    if not head:
        raise FormatError(path, "", "not a valid npz/zip file (empty file)")
    if not (head.startswith(b"PK") and zipfile.is_zipfile(path)):
        raise FormatError(path, "", f"not a valid npz/zip file (starts with {head!r}, a zip starts with b'PK')")


def read_mjlab_npz(path: Path, clip_id: str, fps: float | None = None) -> MotionClip:
    _check_zip(path)
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError
        raise FormatError(path, "", f"not a readable .npz archive ({type(e).__name__}: {e})") from None
    with npz as d:
        joint_pos = _require(d, "joint_pos", path, 2)
        body_pos = _require(d, "body_pos_w", path, 3)
        body_quat = _require(d, "body_quat_w", path, 3)
        root = 0
        if "body_names" in d:
            names = [str(n) for n in _require(d, "body_names", path, 1)]
            if "pelvis" not in names:
                raise FormatError(path, "key 'body_names'", "no 'pelvis' body")
            root = names.index("pelvis")
        rate = _fps_of(d, path, fps)
    if joint_pos.shape[1] != NUM_DOF:
        raise FormatError(path, "key 'joint_pos'", f"expected (T, {NUM_DOF}), got {joint_pos.shape}")
    t = joint_pos.shape[0]
    if body_pos.shape[0] != t or body_quat.shape[0] != t or body_pos.shape[2] != 3 or body_quat.shape[2] != 4:
        raise FormatError(path, "key 'body_pos_w'/'body_quat_w'",
                          f"shapes {body_pos.shape}, {body_quat.shape} do not match (T={t}, nb, 3/4)")
    return MotionClip(clip_id, rate, body_pos[:, root], body_quat[:, root], joint_pos, source=str(path))


# --------------------------------------------------------------------------------------- PKL
class SafeUnpickler(pickle.Unpickler):
    """Unpickler that resolves only numpy array/dtype/scalar reconstructors and plain containers."""

    ALLOWED = frozenset({
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "OrderedDict"),
        ("builtins", "dict"),
        ("builtins", "list"),
        ("builtins", "tuple"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
    })

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in self.ALLOWED:
            return super().find_class(module, name)
        if module == "numpy.dtypes" or (module == "numpy" and name.endswith("DType")):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"forbidden global '{module}.{name}' (only numpy arrays and plain containers)")


def safe_load_pickle(path: Path) -> Any:
    with open(path, "rb") as f:
        try:
            return SafeUnpickler(f).load()
        except pickle.UnpicklingError as e:
            raise FormatError(path, "", f"rejected pickle: {e}") from None
        except Exception as e:  # truncated / garbage
            raise FormatError(path, "", f"not a readable pickle ({type(e).__name__}: {e})") from None


def read_gmr_pkl(path: Path, clip_id: str, fps: float | None = None) -> MotionClip:
    d = safe_load_pickle(path)
    if not isinstance(d, dict):
        raise FormatError(path, "", f"expected a dict at top level, got {type(d).__name__}")
    root_pos = _require(d, "root_pos", path, 2)
    root_rot = _require(d, "root_rot", path, 2)
    dof = _require(d, "dof_pos", path, 2)
    rate = _fps_of(d, path, fps)
    if root_pos.shape[1] != 3 or root_rot.shape[1] != 4 or dof.shape[1] != NUM_DOF:
        raise FormatError(path, "", f"shapes root_pos {root_pos.shape}, root_rot {root_rot.shape}, dof_pos {dof.shape}"
                          f" (want (T,3), (T,4) xyzw, (T,{NUM_DOF}))")
    if not (root_pos.shape[0] == root_rot.shape[0] == dof.shape[0]):
        raise FormatError(path, "", "root_pos, root_rot and dof_pos have different frame counts")
    return MotionClip(clip_id, rate, root_pos.astype(np.float64), xyzw_to_wxyz(root_rot.astype(np.float64)),
                      dof.astype(np.float64), source=str(path))
