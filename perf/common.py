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


class CpuUse:
    """The CPU a stretch of work used, from Linux's /proc (zeros elsewhere): this process's and others'
    (``pids``) user and system seconds, and the machine's cores busy and stolen (by the hypervisor) over
    the stretch. A slow spell on a shared host shows as the same work taking more CPU seconds, not as
    steal. ``start()``, then ``stop()`` gives {"self": s, pid: s, "busy": cores, "steal": cores}."""

    def __init__(self, pids=()):
        self.pids = list(pids)

    @staticmethod
    def _stat():
        try:
            with open("/proc/stat") as f:
                return [int(x) for x in f.readline().split()[1:9]]
        except OSError:
            return [0] * 8

    @staticmethod
    def _proc(pid):
        import os
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return 0.0

    def start(self):
        self._t0 = (time.process_time(), [self._proc(p) for p in self.pids], self._stat())
        return self

    def stop(self) -> dict:
        import os
        c0, p0, s0 = self._t0
        s1 = self._stat()
        d = [b - a for a, b in zip(s0, s1)]
        total = sum(d) or 1
        cores = os.cpu_count() or 1
        out = {"self": time.process_time() - c0, "busy": (total - d[3] - d[4]) / total * cores,
               "steal": d[7] / total * cores}
        for p, a in zip(self.pids, p0):
            out[p] = self._proc(p) - a
        return out
