"""Caption sources: HumanML3D text files and JSON / CSV manifests.

HumanML3D ``<clip_id>.txt``: one caption per line, ``caption#tok/POS tok/POS ...#start#end`` with
times in seconds; ``0.0#0.0`` (or NaN, or a missing pair) means the whole clip, any other span
describes a sub-clip. JSON manifest: ``{clip_id: ["text", ...] | [{"text", "start", "end"}, ...]}``.
CSV manifest: header with ``clip_id,text`` and optional ``start,end`` columns.

Every span other than the whole clip must be finite with ``0 <= start < end`` (the upper bound,
``end <= duration``, is checked at ingest, which knows the clip). All three readers decode the file
as UTF-8 (a leading BOM is accepted); there is no guessing at other encodings: a line (CSV/HumanML3D)
or a key (JSON) holding bytes that are not UTF-8 is dropped with a warning naming the file, the
line and the byte, and the rest of the file is kept.

Bad lines never sink a clip: they are skipped and reported as warnings ``(file, line, reason)``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phygile.data.motion import Caption

#: a character produced by ``errors="surrogateescape"`` for a byte that is not UTF-8
_BAD_BYTE = re.compile("[\udc80-\udcff]")


@dataclass
class CaptionIndex:
    """clip_id → captions, plus the problems met while reading.

    ``origins[clip_id][k]`` is ``(file, where)`` of ``captions[clip_id][k]`` (e.g. ``("t/a.txt", "line 3")``),
    so a caption dropped later (a span past the clip's end) can still be reported by file and line.
    """

    captions: dict[str, list[Caption]] = field(default_factory=dict)
    warnings: list[dict[str, str]] = field(default_factory=list)
    origins: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    def get(self, clip_id: str) -> list[Caption]:
        return self.captions.get(clip_id, [])

    def get_with_origin(self, clip_id: str) -> list[tuple[Caption, tuple[str, str]]]:
        """``(caption, (file, where))`` pairs of one clip, in reading order."""
        caps = self.get(clip_id)
        return list(zip(caps, self.origins.get(clip_id, [("", "")] * len(caps)), strict=True))

    def add(self, clip_id: str, caption: Caption, file: str | os.PathLike[str], where: str) -> None:
        self.captions.setdefault(clip_id, []).append(caption)
        self.origins.setdefault(clip_id, []).append((str(file), where))

    def warn(self, file: str | os.PathLike[str], where: str, reason: str) -> None:
        self.warnings.append({"file": str(file), "where": where, "reason": reason})


def _time(v: str | float | None) -> float:
    return float(v) if v not in (None, "") else 0.0


def _span(start: str | float | None, end: str | float | None) -> tuple[float, float]:
    """Validated (start, end) in seconds; (0, 0) = whole clip. Raises ValueError for a bad span."""
    s, e = _time(start), _time(end)
    if math.isnan(s) or math.isnan(e) or (s == 0.0 and e == 0.0):
        return 0.0, 0.0
    if not (math.isfinite(s) and math.isfinite(e)):
        raise ValueError(f"non-finite span {s}..{e} s")
    if not 0.0 <= s < e:
        raise ValueError(f"bad span {s}..{e} s (need 0 <= start < end)")
    return s, e


def _not_utf8(text: str) -> str | None:
    """Why ``text`` (decoded with surrogateescape) is not UTF-8, or None when it is."""
    m = _BAD_BYTE.search(text)
    if m is None:
        return None
    return f"not UTF-8 text (byte 0x{ord(m.group()) - 0xDC00:02X} at column {m.start() + 1}; save the file as UTF-8)"


def _read_text(path: Path, index: CaptionIndex) -> str | None:
    """The file as text (UTF-8, BOM accepted); bytes that are not UTF-8 become surrogates (see :func:`_not_utf8`)."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        index.warn(path, "", f"unreadable text file: {e.strerror or e}")
        return None
    return raw.decode("utf-8-sig", errors="surrogateescape")


def parse_humanml3d_line(line: str) -> tuple[str, list[str], float, float]:
    """Parse one HumanML3D caption line into (text, tokens, start, end)."""
    if (why := _not_utf8(line)) is not None:
        raise ValueError(why)
    parts = line.rstrip("\n").split("#")
    if not parts[0].strip():
        raise ValueError("empty caption")
    text = parts[0].strip()
    tokens = parts[1].split() if len(parts) > 1 else []
    if len(parts) > 4:
        raise ValueError(f"expected 'caption#tokens#start#end', got {len(parts)} '#'-fields")
    start, end = _span(parts[2] if len(parts) > 2 else None, parts[3] if len(parts) > 3 else None)
    return text, tokens, start, end


def format_humanml3d_line(text: str, tokens: list[str], start: float = 0.0, end: float = 0.0) -> str:
    """One HumanML3D line (tokens as 'lemma/POS')."""
    return f"{text}#{' '.join(tokens)}#{start:.1f}#{end:.1f}" if (start, end) == (0.0, 0.0) else \
        f"{text}#{' '.join(tokens)}#{start:g}#{end:g}"


def read_humanml3d_file(path: Path, index: CaptionIndex) -> None:
    text = _read_text(path, index)
    if text is None:
        return
    index.captions.setdefault(path.stem, [])
    index.origins.setdefault(path.stem, [])
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            caption, _, start, end = parse_humanml3d_line(line)
        except ValueError as e:
            index.warn(path, f"line {n}", str(e))
            continue
        index.add(path.stem, Caption(caption, start, end), path, f"line {n}")


def read_captions(source: str | os.PathLike[str] | None) -> CaptionIndex:
    """Read captions from a HumanML3D texts directory, a .json manifest or a .csv manifest."""
    index = CaptionIndex()
    if source is None:
        return index
    path = Path(source)
    if path.is_dir():
        for f in sorted(path.glob("*.txt")):
            if f.is_file():
                read_humanml3d_file(f, index)
            else:  # a FIFO would block the read; a broken link has nothing to read
                index.warn(f, "", "skipped: not a regular file (a FIFO, device, directory or broken link)")
    elif path.suffix.lower() == ".json" and path.is_file():
        _read_json_manifest(path, index)
    elif path.suffix.lower() == ".csv" and path.is_file():
        _read_csv_manifest(path, index)
    elif path.suffix.lower() == ".txt" and path.is_file():
        read_humanml3d_file(path, index)
    else:
        index.warn(path, "", "caption source not found")
    return index


def _json_caption(it: Any) -> Caption:
    """One JSON manifest item (a string or ``{"text", "start"?, "end"?}``) as a Caption; ValueError if bad."""
    if isinstance(it, str):
        cap = Caption(it.strip())
    else:
        cap = Caption(str(it["text"]).strip(), *_span(it.get("start"), it.get("end")))
    if not cap.text:
        raise ValueError("empty caption")
    if (why := _not_utf8(cap.text)) is not None:
        raise ValueError(why)
    return cap


def _read_json_manifest(path: Path, index: CaptionIndex) -> None:
    text = _read_text(path, index)
    if text is None:
        return
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        index.warn(path, f"line {e.lineno}", f"invalid JSON: {e}")
        return
    except RecursionError:
        index.warn(path, "", "invalid JSON: nested too deeply")
        return
    if not isinstance(data, dict):
        index.warn(path, "", "expected an object clip_id -> captions")
        return
    for cid, items in data.items():
        if isinstance(items, str):
            items = [items]
        if (why := _not_utf8(cid)) is not None:
            index.warn(path, f"key {cid!r}", why)
            continue
        if not isinstance(items, list):
            index.warn(path, f"key '{cid}'", "expected a list")
            continue
        for k, it in enumerate(items):
            try:
                cap = _json_caption(it)
            except (KeyError, TypeError, ValueError, AttributeError) as e:
                index.warn(path, f"key '{cid}'[{k}]", f"bad caption: {e}")
                continue
            index.add(str(cid), cap, path, f"key '{cid}'[{k}]")


def _csv_caption(row: dict[str | None, Any]) -> tuple[str, Caption]:
    """(clip_id, caption) of one CSV manifest row; ValueError if bad."""
    cid, text = row.get("clip_id") or "", (row.get("text") or "").strip()
    if not text or not cid:
        raise ValueError("empty clip_id or text")
    if (why := _not_utf8(cid + "," + text)) is not None:
        raise ValueError(why)
    return cid, Caption(text, *_span(row.get("start"), row.get("end")))


def _read_csv_manifest(path: Path, index: CaptionIndex) -> None:
    text = _read_text(path, index)
    if text is None:
        return
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        header = reader.fieldnames
    except csv.Error as e:
        index.warn(path, "line 1", f"malformed CSV: {e}")
        return
    if not header or not {"clip_id", "text"} <= set(header):
        index.warn(path, "line 1", "header must have clip_id,text")
        return
    while True:
        before = reader.line_num
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as e:  # e.g. a NUL byte or an unterminated quote; the reader moves past it
            index.warn(path, f"line {reader.line_num}", f"malformed CSV: {e}")
            if reader.line_num <= before:
                break
            continue
        line = f"line {reader.line_num}"  # the (last) physical line of this record
        try:
            cid, cap = _csv_caption(row)
        except (TypeError, ValueError, AttributeError) as e:
            index.warn(path, line, str(e))
            continue
        index.add(cid, cap, path, line)
