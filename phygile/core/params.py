"""Params loading: ``params.yaml`` nested by stage name (DVC example-get-started style)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypeVar

import yaml

DEFAULT_PARAMS = "params.yaml"
T = TypeVar("T")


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


def check_keys(cls: type, p: dict[str, Any], where: str) -> None:
    """Raise KeyError naming the params section when ``p`` has keys that ``cls`` (a dataclass) lacks."""
    allowed = set(getattr(cls, "__dataclass_fields__", {}))
    unknown = sorted(set(p) - allowed)
    if unknown:
        raise KeyError(f"params {where}: unknown keys {unknown} (allowed: {sorted(allowed)})")


def from_params(cls: type[T], p: dict[str, Any] | None, where: str) -> T:
    """``cls(**p)`` for a config dataclass, with unknown keys reported against the params section."""
    p = dict(p or {})
    check_keys(cls, p, where)
    return cls(**p)
