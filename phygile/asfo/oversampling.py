"""ASFO multipliers (paper, Sec. "Motion Generation", ASFO paragraph).

f_m: number of clips carrying tag m; τ = median({f_m}); ρ_m = min(round(τ / f_m), ρ_max);
per clip r_j = max_{m ∈ φ(x_j)} ρ_m; mirror probability p_mir = min(α (r_j − 1), 1).

Two choices the paper leaves open, made explicit here: ρ_m is floored at 1 (a frequent tag with
τ/f_m < 0.5 would otherwise round to 0 and delete its clips, which oversampling never intends), and
a clip without tags gets r_j = 1. Rounding is half-away-from-zero (⌊·⌉), not Python's banker's rounding.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass


def round_half_up(x: float) -> int:
    return math.floor(x + 0.5)


@dataclass
class ASFOResult:
    tag_freq: dict[str, int]
    tau: float
    rho: dict[str, int]
    r: dict[str, int]  # clip_id -> r_j
    p_mir: dict[str, float]  # clip_id -> p_mir


def tag_frequencies(tags: Mapping[str, Iterable[str]]) -> dict[str, int]:
    """f_m: clips per tag (a tag counts once per clip)."""
    c: Counter[str] = Counter()
    for ts in tags.values():
        c.update(set(ts))
    return dict(sorted(c.items()))


def median(values: list[float]) -> float:
    v = sorted(values)
    n = len(v)
    if n == 0:
        raise ValueError("median of no tag frequencies: no clip has a tag")
    return float(v[n // 2]) if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2.0


def asfo(tags: Mapping[str, Iterable[str]], rho_max: int = 5, alpha: float = 0.25) -> ASFOResult:
    """Compute f_m, τ, ρ_m, r_j and p_mir for clip_id → tag set."""
    if rho_max < 1:
        raise ValueError(f"rho_max must be ≥ 1, got {rho_max}")
    freq = tag_frequencies(tags)
    tau = median(list(freq.values()))
    rho = {m: max(1, min(round_half_up(tau / f), rho_max)) for m, f in freq.items()}
    r = {cid: max((rho[m] for m in set(ts)), default=1) for cid, ts in tags.items()}
    p_mir = {cid: min(alpha * (rj - 1), 1.0) for cid, rj in r.items()}
    return ASFOResult(freq, tau, rho, r, p_mir)


def oversampled_frequencies(tags: Mapping[str, Iterable[str]], r: Mapping[str, int]) -> dict[str, int]:
    """Tag frequency after oversampling: each clip counted r_j times (for the before/after plot)."""
    c: Counter[str] = Counter()
    for cid, ts in tags.items():
        for m in set(ts):
            c[m] += r[cid]
    return dict(sorted(c.items()))
