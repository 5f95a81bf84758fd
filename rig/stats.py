"""The summary statistics every report of errors and latencies uses: mean, median, p95, max."""

from __future__ import annotations

import numpy as np


def summary_stats(values) -> dict[str, float]:
    """mean, median, 95th percentile (linear interpolation) and max; NaN for no values."""
    arr = np.asarray(list(values), dtype=float)
    if arr.size == 0:
        return {"mean": float("nan"), "median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {"mean": float(arr.mean()), "median": float(np.median(arr)),
            "p95": float(np.percentile(arr, 95)), "max": float(arr.max())}


def median(values) -> float:
    """np.median of a 1-D array (NaN for none), without its general machinery: in the pipeline's
    per-region steps that machinery costs more than the partition itself. NaN when any value is."""
    arr = np.asarray(values).ravel()
    n = arr.size
    if n == 0 or np.isnan(arr.sum()):
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(arr, k)[k])
    part = np.partition(arr, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2)
