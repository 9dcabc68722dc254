"""A small, dependency-free validator for the JSON-schema subset used by ``LABEL_SCHEMA``.

Supported keywords: ``type`` (object, array, string, integer, number, boolean, null; a list of
them is allowed), ``required``, ``properties``, ``additionalProperties`` (bool or schema),
``items``, ``minItems``/``maxItems``, ``minimum``/``maximum``, ``minLength``/``maxLength`` and
``enum``. Annotation keywords (``title``, ``description``, ...) are ignored; any other keyword
raises ``ValueError`` so a schema never silently validates less than it says.

``bool`` is never an ``integer`` or a ``number``, and an integral float (``3.0``) is not an
``integer`` either: labels downstream expect real ints.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_ANNOTATIONS = frozenset({"title", "description", "default", "examples", "$schema", "$id", "$comment"})
_KEYWORDS = frozenset(
    {
        "type",
        "required",
        "properties",
        "additionalProperties",
        "items",
        "minItems",
        "maxItems",
        "minimum",
        "maximum",
        "minLength",
        "maxLength",
        "enum",
    }
)
_MAX_CANDIDATES = 64
_FENCE = re.compile(r"```[ \t]*(?:json|JSON)?[ \t]*\r?\n?(.*?)```", re.DOTALL)


def _is_type(value: Any, name: str) -> bool:
    if name == "object":
        return isinstance(value, dict)
    if name == "array":
        return isinstance(value, list)
    if name == "string":
        return isinstance(value, str)
    if name == "boolean":
        return isinstance(value, bool)
    if name == "null":
        return value is None
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if name == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    raise ValueError(f"schema: unsupported type {name!r}")


def _type_name(value: Any) -> str:
    for name in ("null", "boolean", "integer", "number", "string", "array", "object"):
        if _is_type(value, name):
            return name
    return type(value).__name__


def _check_type(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    expected = schema["type"]
    names = [expected] if isinstance(expected, str) else list(expected)
    if any(_is_type(value, n) for n in names):
        return []
    return [f"{path}: expected {' or '.join(names)}, got {_type_name(value)}"]


def _check_number(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    if not _is_type(value, "number"):
        return []
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{path}: {value} is not a finite number"]
    errors = []
    if "minimum" in schema and value < schema["minimum"]:
        errors.append(f"{path}: {value} is less than the minimum {schema['minimum']}")
    if "maximum" in schema and value > schema["maximum"]:
        errors.append(f"{path}: {value} is greater than the maximum {schema['maximum']}")
    return errors


def _check_string(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    if not isinstance(value, str):
        return []
    errors = []
    if "minLength" in schema and len(value) < schema["minLength"]:
        errors.append(f"{path}: string shorter than minLength {schema['minLength']}")
    if "maxLength" in schema and len(value) > schema["maxLength"]:
        errors.append(f"{path}: string longer than maxLength {schema['maxLength']}")
    return errors


def _check_array(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    if not isinstance(value, list):
        return []
    errors = []
    if "minItems" in schema and len(value) < schema["minItems"]:
        errors.append(f"{path}: array has fewer than {schema['minItems']} items")
    if "maxItems" in schema and len(value) > schema["maxItems"]:
        errors.append(f"{path}: array has more than {schema['maxItems']} items")
    if "items" in schema:
        for i, item in enumerate(value):
            errors.extend(validate(item, schema["items"], f"{path}[{i}]"))
    return errors


def _check_object(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    if not isinstance(value, dict):
        return []
    errors = [f"{path}: missing required property {k!r}" for k in schema.get("required", ()) if k not in value]
    props: dict[str, Any] = schema.get("properties", {})
    extra = schema.get("additionalProperties", True)
    for key, item in value.items():
        sub = f"{path}.{key}"
        if key in props:
            errors.extend(validate(item, props[key], sub))
        elif extra is False:
            errors.append(f"{path}: unexpected property {key!r}")
        elif isinstance(extra, dict):
            errors.extend(validate(item, extra, sub))
    return errors


def _check_enum(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    # Type-strict: True does not match 1, and 1.0 does not match 1.
    for option in schema["enum"]:
        if _type_name(option) == _type_name(value) and option == value:
            return []
    return [f"{path}: {value!r} is not one of {schema['enum']!r}"]


def validate(instance: Any, schema: dict[str, Any], path: str = "$") -> list[str]:
    """Return the list of violations of ``schema`` by ``instance`` (empty when valid).

    Messages start with a JSON path such as ``$.level`` or ``$.components[2]``.
    """
    unknown = set(schema) - _KEYWORDS - _ANNOTATIONS
    if unknown:
        raise ValueError(f"schema at {path}: unsupported keyword(s) {sorted(unknown)}")
    if "type" in schema:
        errors = _check_type(instance, schema, path)
        if errors:
            return errors
    else:
        errors = []
    if "enum" in schema:
        errors.extend(_check_enum(instance, schema, path))
    errors.extend(_check_number(instance, schema, path))
    errors.extend(_check_string(instance, schema, path))
    errors.extend(_check_array(instance, schema, path))
    errors.extend(_check_object(instance, schema, path))
    return errors


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")


def _loads(text: str) -> Any:
    return json.loads(text, parse_constant=_reject_constant)


def _balanced_end(text: str, start: int) -> int | None:
    """Index just past the ``}`` that closes the ``{`` at ``start`` (string-aware), else None."""
    depth = 0
    in_string = False
    escaped = False
    for i in range(start, len(text)):
        ch = text[i]
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
            if depth == 0:
                return i + 1
    return None


def _first_object(text: str) -> Any:
    """Parse the first balanced ``{...}`` in ``text`` that is valid JSON."""
    start = text.find("{")
    tried = 0
    while start != -1 and tried < _MAX_CANDIDATES:
        tried += 1
        end = _balanced_end(text, start)
        if end is not None:
            try:
                return _loads(text[start:end])
            except ValueError:
                pass
        start = text.find("{", start + 1)
    raise ValueError("no JSON object found in the reply")


def extract_json(text: str) -> Any:
    """Parse an LLM reply: bare JSON, a ```json fenced block, or the first ``{...}`` in prose.

    Raises ``ValueError`` (``json.JSONDecodeError`` is one) when nothing parses.
    """
    if not isinstance(text, str):
        raise ValueError(f"reply must be a string, got {type(text).__name__}")
    stripped = text.strip()
    if not stripped:
        raise ValueError("empty reply")
    try:
        return _loads(stripped)
    except ValueError:
        pass
    for match in _FENCE.finditer(stripped):
        try:
            return _loads(match.group(1).strip())
        except ValueError:
            continue
    return _first_object(stripped)
