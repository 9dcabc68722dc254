"""Params loading: ``params.yaml`` nested by stage name (DVC example-get-started style)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

DEFAULT_PARAMS = "params.yaml"


def load_params(path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Load the whole params file (``$PHYGILE_PARAMS`` or ``params.yaml`` in the cwd)."""
    path = Path(path or os.environ.get("PHYGILE_PARAMS", DEFAULT_PARAMS))
    if not path.exists():
        raise FileNotFoundError(f"params file not found: {path.resolve()}")
    with open(path, encoding="utf-8") as f:
        params = yaml.safe_load(f) or {}
    if not isinstance(params, dict):
        raise ValueError(f"{path}: top level must be a mapping of stage name -> params")
    return params


def section(params: dict[str, Any], name: str) -> dict[str, Any]:
    """Return ``params[name]`` with a clear error if the stage's section is missing."""
    if name not in params:
        raise KeyError(f"params: missing section '{name}' (have: {sorted(params)})")
    return params[name]
