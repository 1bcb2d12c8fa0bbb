"""Shared timing helpers of the benchmark scripts (run as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import statistics
import time


def median_time(fn, reps: int) -> float:
    """Median wall time of ``reps`` calls of ``fn`` after one warm-up call (allocations, first touch)."""
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def interleaved_medians(fns: dict, reps: int) -> dict:
    """Median wall time of each function over ``reps`` rounds, one call of each per round (after a
    warm-up call each), so that a changing load on the machine falls on all of them alike."""
    for f in fns.values():
        f()
    ts = {k: [] for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in ts.items()}
