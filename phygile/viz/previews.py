"""Stage ``previews``: contact sheets (PNG strips of a few lit frames per clip) of generated and tracked motion,
so a reader sees the motion in ``metrics/`` without opening a video (docs/previews.md).

* generated: the fixed ``prompts`` through the ``ours`` generator (DDIM ``steps``, guidance, ``seed``), each clip
  ``seconds`` long, drawn alone;
* tracked: the first ``tracked_clips`` clips of the ``policy``'s rollout file of ``eval_tracking`` (the MCAP), the
  executed robot with the reference as a ghost, each frame captioned with its time and live MPJPE.

Each sheet is ``frames`` frames spread evenly over the clip. The same inputs give the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.io import read_json, write_text
from phygile.core.params import bounded, from_params
from phygile.robot.g1 import G1
from phygile.robot.render import MotionRenderer, RenderConfig
from phygile.viz.rollout import read_tracked_rollouts, slug
from phygile.viz.sheet import contact_sheet, frame_indices, save_png

#: render keys of ``params.yaml: previews`` (the rest of :class:`RenderConfig` keeps its defaults)
RENDER_KEYS = ("width", "height", "azimuth", "elevation", "distance", "shadows", "contacts", "trail_s", "mesh_cell")


@dataclass
class PreviewsConfig:
    """``params.yaml: previews``."""

    prompts: list[str] = field(default_factory=lambda: ["a person walks forward"])
    seconds: float = bounded(3.0, gt=0, le=20)
    guidance: float = bounded(2.5, ge=0)
    steps: int = bounded(20, ge=1)
    seed: int = 0
    threads: int = bounded(2, ge=1)
    tracked_clips: int = bounded(3, ge=0)
    policy: str = "trained"  # rollout file <rollouts>/<policy>.mcap
    frames: int = bounded(6, ge=1, le=24)
    width: int = bounded(320, ge=64, le=1920)
    height: int = bounded(240, ge=48, le=1080)
    azimuth: float = 135.0
    elevation: float = bounded(-15.0, ge=-89.0, le=89.0)
    distance: float = bounded(3.2, gt=0)
    shadows: bool = True
    contacts: bool = True
    trail_s: float = bounded(2.0, ge=0)
    mesh_cell: float = bounded(0.006, ge=0, le=0.03)

    def __post_init__(self) -> None:
        if not all(isinstance(p, str) and p.strip() for p in self.prompts):
            raise ValueError("prompts must be non-empty strings")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> PreviewsConfig:
        return from_params(cls, p, "previews")

    def render_config(self) -> RenderConfig:
        return RenderConfig(**{k: getattr(self, k) for k in RENDER_KEYS})


@dataclass
class Sheet:
    """One contact sheet: its file stem, the image, and the line the index lists it with."""

    name: str
    image: np.ndarray
    caption: str


def generated_sheets(cfg: PreviewsConfig, robot: G1, model_dir: str | Path, renderer: MotionRenderer) -> list[Sheet]:
    """One sheet per prompt of ``cfg.prompts``, generated with the model in ``model_dir``."""
    from phygile.gen.inference import TextToMotion

    t2m = TextToMotion(model_dir, threads=cfg.threads)
    length = round(cfg.seconds * t2m.fps) + 1
    feats = t2m.generate(cfg.prompts, length, guidance=cfg.guidance, steps=cfg.steps, seed=cfg.seed)
    sheets = []
    for k, (text, f) in enumerate(zip(cfg.prompts, feats, strict=True)):
        clip = t2m.to_clip(robot, f, f"prompt{k}", text)
        qpos = clip.qpos
        rows = frame_indices(len(qpos), cfg.frames)
        images = renderer.render_motion(qpos, clip.fps, frames=rows)
        sheet = contact_sheet(images, [f"t {i / clip.fps:.2f} s" for i in rows], f"generated: “{text}”",
                              f"{Path(model_dir).name} · {cfg.seconds:g} s · DDIM {cfg.steps} · guidance "
                              f"{cfg.guidance:g} · seed {cfg.seed}")
        sheets.append(Sheet(f"generated_{k}_{slug(text.replace(' ', '_'))}", sheet, f"generated — “{text}”"))
    return sheets


def _outcome(row: dict[str, Any]) -> str:
    end = row.get("end", "?")
    how = "completed" if end == "completed" else f"failed ({end})"
    return (f"{how} after {row.get('tracked_s', 0):.2f} s ({100 * row.get('tracked_fraction', 0):.0f} % of the "
            f"clip) · MPJPE {1000 * row.get('mpjpe', 0):.0f} mm")


def tracked_sheets(cfg: PreviewsConfig, robot: G1, rollout_path: str | Path, clips_path: str | Path,
                   tracked_bodies: Sequence[str], renderer: MotionRenderer) -> list[Sheet]:
    """One sheet per clip of the first ``cfg.tracked_clips`` clips of the rollout file: robot + reference ghost.
    Clip ids, levels and outcomes come from ``clips_path`` (``metrics/tracking_clips.json``)."""
    if cfg.tracked_clips == 0:
        return []
    rollouts = read_tracked_rollouts(rollout_path, robot, tracked_bodies, limit=cfg.tracked_clips)
    per_clip = read_json(clips_path)
    if "clips" not in per_clip or cfg.policy not in per_clip:
        raise ValueError(f"{clips_path}: expected the keys 'clips' and {cfg.policy!r} (an eval_tracking per-clip "
                         f"file)")
    clips = per_clip["clips"]
    sheets = []
    for r in rollouts:
        if r.index >= len(clips):
            raise ValueError(f"{rollout_path}: clip {r.index} beyond the {len(clips)} clips of {clips_path}")
        cid, level = clips[r.index]["clip_id"], clips[r.index].get("level", "?")
        rows = frame_indices(len(r.qpos), cfg.frames)
        images = renderer.render_motion(r.qpos, r.fps, ghost_qpos=r.ref_qpos, frames=rows)
        row = per_clip[cfg.policy].get(cid, {})
        sheet = contact_sheet(images, [f"t {i * r.dt:.2f} s · MPJPE {1000 * r.mpjpe[i]:.0f} mm" for i in rows],
                              f"tracked: {cid} (level {level}) · {cfg.policy} policy · robot solid, reference ghost",
                              _outcome(row))
        sheets.append(Sheet(f"tracked_{r.index}_{slug(cid)}", sheet, f"tracked — {cid} (level {level}), "
                                                                     f"{_outcome(row)}"))
    return sheets


def index_markdown(sheets: Sequence[Sheet]) -> str:
    """``metrics/previews/index.md``: every sheet with its caption (paths relative to the folder)."""
    lines = ["# Previews", "", "Contact sheets of the last pipeline run (stage `previews`, docs/previews.md).", ""]
    for s in sheets:
        lines += [f"**{s.caption}**", "", f"![{s.name}]({s.name}.png)", ""]
    return "\n".join(lines)


def write_previews(out_dir: str | Path, sheets: Sequence[Sheet]) -> list[Path]:
    """Write every sheet as ``out_dir/<name>.png`` and ``out_dir/index.md``; other ``*.png`` there are removed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keep = {f"{s.name}.png" for s in sheets}
    for old in out.glob("*.png"):
        if old.name not in keep:
            old.unlink()
    paths = []
    for s in sheets:
        save_png(out / f"{s.name}.png", s.image)
        paths.append(out / f"{s.name}.png")
    write_text(out / "index.md", index_markdown(sheets))
    return paths
