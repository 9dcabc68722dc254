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


def read_human_set(path: Path, name: str = "human_eval") -> list[tuple[str, int]]:
    """(text, level) rows of a human caption CSV (columns ``text``, ``level``; more are ignored).

    A configured set that is missing is an error naming the file and its params key, never a silent skip.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"params label.human_eval.{name}: human caption set {path} does not exist "
                                f"(write it, or remove the key from params.yaml and params.paper.yaml)")
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    missing = {"text", "level"} - set(rows[0] if rows else {})
    if not rows or missing:
        raise ValueError(f"params label.human_eval.{name}: {path} has no rows or lacks columns {sorted(missing)}")
    return [(row["text"], int(row["level"])) for row in rows]


def fallback_summary(labels: Sequence[DifficultyLabel]) -> dict[str, Any]:
    """Count, rate and reasons of the labels with a ``fallback_reason``.

    Reasons are grouped by their kind, the text before the first ":" (offline: ``nn_primary``, ``nn_nearest``,
    ``nn_weak``, ``no_action_words``; LLM backend: the error class that sent a clip to the offline labeler).
    """
    reasons = [lab.fallback_reason for lab in labels if lab.fallback_reason is not None]
    kinds: dict[str, int] = {}
    for r in reasons:
        k = r.split(":", 1)[0].strip() or "other"
        kinds[k] = kinds.get(k, 0) + 1
    return {"fallbacks": len(reasons), "fallback_rate": len(reasons) / len(labels) if labels else 0.0,
            "fallback_reasons": dict(sorted(kinds.items()))}


def _label_checked(backend: Labeler, items: Sequence[Item], what: str) -> list[DifficultyLabel]:
    """``backend.label_many``; an LLM backend fails (``LLMFallbackError``) when too many items fell back."""
    labels = backend.label_many(items)
    if isinstance(backend, LLMBackend):
        backend.check_fallbacks([lab.fallback_reason for lab in labels], what)
    return labels


def run_label(p: dict[str, Any], motions: Path, manifest: Path | None, out: Path) -> dict[str, Any]:
    """Label every captioned clip (:func:`captioned`), write ``out``; return the metrics (library accuracy vs the synth manifest, human sets).

    Each ``human_eval`` entry (name → CSV) is its own metrics entry: exact, within ±1, n, group confusion and
    the fallback count / rate / reasons; a configured file that is missing raises ``FileNotFoundError``
    before anything is labeled or written.

    With the LLM backend, raises ``LLMFallbackError`` before writing ``out`` when more than
    ``llm.max_fallback_fraction`` of the clips (or of a human-caption set) fell back to the offline labeler.
    """
    backend = make_backend(p)
    excluded = set(p.get("exclude_levels", [11, 12]))
    human = {name: read_human_set(Path(path), name) for name, path in (p.get("human_eval") or {}).items()}
    every = read_captions_only(motions)
    items = captioned(every)
    labels = _label_checked(backend, items, "label")
    metrics: dict[str, Any] = {"backend": backend.name, "clips": len(labels), "unlabeled": len(every) - len(items),
                               "excluded": sum(lab.level in excluded for lab in labels),
                               **fallback_summary(labels),
                               "level_counts": {str(k): sum(lab.level == k for lab in labels) for k in range(1, 13)}}
    if manifest is not None and Path(manifest).exists():
        truth = {cid: m["level"] for cid, m in json.loads(Path(manifest).read_text()).items()}
        pairs = [(truth[lab.clip_id], lab.level) for lab in labels if lab.clip_id in truth]
        metrics["library"] = accuracy([a for a, _ in pairs], [b for _, b in pairs])
    for name, rows in human.items():  # all read before any labeling: a missing file fails at once
        hl = _label_checked(backend, [(f"{name}_{i}", [text]) for i, (text, _) in enumerate(rows)], f"label ({name})")
        metrics[name] = {**accuracy([lv for _, lv in rows], [lab.level for lab in hl]), **fallback_summary(hl)}
    client = getattr(backend, "client", None)
    if client is not None:
        metrics["llm_stats"] = client.stats.as_dict()
    write_labels(out, labels, p.get("exclude_levels", [11, 12]))  # last: a failed check leaves no artifact
    return metrics
