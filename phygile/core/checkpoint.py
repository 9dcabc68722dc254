"""Training checkpoints: atomic writes, ``weights_only=True`` loads, resume with exact RNG state.

A checkpoint is a plain dict of tensors and primitives (step, model / optimizer state, numpy and torch RNG
states, and a ``signature`` of the config that produced it). A checkpoint from other params is ignored.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phygile.core.io import atomic_path


def config_signature(*configs: Any) -> str:
    """sha256 of the configs' JSON (dataclasses via ``__dict__``), to match a checkpoint to its params."""
    blob = json.dumps([getattr(c, "__dict__", c) for c in configs], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | os.PathLike[str], signature: str) -> dict[str, Any] | None:
    """The checkpoint at ``path`` if it exists and was made with the same config signature, else None."""
    path = Path(path)
    if not path.exists():
        return None
    state = torch.load(path, map_location="cpu", weights_only=True)
    return state if state.get("signature") == signature else None


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    s = rng.bit_generator.state
    return {"bit_generator": s["bit_generator"], "state": str(s["state"]["state"]), "inc": str(s["state"]["inc"]),
            "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}


def restore_rng(rng: np.random.Generator, d: dict[str, Any]) -> None:
    rng.bit_generator.state = {"bit_generator": d["bit_generator"],
                               "state": {"state": int(d["state"]), "inc": int(d["inc"])},
                               "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}
