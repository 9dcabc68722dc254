"""DVC stage ``retarget``: human motion sources (BVH, joint positions) → G1 clips in mjlab npz + CSV.

Writes ``<out>/<clip>.npz`` (mjlab motion npz, carries its fps: an ingest source of format ``mjlab_npz``),
``<out>/<clip>.csv`` (mjlab 36-column CSV) and ``<out>/texts/<clip>.txt`` (the source's captions, copied),
the per-clip report (every metric of :mod:`phygile.retarget.clip`, rejected clips with file, frames and
reason) and a Markdown table. A bad file is rejected with its place; the stage fails only when no source
file is accepted while some were given.
"""

from __future__ import annotations

import glob
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.io import atomic_path
from phygile.core.params import ParamsError, bounded, from_params
from phygile.core.progress import progress as progress_bar
from phygile.data.errors import FormatError
from phygile.data.formats import write_mjlab_csv, write_mjlab_npz
from phygile.retarget.clip import CleanupConfig, GateConfig, retarget_clip
from phygile.retarget.human import HUMAN_FORMATS, read_human
from phygile.retarget.joint_map import JointMap, load_joint_map
from phygile.retarget.solver import Retargeter, SolverConfig
from phygile.robot.g1 import G1


@dataclass
class RetargetSource:
    """One entry of ``retarget.sources``."""

    path: str  # a glob
    format: str = bounded("auto", choices=("auto", *HUMAN_FORMATS))
    joint_map: str = "generic"  # a built-in map name or a YAML path
    unit_scale: float = bounded(1.0, gt=0.0)  # file units → metres (0.01 for centimetres)
    up_axis: str = bounded("z", choices=("y", "z"))
    fps: float | None = None  # override the file's frame rate
    captions: str | None = None  # folder of <clip>.txt, copied next to the output


@dataclass
class RetargetConfig:
    sources: list[RetargetSource] = field(default_factory=list)
    solver: SolverConfig = field(default_factory=SolverConfig)
    cleanup: CleanupConfig = field(default_factory=CleanupConfig)
    gate: GateConfig = field(default_factory=GateConfig)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> RetargetConfig:
        p = dict(p or {})
        raw = p.pop("sources", []) or []
        if not isinstance(raw, list):
            raise ParamsError(f"params retarget.sources: expected a list, got {type(raw).__name__}")
        sources = []
        for i, s in enumerate(raw):
            src = from_params(RetargetSource, s, f"retarget.sources[{i}]")
            if src.fps is not None and not src.fps > 0:
                raise ParamsError(f"params retarget.sources[{i}].fps: must be > 0, got {src.fps}")
            sources.append(src)
        unknown = set(p) - {"solver", "cleanup", "gate"}
        if unknown:
            raise ParamsError(f"params retarget.{sorted(unknown)[0]}: unknown key (allowed: sources, solver, cleanup, gate)")
        return cls(sources, SolverConfig.from_params(p.get("solver")), CleanupConfig.from_params(p.get("cleanup")),
                   GateConfig.from_params(p.get("gate")))


def run_retarget(cfg: RetargetConfig, robot: G1, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Retarget every source file into ``out_dir`` (replaced atomically); returns the report (deterministic)
    and, under ``"timing"``, the solver's frames and seconds (not to be written to DVC outputs)."""
    clips: list[dict[str, Any]] = []
    rejected: list[dict[str, str]] = []
    solvers: dict[str, tuple[JointMap, Retargeter]] = {}
    seen: dict[str, str] = {}
    timing = [0, 0.0]  # frames, seconds
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        (tmp / "texts").mkdir()
        for src in cfg.sources:
            files = sorted(glob.glob(src.path))
            if not files:
                rejected.append({"file": src.path, "where": "", "reason": "no files match this source"})
                continue
            if src.joint_map not in solvers:
                jm = load_joint_map(src.joint_map)
                solvers[src.joint_map] = (jm, Retargeter(robot, jm, cfg.solver))
            jm, rt = solvers[src.joint_map]
            for f in progress_bar(files, desc=f"retarget {src.path}", unit="file", disable=not progress):
                try:
                    human = read_human(f, src.format, src.fps, src.unit_scale, src.up_axis)
                    if human.clip_id in seen:
                        raise FormatError(f, "", f"duplicate clip id {human.clip_id!r} (also {seen[human.clip_id]})")
                    res = retarget_clip(human, rt, cfg.cleanup, cfg.gate)
                except FormatError as e:
                    rejected.append(e.as_record())
                    continue
                except (KeyError, ValueError) as e:  # e.g. a skeleton without the map's joints
                    rejected.append({"file": str(f), "where": "", "reason": str(e).strip("'\"")})
                    continue
                seen[human.clip_id] = str(f)
                timing[0] += human.num_frames
                timing[1] += res.solve_seconds
                row = {"clip_id": human.clip_id, "file": str(f), "joint_map": jm.name, **res.metrics}
                if res.clip is None:
                    rejected.append({**(res.rejected or {}), "file": str(f)})
                    row["accepted"] = False
                    clips.append(row)
                    continue
                row["accepted"] = True
                clips.append(row)
                write_mjlab_npz(tmp / f"{human.clip_id}.npz", robot, res.clip)
                write_mjlab_csv(tmp / f"{human.clip_id}.csv", res.clip)
                if src.captions and (cap := Path(src.captions) / f"{human.clip_id}.txt").exists():
                    shutil.copyfile(cap, tmp / "texts" / cap.name)
    acc = [c for c in clips if c["accepted"]]

    def mean(key: str) -> float | None:
        return round(float(np.mean([c[key] for c in acc])), 4) if acc else None

    report = {
        "accepted": len(acc), "rejected": rejected, "clips": clips,
        "summary": {k: mean(k) for k in ("keypoint_error_mm", "penetration_mm", "floating_mm", "skating",
                                         "input_skating")}
                   | {"joint_limit_violations": sum(c["joint_limit_violations"] for c in acc),
                      "self_collision_frames": sum(c["self_collision_frames"] for c in acc),
                      "seconds": round(sum(c["seconds"] for c in acc), 3)},
        "timing": {"frames": timing[0], "solve_seconds": timing[1]},
    }
    return report


def report_table(report: dict[str, Any]) -> str:
    """Markdown table of the report (``metrics/retarget.md``)."""
    cols = ("clip_id", "joint_map", "seconds", "scale", "keypoint_error_mm", "joint_limit_violations",
            "self_collision_frames", "penetration_mm", "floating_mm", "skating", "input_skating",
            "iterations_per_frame", "accepted")
    lines = ["# Retargeting (human motion → G1)", "",
             "Keypoint error: mean distance of each mapped G1 body to its scaled human joint (mm, before the floor "
             "shift). Penetration / floating / skating: the generation metrics' definitions on the output; "
             "input skating: the same on the human's lowest foot joints. Solver speed: `bench/retarget_speed.py` "
             "(timings stay out of this file so that it is the same on every run).", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for c in report["clips"]:
        lines.append("| " + " | ".join(str(c.get(k, "")) for k in cols) + " |")
    lines += ["", f"Accepted {report['accepted']}; rejected {len(report['rejected'])}."]
    for r in report["rejected"]:
        lines.append(f"- rejected `{r['file']}` {r.get('where', '')}: {r['reason']}")
    return "\n".join(lines) + "\n"
