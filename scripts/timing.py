"""Timing for the benchmark scripts: median of repeated calls after a warm-up."""

from __future__ import annotations

import statistics
import time


def median_time(fn, repeat: int = 5):
    """Median wall time (s) of ``repeat`` calls of ``fn`` after one warm-up (numba compiles, caches
    fill), and the last call's result."""
    fn()
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out
