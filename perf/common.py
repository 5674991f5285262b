"""Helpers the benchmarks share (the scripts run as ``python perf/NAME.py``, so this imports as ``common``)."""
from __future__ import annotations

import time


def best_of(fn, n: int = 3, warm: bool = False):
    """(the fastest of ``n`` wall-clock runs of ``fn()`` in seconds, the last run's result); ``warm`` runs it
    once first, untimed (a kernel build, a cache fill)."""
    if warm:
        fn()
    best, out = None, None
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t
        best = dt if best is None or dt < best else best
    return best, out
