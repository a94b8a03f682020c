"""Statistics of many runs: Wilson intervals, percentiles, empirical CDFs; pure.

Shared by the seed sweep (:mod:`mavform.sweep`) and the campaign report (:mod:`mavform.campaign.summary`).
"""

from __future__ import annotations

import math

import numpy as np

#: the standard normal quantile of a two-sided 95 % interval
Z_95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z_95) -> dict:
    """Wilson score interval of a rate k / n (95 % for the default z): {k, n, rate, lo, hi}; None if n = 0."""
    if n == 0:
        return {"k": k, "n": 0, "rate": None, "lo": None, "hi": None}
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, center - half)
    hi = 1.0 if k == n else min(1.0, center + half)
    return {"k": int(k), "n": int(n), "rate": p, "lo": lo, "hi": hi}


def finite(values) -> np.ndarray:
    """The finite, non-None entries of ``values`` as a float array."""
    return np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)


def distribution(values) -> dict:
    """{count, min, p50, p95, p99, max} of the finite values (None entries when there are none); percentiles
    by numpy's default linear interpolation."""
    v = finite(values)
    if v.size == 0:
        return {"count": 0, "min": None, "p50": None, "p95": None, "p99": None, "max": None}
    p50, p95, p99 = np.percentile(v, [50, 95, 99])
    return {"count": int(v.size), "min": float(v.min()), "p50": float(p50), "p95": float(p95),
            "p99": float(p99), "max": float(v.max())}


def ecdf(values) -> tuple[np.ndarray, np.ndarray]:
    """The empirical CDF of the finite values: sorted x and F(x) = k / n at each."""
    v = np.sort(finite(values))
    return v, np.arange(1, v.size + 1) / max(v.size, 1)
