"""Caption sources: HumanML3D text files and JSON / CSV manifests.

HumanML3D ``<clip_id>.txt``: one caption per line, ``caption#tok/POS tok/POS ...#start#end`` with
times in seconds; ``0.0#0.0`` (or NaN, or a missing pair) means the whole clip, any other span
describes a sub-clip. JSON manifest: ``{clip_id: ["text", ...] | [{"text", "start", "end"}, ...]}``.
CSV manifest: header with ``clip_id,text`` and optional ``start,end`` columns.

Bad lines never sink a clip: they are skipped and reported as warnings ``(file, line, reason)``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from phygile.data.motion import Caption


@dataclass
class CaptionIndex:
    """clip_id → captions, plus the problems met while reading."""

    captions: dict[str, list[Caption]] = field(default_factory=dict)
    warnings: list[dict[str, str]] = field(default_factory=list)

    def get(self, clip_id: str) -> list[Caption]:
        return self.captions.get(clip_id, [])


def _span(start: str | float | None, end: str | float | None) -> tuple[float, float]:
    s = float(start) if start not in (None, "") else 0.0
    e = float(end) if end not in (None, "") else 0.0
    if math.isnan(s) or math.isnan(e):
        return 0.0, 0.0
    return s, e


def parse_humanml3d_line(line: str) -> tuple[str, list[str], float, float]:
    """Parse one HumanML3D caption line into (text, tokens, start, end)."""
    parts = line.rstrip("\n").split("#")
    if not parts[0].strip():
        raise ValueError("empty caption")
    text = parts[0].strip()
    tokens = parts[1].split() if len(parts) > 1 else []
    if len(parts) > 4:
        raise ValueError(f"expected 'caption#tokens#start#end', got {len(parts)} '#'-fields")
    start, end = _span(parts[2] if len(parts) > 2 else None, parts[3] if len(parts) > 3 else None)
    if start < 0 or end < 0 or (end < start and not (start == 0 == end)):
        raise ValueError(f"bad span {start}..{end}")
    return text, tokens, start, end


def format_humanml3d_line(text: str, tokens: list[str], start: float = 0.0, end: float = 0.0) -> str:
    """One HumanML3D line (tokens as 'lemma/POS')."""
    return f"{text}#{' '.join(tokens)}#{start:.1f}#{end:.1f}" if (start, end) == (0.0, 0.0) else \
        f"{text}#{' '.join(tokens)}#{start:g}#{end:g}"


def read_humanml3d_file(path: Path, index: CaptionIndex) -> None:
    caps: list[Caption] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (UnicodeDecodeError, OSError) as e:
        index.warnings.append({"file": str(path), "where": "", "reason": f"unreadable text file: {e}"})
        return
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            text, _, start, end = parse_humanml3d_line(line)
        except ValueError as e:
            index.warnings.append({"file": str(path), "where": f"line {n}", "reason": str(e)})
            continue
        caps.append(Caption(text, start, end))
    index.captions.setdefault(path.stem, []).extend(caps)


def read_captions(source: str | os.PathLike[str] | None) -> CaptionIndex:
    """Read captions from a HumanML3D texts directory, a .json manifest or a .csv manifest."""
    index = CaptionIndex()
    if source is None:
        return index
    path = Path(source)
    if path.is_dir():
        for f in sorted(path.glob("*.txt")):
            read_humanml3d_file(f, index)
    elif path.suffix.lower() == ".json" and path.is_file():
        _read_json_manifest(path, index)
    elif path.suffix.lower() == ".csv" and path.is_file():
        _read_csv_manifest(path, index)
    elif path.suffix.lower() == ".txt" and path.is_file():
        read_humanml3d_file(path, index)
    else:
        index.warnings.append({"file": str(path), "where": "", "reason": "caption source not found"})
    return index


def _read_json_manifest(path: Path, index: CaptionIndex) -> None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        index.warnings.append({"file": str(path), "where": getattr(e, "lineno", "") and f"line {e.lineno}",
                               "reason": f"invalid JSON: {e}"})
        return
    if not isinstance(data, dict):
        index.warnings.append({"file": str(path), "where": "", "reason": "expected an object clip_id -> captions"})
        return
    for cid, items in data.items():
        if isinstance(items, str):
            items = [items]
        if not isinstance(items, list):
            index.warnings.append({"file": str(path), "where": f"key '{cid}'", "reason": "expected a list"})
            continue
        for k, it in enumerate(items):
            try:
                if isinstance(it, str):
                    cap = Caption(it.strip())
                else:
                    cap = Caption(str(it["text"]).strip(), *_span(it.get("start"), it.get("end")))
                if not cap.text:
                    raise ValueError("empty caption")
            except (KeyError, TypeError, ValueError) as e:
                index.warnings.append({"file": str(path), "where": f"key '{cid}'[{k}]", "reason": f"bad caption: {e}"})
                continue
            index.captions.setdefault(str(cid), []).append(cap)


def _read_csv_manifest(path: Path, index: CaptionIndex) -> None:
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames or not {"clip_id", "text"} <= set(reader.fieldnames):
            index.warnings.append({"file": str(path), "where": "line 1", "reason": "header must have clip_id,text"})
            return
        for n, row in enumerate(reader, start=2):
            try:
                text = (row["text"] or "").strip()
                if not text or not row["clip_id"]:
                    raise ValueError("empty clip_id or text")
                cap = Caption(text, *_span(row.get("start"), row.get("end")))
            except (TypeError, ValueError) as e:
                index.warnings.append({"file": str(path), "where": f"line {n}", "reason": str(e)})
                continue
            index.captions.setdefault(row["clip_id"], []).append(cap)
