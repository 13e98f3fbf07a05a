"""Small, vectorised metrics of a closed-loop run (pure numpy)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["count_entries", "finite_or_none", "timing_stats"]


def count_entries(flags: ArrayLike) -> int:
    """Return how often a boolean sequence switches from False to True.

    A run that starts in the True state counts one entry. This counts collisions as events
    (entries into contact), not as the number of samples spent in contact.
    """
    f = np.asarray(flags, dtype=bool).reshape(-1)
    if f.size == 0:
        return 0
    return int(f[0]) + int(np.count_nonzero(f[1:] & ~f[:-1]))


def timing_stats(times_s: ArrayLike) -> dict[str, float | int | None]:
    """Return count, mean, median, 99th percentile and maximum of durations in [s].

    Empty input gives ``None`` for every statistic (JSON-friendly), count 0.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if t.size == 0:
        return {"count": 0, "mean_s": None, "median_s": None, "p99_s": None, "max_s": None}
    return {
        "count": int(t.size),
        "mean_s": float(np.mean(t)),
        "median_s": float(np.median(t)),
        "p99_s": float(np.percentile(t, 99)),
        "max_s": float(np.max(t)),
    }


def finite_or_none(value: float) -> float | None:
    """Return ``value`` when finite, else None (JSON has no inf / NaN)."""
    return float(value) if math.isfinite(value) else None
