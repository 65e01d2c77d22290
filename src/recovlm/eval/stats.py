"""Means with 95% confidence intervals: Wilson for rates, percentile bootstrap otherwise.

Ten episodes per cell (the paper's protocol) give wide intervals; we print them so nobody reads
a 0.1 difference as a result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

RATE_METRICS = {"success", "detection", "analysis", "planning", "false_alarm", "recovered",
                "agreement", "failure_injected"}


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_ci(values: Sequence[float], resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    x = np.asarray(values, float)
    if x.size == 0:
        return (math.nan, math.nan)
    if x.size == 1 or np.all(x == x[0]):
        return (float(x[0]), float(x[0]))
    rng = np.random.default_rng(seed)
    means = rng.choice(x, size=(resamples, x.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return (float(lo), float(hi))


def summarize_metric(name: str, values: Sequence[float]) -> dict:
    """``{"mean", "ci95", "n"}`` (plus ``"count"`` of successes for rates)."""
    vals = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    n = len(vals)
    mean = float(np.mean(vals)) if n else math.nan
    if name in RATE_METRICS:
        k = int(round(sum(vals)))
        return {"mean": mean, "ci95": list(wilson(k, n)), "n": n, "count": k}
    return {"mean": mean, "ci95": list(bootstrap_ci(vals)), "n": n}
