"""Summary statistics for the processes' reports."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summary_stats(values: Sequence[float]) -> dict[str, float | int | None]:
    """p50, p99, max and mean of ``values`` (all None when empty) and their count."""
    if not values:
        return {"p50": None, "p99": None, "max": None, "mean": None, "n": 0}
    arr = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max()), "mean": float(arr.mean()), "n": int(arr.size)}
