"""Small timing helpers shared by the benchmarks (median of repeats, after a warm-up call)."""

from __future__ import annotations

import statistics
import time


def median_time(fun, repeats: int = 7, number: int = 1) -> float:
    """Median wall time of ``fun()`` in seconds over ``repeats`` runs of ``number`` calls each."""
    fun()  # warm-up: compilation, caches
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fun()
        runs.append((time.perf_counter() - t0) / number)
    return statistics.median(runs)
