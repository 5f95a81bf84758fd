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
