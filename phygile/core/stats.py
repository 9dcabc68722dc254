"""Statistics shared by the evaluation tables."""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """(low, high) Wilson score interval of a binomial proportion ``successes / n`` (95 % for ``z`` = 1.96).

    Wilson (1927): unlike the normal approximation it stays inside [0, 1] and keeps its coverage at the small
    counts and rates near 0 or 1 of this project's tables (33 test clips, 32 prompts, levels of 1–8 clips);
    ``n`` = 0 gives the uninformative (0, 1)."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def percent_interval(successes: int, n: int) -> str:
    """``"21.2 (10.7–37.8)"``: the rate and its Wilson 95 % interval, in percent (table cells)."""
    lo, hi = wilson_interval(successes, n)
    rate = 100 * successes / n if n else 0.0
    return f"{rate:.1f} ({100 * lo:.1f}–{100 * hi:.1f})"
