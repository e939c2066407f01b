"""Summary statistics for the processes' reports, and the CPU time benchmarks measure."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


def summary_stats(values: Sequence[float]) -> dict[str, float | int | None]:
    """p50, p99, max and mean of ``values`` (all None when empty) and their count."""
    if not values:
        return {"p50": None, "p99": None, "max": None, "mean": None, "n": 0}
    arr = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max()), "mean": float(arr.mean()), "n": int(arr.size)}


def cpu_best(work: Callable[[], object], rounds: int) -> float:
    """The least CPU time (s, this process's) that ``work()`` took over ``rounds`` runs (for benchmarks
    on a shared machine, where wall time says more about the neighbours)."""
    best = float("inf")
    for _ in range(rounds):
        started = time.process_time()
        work()
        best = min(best, time.process_time() - started)
    return best
