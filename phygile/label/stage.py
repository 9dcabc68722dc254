"""Stage ``label``: captions → ``difficulty.parquet`` (level, group, primary action, ...) + accuracy metrics."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from phygile.core.io import atomic_path
from phygile.data.motion import read_captions_only
from phygile.label.backends import Item, Labeler, LLMBackend, captioned, make_backend
from phygile.label.taxonomy import GROUPS, SUBDIMENSIONS, DifficultyLabel, group_of


def accuracy(true: Sequence[int], pred: Sequence[int]) -> dict[str, Any]:
    """Exact and within-±1 accuracy, and a per-group confusion matrix (rows: true, columns: predicted)."""
    t, p = np.asarray(true), np.asarray(pred)
    conf = {g: dict.fromkeys(GROUPS, 0) for g in GROUPS}
    for a, b in zip(t, p, strict=True):
        conf[group_of(int(a))][group_of(int(b))] += 1
    n = len(t)
    return {
        "n": n,
        "exact": float(np.mean(t == p)) if n else 0.0,
        "within_1": float(np.mean(np.abs(t - p) <= 1)) if n else 0.0,
        "group_exact": float(np.mean([group_of(int(a)) == group_of(int(b)) for a, b in zip(t, p, strict=True)]))
        if n else 0.0,
        "group_confusion": conf,
    }


def write_labels(path: Path, labels: Sequence[DifficultyLabel], excluded_levels: Sequence[int]) -> None:
    rows = [lab.as_row() for lab in labels]
    table = pa.table({
        "clip_id": [r["clip_id"] for r in rows],
        "level": pa.array([r["level"] for r in rows], pa.int8()),
        "group": [r["group"] for r in rows],
        "primary_action": [r["primary_action"] for r in rows],
        "components": pa.array([r["components"] for r in rows], pa.list_(pa.string())),
        "rationale": [r["rationale"] for r in rows],
        "backend": [r["backend"] for r in rows],
        "fallback_reason": pa.array([r["fallback_reason"] for r in rows], pa.string()),
        "excluded": [r["level"] in set(excluded_levels) for r in rows],
        **{f"load_{k}": pa.array([float(r["subdimensions"].get(k, 0.0)) for r in rows], pa.float32())
           for k in SUBDIMENSIONS},
    })
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_human_set(path: Path) -> list[tuple[str, int]]:
    with open(path, encoding="utf-8", newline="") as f:
        return [(row["text"], int(row["level"])) for row in csv.DictReader(f)]


def _label_checked(backend: Labeler, items: Sequence[Item], what: str) -> list[DifficultyLabel]:
    """``backend.label_many``; an LLM backend fails (``LLMFallbackError``) when too many items fell back."""
    labels = backend.label_many(items)
    if isinstance(backend, LLMBackend):
        backend.check_fallbacks([lab.fallback_reason for lab in labels], what)
    return labels


def run_label(p: dict[str, Any], motions: Path, manifest: Path | None, out: Path) -> dict[str, Any]:
    """Label every captioned clip (:func:`captioned`), write ``out``; return the metrics (library accuracy vs the synth manifest, human sets).

    With the LLM backend, raises ``LLMFallbackError`` before writing ``out`` when more than
    ``llm.max_fallback_fraction`` of the clips (or of a human-caption set) fell back to the offline labeler.
    """
    backend = make_backend(p)
    excluded = set(p.get("exclude_levels", [11, 12]))
    every = read_captions_only(motions)
    items = captioned(every)
    labels = _label_checked(backend, items, "label")
    metrics: dict[str, Any] = {"backend": backend.name, "clips": len(labels), "unlabeled": len(every) - len(items),
                               "excluded": sum(lab.level in excluded for lab in labels),
                               "fallbacks": sum(lab.fallback_reason is not None for lab in labels),
                               "level_counts": {str(k): sum(lab.level == k for lab in labels) for k in range(1, 13)}}
    if manifest is not None and Path(manifest).exists():
        truth = {cid: m["level"] for cid, m in json.loads(Path(manifest).read_text()).items()}
        pairs = [(truth[lab.clip_id], lab.level) for lab in labels if lab.clip_id in truth]
        metrics["library"] = accuracy([a for a, _ in pairs], [b for _, b in pairs])
    for name, path in (p.get("human_eval") or {}).items():
        rows = read_human_set(Path(path))
        hl = _label_checked(backend, [(f"{name}_{i}", [text]) for i, (text, _) in enumerate(rows)], f"label ({name})")
        metrics[name] = accuracy([lv for _, lv in rows], [lab.level for lab in hl])
    client = getattr(backend, "client", None)
    if client is not None:
        metrics["llm_stats"] = client.stats.as_dict()
    write_labels(out, labels, p.get("exclude_levels", [11, 12]))  # last: a failed check leaves no artifact
    return metrics
