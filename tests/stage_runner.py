"""Run a DVC stage script (``stages/<name>.py``) in-process, as ``dvc repro`` would run it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

STAGES = Path(__file__).resolve().parent.parent / "stages"


def run_stage(name: str, *argv: str) -> int:
    """``python stages/<name>.py ARGV...`` without a subprocess; returns the exit status."""
    spec = importlib.util.spec_from_file_location(f"stage_{name}", STAGES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return int(module.main(list(argv)))
