"""Block-wise z-score normalization of the 262-D features (paper appendix "Block-wise Normalization").

The blocks root angular velocity (0–2), root linear velocity (3–5), root height (6), p_ric (7–42) and
local velocities (217–255) are z-scored with a **per-dimension** mean and std computed over all
training frames; the 6D rotations (43–216, already unit-scale) and the contact flags (256–261) keep
mean 0 / std 1 (identity). std is floored per block at a physical resolution (:data:`STD_FLOORS`: 0.05
rad/s, 0.02 m/s, 1 cm, 1 cm, 0.02 m/s) — a dimension that barely varies in the training data (the pelvis
roll rate of a procedural library) must not turn an ordinary value of real motion into |z| ≈ 10⁵.

``stats.json`` (written atomically with :func:`write_json`)::

    {"layout_version": "g1-262/1", "mean": [262 floats], "std": [262 floats],
     "normalized_dims": [ascending ints], "num_frames": N}
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from phygile.core.io import read_json, write_json
from phygile.features import layout as L

#: per-block std floor (physical units of the block): below it a z-score would amplify sensor-level noise
STD_FLOORS: dict[str, float] = {"root_angvel": 0.05, "root_linvel": 0.02, "root_height": 0.01, "p_ric": 0.01,
                                "local_vel": 0.02}


def std_floor() -> np.ndarray:
    """(262,) the floor of every dimension (1 outside the normalized blocks, which keep std 1)."""
    floor = np.ones(L.DIM)
    for name, value in STD_FLOORS.items():
        floor[L.SLICES[name]] = value
    return floor


@dataclass
class FeatureStats:
    """Per-dimension mean/std (262,), identity outside the normalized blocks."""

    mean: np.ndarray
    std: np.ndarray
    normalized_dims: np.ndarray
    num_frames: int = 0
    layout_version: str = L.LAYOUT_VERSION

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.std = np.asarray(self.std, dtype=np.float64)
        self.normalized_dims = np.asarray(self.normalized_dims, dtype=np.int64)
        if self.mean.shape != (L.DIM,) or self.std.shape != (L.DIM,):
            raise ValueError(f"stats: mean/std must be ({L.DIM},), got {self.mean.shape}, {self.std.shape}")
        if np.any(self.std <= 0):
            raise ValueError("stats: std must be > 0")

    def _cast(self, x: Any) -> tuple[Any, Any]:
        if isinstance(x, np.ndarray):
            return self.mean.astype(x.dtype, copy=False), self.std.astype(x.dtype, copy=False)
        import torch

        if isinstance(x, torch.Tensor):
            mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
            return mean, torch.as_tensor(self.std, dtype=x.dtype, device=x.device)
        raise TypeError(f"expected a numpy array or torch tensor, got {type(x).__name__}")

    def normalize(self, x: Any) -> Any:
        """(x − mean)/std over the last axis (262); numpy arrays or torch tensors."""
        mean, std = self._cast(x)
        return (x - mean) / std

    def denormalize(self, z: Any) -> Any:
        """z·std + mean, inverse of :meth:`normalize`."""
        mean, std = self._cast(z)
        return z * std + mean

    def to_json(self) -> dict[str, Any]:
        return {
            "layout_version": self.layout_version,
            "mean": [float(v) for v in self.mean],
            "std": [float(v) for v in self.std],
            "normalized_dims": [int(v) for v in self.normalized_dims],
            "num_frames": int(self.num_frames),
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FeatureStats:
        d = read_json(path)
        if d.get("layout_version") != L.LAYOUT_VERSION:
            raise ValueError(f"{path}: layout version {d.get('layout_version')!r} != {L.LAYOUT_VERSION!r}")
        return cls(np.array(d["mean"]), np.array(d["std"]), np.array(d["normalized_dims"]),
                   int(d.get("num_frames", 0)), d["layout_version"])


def compute_stats(frames: np.ndarray | Iterable[np.ndarray]) -> FeatureStats:
    """Stats from frames (N, 262) or an iterable of (T_i, 262) chunks (float64 Chan/Welford merge)."""
    chunks = [frames] if isinstance(frames, np.ndarray) else frames
    n, mean, m2 = 0, np.zeros(L.DIM), np.zeros(L.DIM)
    for chunk in chunks:
        x = np.asarray(chunk, dtype=np.float64).reshape(-1, L.DIM)
        k = x.shape[0]
        if k == 0:
            continue
        cm = x.mean(axis=0)
        cm2 = ((x - cm) ** 2).sum(axis=0)
        delta = cm - mean
        tot = n + k
        mean = mean + delta * (k / tot)
        m2 = m2 + cm2 + delta**2 * (n * k / tot)
        n = tot
    if n == 0:
        raise ValueError("compute_stats: no frames")
    mask = L.normalized_mask()
    std = np.maximum(np.sqrt(m2 / n), std_floor())
    return FeatureStats(np.where(mask, mean, 0.0), np.where(mask, std, 1.0), np.flatnonzero(mask), n)
