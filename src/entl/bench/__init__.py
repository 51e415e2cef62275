"""Benchmarks (``entl bench <name> [--json]``): speed and memory figures, printed as JSON or aligned lines."""

from __future__ import annotations

import time


def best_time(fn, repeats: int, warmup: bool = True) -> float:
    """Best wall time (s) of ``repeats`` calls of ``fn`` — the least disturbed by other load."""
    if warmup:
        fn()  # first calls pick kernels and fill caches
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best
