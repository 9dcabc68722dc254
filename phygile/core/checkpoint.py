"""Training checkpoints: atomic writes, ``weights_only=True`` loads, resume with exact RNG state.

A checkpoint is a plain dict of tensors and primitives (step, model / optimizer state, numpy and torch RNG
states, and a ``signature`` of the config that produced it). A checkpoint from other params is ignored.
A checkpoint that cannot be read (cut short, not a torch file, not a dict, or holding objects that
``weights_only=True`` refuses) is logged with its path, moved aside to ``<name>.corrupt`` and treated as
missing, so the run starts from scratch instead of failing on it forever.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phygile.core.io import atomic_path

log = logging.getLogger(__name__)


def config_signature(*configs: Any) -> str:
    """sha256 of the configs' JSON (dataclasses via ``__dict__``), to match a checkpoint to its params."""
    blob = json.dumps([getattr(c, "__dict__", c) for c in configs], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def content_digest(*parts: Any) -> str:
    """sha256 over files (their bytes, read in chunks), numpy arrays (dtype, shape, bytes) and strings, in order;
    ``None`` parts count as absent. A resume signature's data part: checkpoints of a run on other data never
    resume."""
    h = hashlib.sha256()
    for part in parts:
        if part is None:
            h.update(b"<none>")
        elif isinstance(part, np.ndarray):
            a = np.ascontiguousarray(part)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        elif isinstance(part, str | os.PathLike) and Path(part).is_file():
            h.update(Path(part).name.encode())
            with open(part, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        else:
            h.update(str(part).encode())
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def quarantine(path: str | os.PathLike[str], reason: str) -> Path:
    """Move an unreadable checkpoint aside to ``<name>.corrupt`` (replacing an older one) and log it."""
    path = Path(path)
    aside = path.with_name(path.name + ".corrupt")
    try:
        os.replace(path, aside)
    except OSError as e:
        log.warning("unreadable checkpoint %s (%s) could not be moved aside (%s); ignoring it", path, reason, e)
        return path
    log.warning("unreadable checkpoint %s (%s): moved to %s; training starts from scratch", path, reason, aside)
    return aside


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The state dict at ``path`` (``weights_only=True``); None when there is none or it is unreadable.

    An unreadable file is moved aside by :func:`quarantine`.
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for a bad file
        quarantine(path, f"{type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else 'no detail'}")
        return None
    if not isinstance(state, dict):
        quarantine(path, f"holds a {type(state).__name__}, not a dict")
        return None
    return state


def load_checkpoint(path: str | os.PathLike[str], signature: str) -> dict[str, Any] | None:
    """The checkpoint at ``path`` if it is readable and was made with the same config signature, else None."""
    state = read_checkpoint(path)
    return state if state is not None and state.get("signature") == signature else None


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    s = rng.bit_generator.state
    return {"bit_generator": s["bit_generator"], "state": str(s["state"]["state"]), "inc": str(s["state"]["inc"]),
            "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}


def restore_rng(rng: np.random.Generator, d: dict[str, Any]) -> None:
    rng.bit_generator.state = {"bit_generator": d["bit_generator"],
                               "state": {"state": int(d["state"]), "inc": int(d["inc"])},
                               "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}
