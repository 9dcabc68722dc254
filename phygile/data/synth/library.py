"""The procedural motion library: ``synthesize(cfg, robot, out_dir)``.

Writes ``motions/<id>.csv`` (mjlab/BeyondMimic CSV: root pos, root quat **xyzw**, 29 joints; no header),
``texts/<id>.txt`` (HumanML3D lines) and ``manifest.json`` (ground-truth family / level / segments),
replacing ``out_dir`` atomically. Deterministic from ``cfg.seed`` (per-clip child generators).
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing as mp
import os
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.io import atomic_path, write_json
from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.core.rotations import wxyz_to_xyzw
from phygile.data.motion import Caption, MotionClip
from phygile.data.synth import captions as cap
from phygile.data.synth.families import COMPOSITE_SHARE, FAMILIES, chain_level
from phygile.data.synth.ik import LegIK
from phygile.data.synth.plan import Plan, Style, concat, plan_to_clip, transformed
from phygile.robot.floor import floor_metrics
from phygile.robot.g1 import G1


@dataclass
class SynthConfig:
    """``params.yaml: synth``."""

    num_clips: int = bounded(240, ge=1)
    fps: float = bounded(50.0, gt=0)
    min_seconds: float = bounded(3.0, gt=0)
    max_seconds: float = bounded(8.0, gt=0)
    seed: int = 0
    captions_per_clip: int = bounded(3, ge=1)
    workers: int = bounded(1, ge=0)  # processes making clips (0: all CPUs); the bytes do not depend on it

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> SynthConfig:
        return from_params(cls, p, "synthesize")


def clip_id(index: int) -> str:
    return f"synth_{index:05d}"


def _segments_seconds(plan: Plan) -> list[dict[str, Any]]:
    return [{"family": s["family"], "start": round(s["start"] / plan.fps, 4), "end": round(s["end"] / plan.fps, 4)}
            for s in plan.segments]


def generate_clip(family: str | list[str], rng: np.random.Generator, robot: G1, fps: float, seconds: float,
                  cid: str = "synth", captions_per_clip: int = 3, ik: LegIK | None = None
                  ) -> tuple[MotionClip, dict[str, Any]]:
    """One clip of a family (or a list of families chained with "then"). Returns (clip, meta).

    ``meta`` holds the manifest entry plus arrays kept in memory only: ``flight`` (T,), ``contact``
    (T, 2), ``foot_targets`` (T, 2, 3) and the IK residual ``ik_residual`` (T,).
    """
    names = [family] if isinstance(family, str) else list(family)
    style = Style.sample(rng)
    parts: list[Plan] = []
    params: list[dict[str, Any]] = []
    per = seconds / len(names)
    for name in names:
        f = FAMILIES[name]
        plan, prm = f.builder(rng, style, fps, max(per, f.min_seconds) if len(names) > 1 else seconds)
        parts.append(plan)
        params.append(prm)
    plan = concat(parts) if len(parts) > 1 else parts[0]
    plan = transformed(plan, float(rng.uniform(-np.pi, np.pi)), np.zeros(2))
    clip, res = plan_to_clip(plan, robot, cid, ik)
    levels = [FAMILIES[n].level for n in names]
    k = captions_per_clip
    if len(names) == 1:
        texts = [Caption(c) for c in cap.captions_for(names[0], params[0], rng, k)]
    else:
        texts = [Caption(c) for c in cap.composite_captions(list(zip(names, params, strict=True)), rng, k)]
        for seg, n, prm in zip(plan.segments, names, params, strict=True):
            texts.append(Caption(cap.segment_caption(n, prm, rng), round(seg["start"] / fps, 4),
                                 round(seg["end"] / fps, 4)))
    clip.captions = texts
    top = names[int(np.argmax(levels))]
    meta = {
        "family": names[0] if len(names) == 1 else "composite",
        "level": levels[0] if len(names) == 1 else chain_level(names),
        "primary_action": FAMILIES[top].action,
        "components": names,
        "seconds": round(clip.duration, 4),
        "fps": float(fps),
        "segments": _segments_seconds(plan),
        "params": params,
        "flight": plan.flight,
        "contact": plan.contact,
        "foot_targets": plan.foot_pos,
        "ik_residual": res,
    }
    return clip, meta


def sample_families(rng: np.random.Generator, min_seconds: float, max_seconds: float) -> tuple[list[str], float]:
    """Long-tailed family draw; ~15 % composites of 2–3 chainable primitives."""
    names = sorted(FAMILIES)
    w = np.array([FAMILIES[n].weight for n in names])
    seconds = float(rng.uniform(min_seconds, max_seconds))
    if rng.random() < COMPOSITE_SHARE:
        chain = [n for n in names if FAMILIES[n].chainable]
        cw = np.array([FAMILIES[n].weight for n in chain])
        k = 3 if rng.random() < 0.35 else 2
        picks = [str(x) for x in rng.choice(chain, size=k, replace=True, p=cw / cw.sum())]
        need = sum(FAMILIES[n].min_seconds for n in picks)
        if need > max_seconds and k == 3:
            picks = picks[:2]
            need = sum(FAMILIES[n].min_seconds for n in picks)
        return picks, max(seconds, need)
    name = str(rng.choice(names, p=w / w.sum()))
    return [name], max(seconds, FAMILIES[name].min_seconds)


def clip_csv(clip: MotionClip) -> str:
    """mjlab/BeyondMimic CSV text: 36 columns, root quat xyzw, '%.8g' numbers, no header."""
    arr = np.concatenate([clip.root_pos, wxyz_to_xyzw(clip.root_quat), clip.dof_pos], axis=1)
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt="%.8g", delimiter=",")
    return buf.getvalue()


def clip_text(clip: MotionClip) -> str:
    return "".join(cap.format_line(c.text, c.start, c.end) + "\n" for c in clip.captions)


def _manifest_entry(meta: dict[str, Any]) -> dict[str, Any]:
    keys = ("family", "level", "primary_action", "components", "seconds", "fps", "segments")
    return {k: meta[k] for k in keys}


@dataclass
class _ClipOut:
    """One clip's files and figures, made in a worker and written by the parent in clip order."""

    cid: str
    csv: str
    text: str
    manifest: dict[str, Any]
    figures: tuple[float, float, float, float, float]  # penetration, floating, floating in stance, skating, residual


def _make_clip(i: int, child: np.random.SeedSequence, cfg: SynthConfig, robot: G1, ik: LegIK,
               families: list[str | list[str]] | None) -> _ClipOut:
    """Clip ``i`` from its own child generator: independent of every other clip (so of the worker count)."""
    rng = np.random.default_rng(child)
    names, seconds = sample_families(rng, cfg.min_seconds, cfg.max_seconds)
    if families:
        forced = families[i % len(families)]
        names = [forced] if isinstance(forced, str) else list(forced)
        seconds = max(seconds, sum(FAMILIES[n].min_seconds for n in names))
    cid = clip_id(i)
    clip, meta = generate_clip(names, rng, robot, cfg.fps, seconds, cid, cfg.captions_per_clip, ik)
    fm = floor_metrics(robot, clip.qpos, cfg.fps)
    stance = ~meta["flight"]
    fs = floor_metrics(robot, clip.qpos[stance], cfg.fps) if stance.any() else fm
    both = meta["contact"].all(axis=1)
    residual = float(meta["ik_residual"][both].max()) if both.any() else 0.0
    return _ClipOut(cid, clip_csv(clip), clip_text(clip), _manifest_entry(meta),
                    (fm.penetration_mm, fm.floating_mm, fs.floating_mm, fm.skating_ratio, residual))


_WORKER: dict[str, Any] = {}


def _init_worker(robot_cfg: Any) -> None:
    robot = G1(robot_cfg)
    _WORKER.update(robot=robot, ik=LegIK(robot))


def _worker_clip(job: tuple[int, np.random.SeedSequence, SynthConfig, list[str | list[str]] | None]) -> _ClipOut:
    i, child, cfg, families = job
    return _make_clip(i, child, cfg, _WORKER["robot"], _WORKER["ik"], families)


def synthesize(cfg: SynthConfig, robot: G1, out_dir: str | os.PathLike[str],
               families: list[str | list[str]] | None = None) -> dict[str, Any]:
    """Generate the library into ``out_dir`` (replaced atomically); returns the metrics dict.

    ``families`` forces the family (or chain) of clip i to ``families[i % len(families)]`` (tests).
    With ``cfg.workers`` > 1 the clips are made in that many spawned processes (each builds the robot from
    ``robot.cfg``); every clip has its own child generator, so the files are the same bytes for any count.
    """
    children = np.random.SeedSequence(cfg.seed).spawn(cfg.num_clips)
    workers = min(cfg.workers or os.cpu_count() or 1, cfg.num_clips)
    manifest: dict[str, Any] = {}
    figures: list[tuple[float, float, float, float, float]] = []
    with contextlib.ExitStack() as stack:
        if workers > 1:
            pool = stack.enter_context(ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                                           initializer=_init_worker, initargs=(robot.cfg,)))
            jobs = ((i, children[i], cfg, families) for i in range(cfg.num_clips))
            clips: Iterator[_ClipOut] = pool.map(_worker_clip, jobs, chunksize=4)
        else:
            ik = LegIK(robot)
            clips = (_make_clip(i, children[i], cfg, robot, ik, families) for i in range(cfg.num_clips))
        tmp = stack.enter_context(atomic_path(out_dir))
        (tmp / "motions").mkdir(parents=True)
        (tmp / "texts").mkdir()
        for c in progress(clips, desc="synthesize", total=cfg.num_clips, unit="clip", disable=cfg.num_clips < 20):
            (tmp / "motions" / f"{c.cid}.csv").write_text(c.csv, encoding="utf-8")
            (tmp / "texts" / f"{c.cid}.txt").write_text(c.text, encoding="utf-8")
            manifest[c.cid] = c.manifest
            figures.append(c.figures)
        write_json(tmp / "manifest.json", manifest)
    pen, flo, flo_st, skate, res_st = (list(col) for col in zip(*figures, strict=True)) if figures else ([],) * 5
    return library_metrics(manifest, pen, flo, flo_st, skate, res_st)


def library_metrics(manifest: dict[str, Any], pen: list[float], flo: list[float], flo_st: list[float],
                    skate: list[float], res_st: list[float]) -> dict[str, Any]:
    fam = Counter(m["family"] for m in manifest.values())
    lvl = Counter(str(m["level"]) for m in manifest.values())
    return {
        "num_clips": len(manifest),
        "total_seconds": round(float(sum(m["seconds"] for m in manifest.values())), 3),
        "family_counts": dict(sorted(fam.items())),
        "level_counts": dict(sorted(lvl.items(), key=lambda kv: int(kv[0]))),
        "penetration_mm": float(np.mean(pen)) if pen else 0.0,
        "floating_mm": float(np.mean(flo)) if flo else 0.0,
        "floating_stance_mm": float(np.mean(flo_st)) if flo_st else 0.0,
        "skating_ratio": float(np.mean(skate)) if skate else 0.0,
        "max_double_stance_ik_residual": float(np.max(res_st)) if res_st else 0.0,
    }


def read_csv_clip(path: str | os.PathLike[str]) -> np.ndarray:
    """CSV → (T, 36) array (root pos, quat xyzw, 29 joints)."""
    return np.loadtxt(Path(path), delimiter=",", ndmin=2)
