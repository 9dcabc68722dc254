"""Atomic artifact writes: every output is written to a temp file beside it, then renamed.

A killed stage therefore never leaves a half-written artifact behind (DEVELOPERS.md, "Artifacts").
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def remove_stale_temps(path: str | os.PathLike[str]) -> list[Path]:
    """Delete what a killed writer of ``path`` left beside it; returns the removed paths.

    :func:`atomic_path` writes into ``.<name>.<8 random chars>/`` (and swaps a directory through
    ``.<name>.old-<pid>``) next to ``path`` and removes them itself unless the process is killed (SIGKILL),
    when they would stay behind, visible to ``git status``. Only entries with exactly those names are touched;
    DVC runs one stage at a time, so no live writer owns them.
    """
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.([A-Za-z0-9_]{{8}}|old-\d+)")
    if not path.parent.is_dir():
        return []
    stale = [e for e in path.parent.iterdir() if pattern.fullmatch(e.name) and e.is_dir() and not e.is_symlink()]
    for e in stale:
        shutil.rmtree(e, ignore_errors=True)
    return stale


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temp path next to ``path``; on success it replaces ``path`` atomically.

    Works for files and for directories (a directory target is replaced as a whole).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)  # a killed earlier writer of this path
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / path.name
    try:
        yield tmp
        if path.is_dir() and not path.is_symlink():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp.parent, ignore_errors=True)


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (stable bytes for dvc.lock)."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_csv(path: str | os.PathLike[str], rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` (dicts with the same keys) as CSV with a header, atomically (``dvc plots`` input)."""
    import csv
    import io as _io

    buf = _io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    write_text(path, buf.getvalue())


def truncate_curves(live_dir: str | Path, last_step: int) -> None:
    """Drop the dvclive curve rows after ``last_step`` (a killed run logged steps its
    checkpoint lacks; dvclive's ``resume`` would append them a second time)."""
    for tsv in Path(live_dir, "plots", "metrics").rglob("*.tsv"):
        lines = tsv.read_text(encoding="utf-8").splitlines(keepends=True)
        if not lines:
            continue
        col = lines[0].rstrip("\n").split("\t").index("step") if "step" in lines[0] else 0
        keep = [lines[0]] + [ln for ln in lines[1:] if ln.strip() and int(ln.split("\t")[col]) <= last_step]
        if len(keep) != len(lines):
            write_text(tsv, "".join(keep))
