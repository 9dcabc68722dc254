"""Ingest: real-format motion files (+ captions) → validated, resampled ``motions.parquet`` + a report.

Per clip, in order (issue #2): read (format per source or by extension) → finite check → quaternion
norm check (renormalize within tolerance, else reject) → joint limits (+ margin: clamp or reject) →
root height sanity → resample to the target fps (lerp positions/joints, slerp the root quaternion)
→ minimum length → captions attached; spans other than the whole clip become sub-clips
``<clip_id>#<k>``. Every reject names the file and the frame/line/key; good clips still land.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from phygile.core.params import check_keys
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
        return cls(str(p["path"]), fmt, p.get("fps"), p.get("captions"))


@dataclass
class IngestConfig:
    sources: list[Source] = field(default_factory=list)
    fps: float = 30.0
    quat_norm_tol: float = 0.05
    joint_limit_margin: float = 0.05
    joint_limit_policy: str = "clamp"  # or "reject"
    min_seconds: float = 1.0
    root_height_range: tuple[float, float] = (0.05, 2.5)

    @classmethod
    def from_params(cls, p: dict[str, Any], fps: float) -> IngestConfig:
        p = dict(p)
        sources = [Source.from_params(s) for s in p.pop("sources", [])]
        check_keys(cls, p, "ingest")
        if p.get("joint_limit_policy", "clamp") not in ("clamp", "reject"):
            raise KeyError("params ingest.joint_limit_policy must be 'clamp' or 'reject'")
        if "root_height_range" in p:
            p["root_height_range"] = tuple(p["root_height_range"])
        return cls(sources=sources, fps=float(fps), **p)


@dataclass
class IngestResult:
    clips: list[MotionClip]
    report: dict[str, Any]


# ----------------------------------------------------------------------------------- checks
def validate(clip: MotionClip, robot: G1, cfg: IngestConfig, warnings: list[dict[str, str]]) -> MotionClip:
    """Check and repair one clip in place of its source rate; raises FormatError naming the frame."""
    src = clip.source or clip.clip_id
    for name, a in (("root_pos", clip.root_pos), ("root_quat", clip.root_quat), ("dof_pos", clip.dof_pos)):
        bad = ~np.isfinite(a)
        if bad.any():
            f, c = np.argwhere(bad)[0]
            raise FormatError(src, f"frame {f}", f"non-finite {name}[{c}] = {a[f, c]}")
    norm = np.linalg.norm(clip.root_quat, axis=1)
    off = np.abs(norm - 1.0) > cfg.quat_norm_tol
    if off.any():
        f = int(np.argmax(off))
        raise FormatError(src, f"frame {f}", f"root quaternion norm {norm[f]:.4f} outside 1 ± {cfg.quat_norm_tol}")
    quat = clip.root_quat / norm[:, None]
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    m = cfg.joint_limit_margin
    beyond = (clip.dof_pos < lo - m) | (clip.dof_pos > hi + m)
    if beyond.any():
        f, j = np.argwhere(beyond)[0]
        msg = (f"{JOINT_NAMES[j]} = {clip.dof_pos[f, j]:.4f} rad outside [{lo[j]:.4f}, {hi[j]:.4f}] "
               f"+ margin {m} ({int(beyond.any(axis=1).sum())} frames)")
        if cfg.joint_limit_policy == "reject":
            raise FormatError(src, f"frame {f}", msg)
        warnings.append({"file": src, "where": f"frame {f}", "reason": "clamped: " + msg})
    dof = np.clip(clip.dof_pos, lo, hi)
    z = clip.root_pos[:, 2]
    zlo, zhi = cfg.root_height_range
    bad_z = (z < zlo) | (z > zhi)
    if bad_z.any():
        f = int(np.argmax(bad_z))
        raise FormatError(src, f"frame {f}", f"root height {z[f]:.3f} m outside [{zlo}, {zhi}] (units or up-axis?)")
    return MotionClip(clip.clip_id, clip.fps, clip.root_pos, quat, dof, clip.source, clip.captions)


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


# ----------------------------------------------------------------------------------- driver
def expand_source(src: Source) -> list[Path]:
    p = Path(src.path)
    if p.is_dir():
        return sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith("."))
    return sorted(Path(f) for f in glob.glob(src.path, recursive=True) if os.path.isfile(f))


def ingest(cfg: IngestConfig, robot: G1, progress: bool = True) -> IngestResult:
    """Run ingest over all sources. Raises :class:`IngestError` only when no clip survives."""
    clips: list[MotionClip] = []
    rejected: list[dict[str, str]] = []
    warnings: list[dict[str, str]] = []
    seen: dict[str, str] = {}
    per_source: list[dict[str, Any]] = []
    for src in cfg.sources:
        files = expand_source(src)
        caps: CaptionIndex = read_captions(src.captions)
        warnings.extend(caps.warnings)
        n_ok = 0
        if not files:
            rejected.append({"file": src.path, "where": "", "reason": "no files match this source (missing or empty)"})
        for f in tqdm(files, desc=f"ingest {src.path}", disable=not progress, leave=False):
            try:
                clip = read_motion(f, src.format, src.fps)
                if clip.clip_id in seen:
                    raise FormatError(f, "", f"duplicate clip id '{clip.clip_id}' (also {seen[clip.clip_id]})")
                clip = validate(clip, robot, cfg, warnings)
                clip = resample(clip, cfg.fps)
                if clip.duration < cfg.min_seconds:
                    raise FormatError(f, "", f"too short: {clip.duration:.2f} s < min_seconds {cfg.min_seconds}")
            except FormatError as e:
                rejected.append(e.as_record())
                continue
            except Exception as e:  # a reader bug or an unforeseen input must not sink the other files
                rejected.append({"file": str(f), "where": "", "reason": f"unexpected {type(e).__name__}: {e}"})
                continue
            seen[clip.clip_id] = str(f)
            clip.captions = caps.get(clip.clip_id)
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
