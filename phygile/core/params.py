"""Params: ``params.yaml`` nested by stage name (DVC example-get-started style), validated once at load.

Every stage reads its sections through a config dataclass's ``from_params`` (this module's
:func:`from_params`), which rejects — with the key's dotted path — unknown keys (suggesting the near miss:
``label.bakend`` → ``backend``), values of the wrong type (``learning_rate: 1e-3`` is a *string* in YAML 1.1)
and values out of range (fields declared with :func:`bounded`). :func:`load_params` rejects unknown
top-level sections the same way. Nothing deeper in the pipeline sees an unchecked value.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

import yaml

DEFAULT_PARAMS = "params.yaml"
T = TypeVar("T")

#: the top-level sections of ``params.yaml`` (one per stage or shared part, see docs/params.md)
KNOWN_SECTIONS = (
    "robot", "synthesize", "retarget", "ingest", "features", "label", "tags", "train_diffusion", "evaluator",
    "eval_generation", "gmt", "domain_rand", "train_gmt", "eval_tracking", "ablate_gmt", "previews", "perform",
    "finetune_gmt", "finetune_gen", "evaluate",
)


class ParamsError(ValueError, KeyError):
    """A params mistake; the message starts with ``params <dotted.key>:`` (a KeyError too, for old callers)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _suggest(name: str, allowed: typing.Iterable[str]) -> str:
    near = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    return f" (did you mean {near[0]!r}?)" if near else ""


def load_params(path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Load the whole params file (``$PHYGILE_PARAMS`` or ``params.yaml`` in the cwd); unknown sections fail."""
    path = Path(path or os.environ.get("PHYGILE_PARAMS", DEFAULT_PARAMS))
    if not path.exists():
        raise FileNotFoundError(f"params file not found: {path.resolve()}")
    with open(path, encoding="utf-8") as f:
        try:
            params = yaml.safe_load(f) or {}
        except yaml.YAMLError as e:
            raise ParamsError(f"params {path}: not valid YAML: {e}") from None
    if not isinstance(params, dict):
        raise ParamsError(f"params {path}: top level must be a mapping of stage name -> params")
    for name in params:
        if name not in KNOWN_SECTIONS:
            raise ParamsError(f"params {name}: unknown section{_suggest(str(name), KNOWN_SECTIONS)} "
                              f"(known: {', '.join(KNOWN_SECTIONS)})")
        if params[name] is not None and not isinstance(params[name], dict):
            raise ParamsError(f"params {name}: expected a mapping of keys, got {type(params[name]).__name__}")
    return params


def section(params: dict[str, Any], name: str) -> dict[str, Any]:
    """Return ``params[name]`` (a mapping) with a clear error if the stage's section is missing."""
    if name not in params:
        raise ParamsError(f"params {name}: missing section (have: {sorted(params)})")
    return params[name] or {}


def check_keys(cls: type, p: dict[str, Any], where: str) -> None:
    """Raise :class:`ParamsError` naming the dotted key when ``p`` has keys that ``cls`` (a dataclass) lacks."""
    if not isinstance(p, dict):
        raise ParamsError(f"params {where}: expected a mapping of keys, got {type(p).__name__} {p!r}")
    allowed = set(getattr(cls, "__dataclass_fields__", {}))
    for key in sorted(set(p) - allowed, key=str):
        raise ParamsError(f"params {where}.{key}: unknown key{_suggest(str(key), allowed)} "
                          f"(allowed: {', '.join(sorted(allowed))})")


def bounded(default: Any, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, choices: tuple[Any, ...] | None = None) -> Any:
    """A dataclass field with a default and the range (or choices) that :func:`from_params` enforces."""
    meta = {"range": {"ge": ge, "gt": gt, "le": le, "lt": lt}, "choices": choices}
    if isinstance(default, list | dict | set):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _type_error(value: Any, tp: Any) -> str | None:
    """Why ``value`` is not of type ``tp`` (None when it is). Ints are accepted for floats."""
    origin = typing.get_origin(tp)
    if tp is Any or tp is object:
        return None
    if origin in (Union, types.UnionType):
        errors = [_type_error(value, a) for a in typing.get_args(tp)]
        return None if any(e is None for e in errors) else f"expected {_type_name(tp)}"
    if tp is type(None):
        return None if value is None else "expected null"
    if origin is Literal:
        return None if value in typing.get_args(tp) else f"expected one of {list(typing.get_args(tp))}"
    if tp is bool:
        return None if isinstance(value, bool) else "expected true or false"
    if tp is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else "expected an integer"
    if tp is float:
        return None if isinstance(value, int | float) and not isinstance(value, bool) else "expected a number"
    if tp is str:
        return None if isinstance(value, str) else "expected a string"
    if origin in (tuple, list) or tp in (tuple, list):
        if not isinstance(value, list | tuple):
            return "expected a list"
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        for i, v in enumerate(value):
            if args and (err := _type_error(v, args[0] if len(args) == 1 else args[min(i, len(args) - 1)])):
                return f"item {i}: {err}"
        return None
    if origin is dict or tp is dict:
        return None if isinstance(value, dict) else "expected a mapping"
    if dataclasses.is_dataclass(tp):
        return None if isinstance(value, dict | tp) else "expected a mapping"
    return None


def _hint(value: Any) -> str:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return " (YAML reads a number like 1e-3 without a dot as text: write 1.0e-3)"
    return ""


def _range_error(value: Any, meta: dict[str, Any]) -> str | None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        return f"must be one of {list(choices)}"
    rng = meta.get("range") or {}
    if not isinstance(value, int | float) or isinstance(value, bool):
        return None
    if not math.isfinite(value):
        return "must be finite"
    checks = (("ge", value >= (rng.get("ge") or 0), ">="), ("gt", value > (rng.get("gt") or 0), ">"),
              ("le", value <= (rng.get("le") or 0), "<="), ("lt", value < (rng.get("lt") or 0), "<"))
    for key, ok, op in checks:
        if rng.get(key) is not None and not ok:
            return f"must be {op} {rng[key]}"
    return None


def validate(cls: type, p: dict[str, Any], where: str) -> None:
    """Check keys, types and declared ranges of ``p`` against the dataclass ``cls``; raise :class:`ParamsError`."""
    check_keys(cls, p, where)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in p.items():
        if (err := _type_error(value, hints.get(key, Any))) is None:
            err = _range_error(value, dict(fields[key].metadata))
        if err:
            raise ParamsError(f"params {where}.{key}: {err}, got {type(value).__name__} {value!r}{_hint(value)}")


def from_params(cls: type[T], p: dict[str, Any] | None, where: str) -> T:
    """``cls(**p)`` for a config dataclass after :func:`validate`; errors name ``where.<key>``."""
    p = dict(p or {})
    validate(cls, p, where)
    try:
        return cls(**p)
    except (TypeError, ValueError) as e:
        if isinstance(e, ParamsError) or str(e).startswith("params "):
            raise
        raise ParamsError(f"params {where}: {e}") from None
