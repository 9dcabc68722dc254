"""Ingest: real-format motion files (+ captions) → validated, resampled ``motions.parquet`` + a report.

Per clip, in order (issues #2, #14): read (format per source or by extension) → not empty → finite
check → root |x|, |y| bound → quaternion norm check (renormalize within tolerance, else reject) →
joint limits (within ``joint_limit_margin``: clamped silently; up to ``joint_limit_clamp_max`` past
the limit: clamp and warn, or reject, per ``joint_limit_policy``; further: reject under both
policies) → root height sanity → root and joint speed bounds between consecutive source frames →
resample to the target fps (lerp positions/joints, slerp the root quaternion) → minimum length →
captions attached (a span must end within the clip); spans other than the whole clip become
sub-clips ``<clip_id>#<k>``. Every reject names the file and the frame/line/key; good clips still land.

Sources are expanded without following directory links into loops: a ``**`` glob visits each real
directory once. Entries that are not regular files (FIFOs, sockets, devices, broken or looping links,
unreadable or already-visited directories, subdirectories of a directory source) are listed under
``rejected`` with the reason; hidden names (``.*``) are ignored, as ``glob`` does.
"""

from __future__ import annotations

import errno
import fnmatch
import math
import os
import re
import stat
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.params import ParamsError, bounded
from phygile.core.params import validate as validate_params
from phygile.core.progress import progress as progress_bar
from phygile.core.rotations import quat_slerp
from phygile.data.captions import CaptionIndex, read_captions
from phygile.data.errors import FormatError
from phygile.data.formats import FORMATS, read_motion
from phygile.data.motion import Caption, MotionClip
from phygile.robot.g1 import G1, JOINT_NAMES


class IngestError(RuntimeError):
    """No clip survived ingest (the stage fails with this message)."""


@dataclass
class Source:
    path: str
    format: str = "auto"
    fps: float | None = None
    captions: str | None = None

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> Source:
        unknown = set(p) - {"path", "format", "fps", "captions"}
        if unknown or "path" not in p:
            raise KeyError(f"ingest.sources entry {p}: needs 'path', may have format/fps/captions (unknown: {unknown})")
        fmt = p.get("format", "auto")
        if fmt != "auto" and fmt not in FORMATS:
            raise KeyError(f"ingest.sources entry {p}: format must be auto or one of {FORMATS}")
        fps = p.get("fps")
        if fps is not None and not (isinstance(fps, int | float) and not isinstance(fps, bool)
                                    and math.isfinite(fps) and fps > 0):
            raise ParamsError(f"params ingest.sources entry {p}: fps must be a positive number, got {fps!r}")
        return cls(str(p["path"]), fmt, fps, p.get("captions"))


@dataclass
class IngestConfig:
    sources: list[Source] = field(default_factory=list)
    fps: float = 30.0
    quat_norm_tol: float = 0.05
    joint_limit_margin: float = 0.05
    joint_limit_policy: str = "clamp"  # or "reject"
    min_seconds: float = 1.0
    root_height_range: tuple[float, float] = (0.05, 2.5)
    #: rad past a joint limit that ``clamp`` still absorbs; further rejects the clip under both policies
    joint_limit_clamp_max: float = bounded(0.5, ge=0.0)
    #: m, bound on the root's |x| and |y| (a corrupt coordinate, or centimetres / millimetres)
    max_root_xy: float = bounded(1000.0, gt=0.0)
    #: m/s, root speed between two consecutive source frames (a teleport, or a wrong source fps)
    max_root_speed: float = bounded(20.0, gt=0.0)
    #: rad/s, any joint's speed between two consecutive source frames
    max_joint_speed: float = bounded(200.0, gt=0.0)

    @classmethod
    def from_params(cls, p: dict[str, Any], fps: float) -> IngestConfig:
        p = dict(p)
        sources = [Source.from_params(s) for s in p.pop("sources", [])]
        validate_params(cls, p, "ingest")
        if p.get("joint_limit_policy", "clamp") not in ("clamp", "reject"):
            raise KeyError("params ingest.joint_limit_policy must be 'clamp' or 'reject'")
        if "root_height_range" in p:
            p["root_height_range"] = tuple(p["root_height_range"])
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or fps <= 0:
            raise ParamsError(f"params features.fps: the common frame rate must be a positive number, got {fps!r}")
        cfg = cls(sources=sources, fps=float(fps), **p)
        if cfg.joint_limit_clamp_max < cfg.joint_limit_margin:
            raise ParamsError(f"params ingest.joint_limit_clamp_max: must be >= joint_limit_margin "
                              f"({cfg.joint_limit_margin}), got {cfg.joint_limit_clamp_max}")
        return cfg


@dataclass
class IngestResult:
    clips: list[MotionClip]
    report: dict[str, Any]


# ----------------------------------------------------------------------------------- checks
def validate(clip: MotionClip, robot: G1, cfg: IngestConfig, warnings: list[dict[str, str]]) -> MotionClip:
    """Check and repair one clip in place of its source rate; raises FormatError naming the frame."""
    src = clip.source or clip.clip_id
    if clip.num_frames == 0:
        raise FormatError(src, "", "empty: 0 frames")
    _check_finite(clip, src)
    _check_root_xy(clip, src, cfg.max_root_xy)
    quat = _unit_quats(clip, src, cfg.quat_norm_tol)
    dof = _limit_joints(clip, robot, cfg, src, warnings)
    _check_root_height(clip, src, cfg.root_height_range)
    _check_speeds(clip, src, cfg.max_root_speed, cfg.max_joint_speed)
    return MotionClip(clip.clip_id, clip.fps, clip.root_pos, quat, dof, clip.source, clip.captions)


def _check_finite(clip: MotionClip, src: str) -> None:
    for name, a in (("root_pos", clip.root_pos), ("root_quat", clip.root_quat), ("dof_pos", clip.dof_pos)):
        bad = ~np.isfinite(a)
        if bad.any():
            f, c = np.argwhere(bad)[0]
            raise FormatError(src, f"frame {f}", f"non-finite {name}[{c}] = {a[f, c]}")


def _check_root_xy(clip: MotionClip, src: str, bound: float) -> None:
    far = np.abs(clip.root_pos[:, :2]) > bound
    if far.any():
        f, c = np.argwhere(far)[0]
        raise FormatError(src, f"frame {f}", f"root position {'xy'[c]} = {clip.root_pos[f, c]:.6g} m beyond "
                          f"±{bound:g} m (max_root_xy; a corrupt value, or not metres?)")


def _unit_quats(clip: MotionClip, src: str, tol: float) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(clip.root_quat, axis=1)
    off = ~(np.abs(norm - 1.0) <= tol)
    if off.any():
        f = int(np.argmax(off))
        raise FormatError(src, f"frame {f}", f"root quaternion norm {norm[f]:.4f} outside 1 ± {tol}")
    return clip.root_quat / norm[:, None]


def _limit_joints(clip: MotionClip, robot: G1, cfg: IngestConfig, src: str,
                  warnings: list[dict[str, str]]) -> np.ndarray:
    """Joint angles clipped to the limits; beyond the margin: warn or reject; beyond the clamp bound: reject."""
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    excess = np.maximum(lo - clip.dof_pos, clip.dof_pos - hi)  # rad past the nearer limit (< 0 inside)
    far = excess > cfg.joint_limit_clamp_max
    if far.any():
        f, j = np.argwhere(far)[0]
        raise FormatError(src, f"frame {f}", f"{JOINT_NAMES[j]} = {clip.dof_pos[f, j]:.6g} rad is {excess[f, j]:.4g} "
                          f"rad outside [{lo[j]:.4f}, {hi[j]:.4f}] (more than joint_limit_clamp_max "
                          f"{cfg.joint_limit_clamp_max} rad: not clamped)")
    m = cfg.joint_limit_margin
    beyond = (clip.dof_pos < lo - m) | (clip.dof_pos > hi + m)
    if beyond.any():
        f, j = np.argwhere(beyond)[0]
        msg = (f"{JOINT_NAMES[j]} = {clip.dof_pos[f, j]:.4f} rad outside [{lo[j]:.4f}, {hi[j]:.4f}] "
               f"+ margin {m} ({int(beyond.any(axis=1).sum())} frames)")
        if cfg.joint_limit_policy == "reject":
            raise FormatError(src, f"frame {f}", msg)
        warnings.append({"file": src, "where": f"frame {f}", "reason": "clamped: " + msg})
    return np.clip(clip.dof_pos, lo, hi)


def _check_root_height(clip: MotionClip, src: str, height_range: tuple[float, float]) -> None:
    z = clip.root_pos[:, 2]
    zlo, zhi = height_range
    bad_z = (z < zlo) | (z > zhi)
    if bad_z.any():
        f = int(np.argmax(bad_z))
        raise FormatError(src, f"frame {f}", f"root height {z[f]:.3f} m outside [{zlo}, {zhi}] (units or up-axis?)")


def _check_speeds(clip: MotionClip, src: str, max_root: float, max_joint: float) -> None:
    """Finite-difference speeds between consecutive source frames; the first frame past a bound rejects."""
    v = np.linalg.norm(np.diff(clip.root_pos, axis=0), axis=1) * clip.fps
    fast = v > max_root
    if fast.any():
        f = int(np.argmax(fast))
        raise FormatError(src, f"frame {f + 1}", f"root moves at {v[f]:.4g} m/s from frame {f} to {f + 1} "
                          f"(> max_root_speed {max_root:g} m/s: a jump in the data, or the wrong source fps?)")
    w = np.abs(np.diff(clip.dof_pos, axis=0)) * clip.fps
    fast = w > max_joint
    if fast.any():
        f, j = np.argwhere(fast)[0]
        raise FormatError(src, f"frame {f + 1}", f"{JOINT_NAMES[j]} moves at {w[f, j]:.4g} rad/s from frame {f} to "
                          f"{f + 1} (> max_joint_speed {max_joint:g} rad/s)")


def fit_captions(captions: list[tuple[Caption, tuple[str, str]]], duration: float, fps: float, clip_file: str,
                 warnings: list[dict[str, str]]) -> list[Caption]:
    """Keep whole-clip captions and spans with ``0 <= start < end <= duration`` (+ half a source frame).

    ``captions`` pairs each caption with its ``(file, where)``; a dropped one is warned with them.
    """
    keep: list[Caption] = []
    for cap, (file, where) in captions:
        why = None if cap.whole_clip else _span_problem(cap.start, cap.end, duration + 0.5 / fps)
        if why is None:
            keep.append(cap)
            continue
        warnings.append({"file": file or clip_file, "where": where,
                         "reason": f"caption span {cap.start:g}-{cap.end:g} s {why} (clip {clip_file}, "
                                   f"{duration:.2f} s); caption dropped"})
    return keep


def _span_problem(start: float, end: float, limit: float) -> str | None:
    if not (math.isfinite(start) and math.isfinite(end)):
        return "is not finite"
    if not 0.0 <= start < end:
        return "is not 0 <= start < end"
    if end > limit:
        return "ends after the clip"
    return None


def resample(clip: MotionClip, fps: float) -> MotionClip:
    """Resample to ``fps`` on the grid t_k = k/fps within the clip's duration (lerp / slerp)."""
    if abs(clip.fps - fps) < 1e-9:
        return clip
    n_out = int(np.floor(clip.duration * fps + 1e-9)) + 1
    t = np.arange(n_out) / fps * clip.fps  # fractional source frame
    i0 = np.clip(np.floor(t).astype(int), 0, clip.num_frames - 1)
    i1 = np.minimum(i0 + 1, clip.num_frames - 1)
    w = (t - i0)[:, None]
    lerp = lambda a: a[i0] * (1 - w) + a[i1] * w  # noqa: E731
    quat = quat_slerp(clip.root_quat[i0], clip.root_quat[i1], w[:, 0])
    return MotionClip(clip.clip_id, fps, lerp(clip.root_pos), quat, lerp(clip.dof_pos), clip.source, clip.captions)


def split_captions(clip: MotionClip, warnings: list[dict[str, str]]) -> list[MotionClip]:
    """Whole-clip captions stay on the clip; each other span becomes a sub-clip ``<id>#<k>``."""
    whole = [c for c in clip.captions if c.whole_clip]
    out = [MotionClip(clip.clip_id, clip.fps, clip.root_pos, clip.root_quat, clip.dof_pos, clip.source, whole)]
    spans: dict[tuple[int, int], list[Caption]] = {}
    for c in clip.captions:
        if c.whole_clip:
            continue
        a, b = round(c.start * clip.fps), min(round(c.end * clip.fps), clip.num_frames - 1)
        if a >= clip.num_frames - 1 or b - a < 1:
            warnings.append({"file": clip.source, "where": f"caption span {c.start}-{c.end} s",
                             "reason": f"outside the clip ({clip.duration:.2f} s) or empty; caption dropped"})
            continue
        spans.setdefault((a, b), []).append(Caption(c.text, 0.0, 0.0))
    for k, ((a, b), caps) in enumerate(sorted(spans.items())):
        out.append(clip.slice_frames(a, b + 1, f"{clip.clip_id}#{k}", caps))
    return out


# ----------------------------------------------------------------------------------- sources
_MAGIC = re.compile(r"[*?\[]")
_SPECIAL = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
            (stat.S_ISBLK, "a block device"))


def expand_source(src: Source) -> tuple[list[Path], list[dict[str, str]]]:
    """The regular files of a source (sorted), and every entry skipped on the way with its reason.

    A directory is listed (not recursively); anything else is a glob (``**`` = any depth), walked
    without visiting a real directory twice, so a symlink loop cannot hang ingest.
    """
    skipped: list[dict[str, str]] = []
    if Path(src.path).is_dir():
        files = list(_list_dir(src.path, skipped))
    else:
        files = list(_glob(src.path, skipped))
    return sorted(Path(f) for f in files), skipped


def _skip(skipped: list[dict[str, str]], path: str, reason: str) -> None:
    skipped.append({"file": path, "where": "", "reason": f"skipped: {reason}"})


def _kind(path: str) -> tuple[str, str]:
    """``("file" | "dir" | "skip", reason)`` of one entry; file links are followed, their targets judged."""
    try:
        st = os.stat(path)
    except OSError as e:
        if os.path.islink(path):
            return "skip", "symlink loop" if e.errno == errno.ELOOP else "broken symlink (its target does not exist)"
        return "skip", f"cannot stat ({e.strerror or e})"
    if stat.S_ISREG(st.st_mode):
        return "file", ""
    if stat.S_ISDIR(st.st_mode):
        return "dir", ""
    kind = next((name for test, name in _SPECIAL if test(st.st_mode)), "not a regular file")
    return "skip", f"{kind}, not a regular file"


def _names(dirpath: str, skipped: list[dict[str, str]], hidden: bool = False) -> list[str]:
    """Sorted entry names of a directory, hidden ones only if asked (an unreadable one is reported, yields none)."""
    try:
        with os.scandir(dirpath or os.curdir) as it:
            return sorted(e.name for e in it if hidden or not e.name.startswith("."))
    except (FileNotFoundError, NotADirectoryError):  # a missing source: reported once as "no files match"
        return []
    except OSError as e:
        _skip(skipped, dirpath or os.curdir, f"cannot list the directory ({e.strerror or e})")
        return []


def _list_dir(dirpath: str, skipped: list[dict[str, str]]) -> Iterator[str]:
    for name in _names(dirpath, skipped):
        path = os.path.join(dirpath, name)
        kind, why = _kind(path)
        if kind == "file":
            yield path
        elif kind == "dir":
            _skip(skipped, path, "a directory (directory sources are not searched recursively: use a glob like "
                                 "'dir/**/*.csv')")
        else:
            _skip(skipped, path, why)


def _glob(pattern: str, skipped: list[dict[str, str]]) -> Iterator[str]:
    """Files matching ``pattern`` (glob syntax, ``**`` recursive, hidden names not matched by wildcards)."""
    parts = Path(pattern).parts
    first = next((i for i, p in enumerate(parts) if _MAGIC.search(p)), None)
    if first is None:  # a plain path
        if os.path.lexists(pattern):
            kind, why = _kind(pattern)
            if kind == "file":
                yield pattern
            elif kind == "skip":
                _skip(skipped, pattern, why)
        return
    base = os.path.join(*parts[:first]) if first else ""
    yield from _match(base, parts[first:], skipped, set())


def _match(dirpath: str, parts: tuple[str, ...], skipped: list[dict[str, str]],
           visited: set[tuple[int, int]]) -> Iterator[str]:
    part, rest = parts[0], parts[1:]
    if part == "**":
        yield from _recurse(dirpath, rest or ("*",), skipped, visited)
        return
    if _MAGIC.search(part):
        names = [n for n in _names(dirpath, skipped, hidden=part.startswith(".")) if fnmatch.fnmatch(n, part)]
    else:
        names = [part] if os.path.lexists(os.path.join(dirpath, part)) else []
    for name in names:
        path = os.path.join(dirpath, name)
        kind, why = _kind(path)
        if kind == "skip":
            _skip(skipped, path, why)
        elif kind == "file" and not rest:
            yield path
        elif kind == "dir" and rest:
            yield from _match(path, rest, skipped, visited)


def _recurse(dirpath: str, rest: tuple[str, ...], skipped: list[dict[str, str]],
             visited: set[tuple[int, int]]) -> Iterator[str]:
    """``**``: ``rest`` matched in ``dirpath`` and in every directory below it, each real directory once."""
    try:
        st = os.stat(dirpath or os.curdir)
    except OSError:  # a missing base folder: nothing matches
        return
    if (st.st_dev, st.st_ino) in visited:
        _skip(skipped, dirpath, "directory already searched (a symlink loop, or a second link to the same folder)")
        return
    visited.add((st.st_dev, st.st_ino))
    yield from _match(dirpath, rest, skipped, visited)
    for name in _names(dirpath, skipped):
        path = os.path.join(dirpath, name)
        if os.path.isdir(path):  # the loop guard above stops a link back up the tree
            yield from _recurse(path, rest, skipped, visited)


# ----------------------------------------------------------------------------------- driver
def load_clip(f: Path, src: Source, cfg: IngestConfig, robot: G1, seen: dict[str, str],
              warnings: list[dict[str, str]]) -> tuple[MotionClip, float, float]:
    """Read, validate and resample one file: (clip at ``cfg.fps``, source duration s, source fps).

    Raises :class:`FormatError` naming the file and the place.
    """
    try:
        str(f).encode("utf-8")
    except UnicodeEncodeError:
        raise FormatError(f, "", "file name is not UTF-8 (rename the file)") from None
    clip = read_motion(f, src.format, src.fps)
    if clip.clip_id in seen:
        raise FormatError(f, "", f"duplicate clip id '{clip.clip_id}' (also {seen[clip.clip_id]})")
    clip = validate(clip, robot, cfg, warnings)
    duration, fps = clip.duration, clip.fps
    clip = resample(clip, cfg.fps)
    if clip.duration < cfg.min_seconds:
        raise FormatError(f, "", f"too short: {clip.duration:.2f} s < min_seconds {cfg.min_seconds}")
    return clip, duration, fps


def _open_source(src: Source, rejected: list[dict[str, str]],
                 warnings: list[dict[str, str]]) -> tuple[list[Path], CaptionIndex]:
    """A source's files and captions; what was skipped goes to ``rejected``, caption problems to ``warnings``."""
    try:
        files, skipped = expand_source(src)
    except Exception as e:  # e.g. a tree too deep to walk: this source is lost, the others are not
        files, skipped = [], [{"file": src.path, "where": "", "reason": f"cannot list: {type(e).__name__}: {e}"}]
    rejected.extend(skipped)
    try:
        caps = read_captions(src.captions)
    except Exception as e:  # the readers report bad lines themselves; this is a last resort
        caps = CaptionIndex(warnings=[{"file": str(src.captions), "where": "",
                                       "reason": f"captions unreadable: {type(e).__name__}: {e}"}])
    warnings.extend(caps.warnings)
    return files, caps


def ingest(cfg: IngestConfig, robot: G1, progress: bool = True) -> IngestResult:
    """Run ingest over all sources. Raises :class:`IngestError` only when no clip survives."""
    clips: list[MotionClip] = []
    rejected: list[dict[str, str]] = []
    warnings: list[dict[str, str]] = []
    seen: dict[str, str] = {}
    per_source: list[dict[str, Any]] = []
    for src in cfg.sources:
        files, caps = _open_source(src, rejected, warnings)
        n_ok = 0
        if not files:
            rejected.append({"file": src.path, "where": "", "reason": "no files match this source (missing or empty)"})
        for f in progress_bar(files, desc=f"ingest {src.path}", unit="file", disable=not progress):
            try:
                clip, duration, fps = load_clip(f, src, cfg, robot, seen, warnings)
            except FormatError as e:
                rejected.append(e.as_record())
                continue
            except Exception as e:  # a reader bug or an unforeseen input must not sink the other files
                rejected.append({"file": str(f), "where": "", "reason": f"unexpected {type(e).__name__}: {e}"})
                continue
            seen[clip.clip_id] = str(f)
            clip.captions = fit_captions(caps.get_with_origin(clip.clip_id), duration, fps, str(f), warnings)
            if not clip.captions:
                warnings.append({"file": str(f), "where": "", "reason": "no captions"})
            clips.extend(c for c in split_captions(clip, warnings)
                         if c.clip_id == clip.clip_id or c.duration >= cfg.min_seconds)
            n_ok += 1
        per_source.append({"path": src.path, "files": len(files), "accepted": n_ok})
    report = {
        "accepted_files": sum(s["accepted"] for s in per_source),
        "clips": len(clips),
        "subclips": sum("#" in c.clip_id for c in clips),
        "total_seconds": round(sum(c.duration for c in clips), 3),
        "fps": cfg.fps,
        "rejected": rejected,
        "warnings": warnings,
        "sources": per_source,
    }
    if not clips:
        detail = "; ".join(f"{r['file']}: {r['where']} {r['reason']}" for r in rejected[:5])
        raise IngestError(f"ingest: no clip survived ({len(rejected)} rejected). First problems: {detail}")
    return IngestResult(clips, report)
