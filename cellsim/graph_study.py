"""The runtime's own graphs (``cellsim.examples``: stream, read, gather, exchange, sgemm) as sweepable
studies: their builders' size arguments are the workload keys, and a point builds the graph for its machine
and simulates it (one phase, ``graph``; ``ms_per_frame`` is the graph's time).

Building a graph (its plans checked command by command in Python) costs far more than simulating it with
the compiled engine, and most points of a sweep change keys the builder never reads (bandwidths,
latencies, clocks). So a point's graph is built against a machine that notes every key the builder reads,
and kept with those keys' values; a later point whose machine has the same values for all of them (and the
same builder arguments) reuses the graph. Which keys matter is found by watching, not declared, so it
cannot go stale; tests/test_sweep_scale.py holds reused graphs to freshly built ones.
"""
from __future__ import annotations

import dataclasses
import inspect
from collections import OrderedDict

from .errors import CellsimError
from .examples import BUILDERS
from .machine import Machine, graph_machine
from .sim.analysis import time_phases


class _Reads:
    """A machine section that notes each key read from it (the graph cache's key)."""
    __slots__ = ("_obj", "_sec", "_log")

    def __init__(self, obj, sec: str, log: dict):
        self._obj, self._sec, self._log = obj, sec, log

    def __getattr__(self, key):
        v = getattr(self._obj, key)
        self._log[(self._sec, key)] = v
        return v


class GraphCache:
    """Graphs by builder arguments and the values of the machine keys their building read."""

    def __init__(self, size: int = 64):
        self.size = size
        self.entries: OrderedDict = OrderedDict()     # (builder args) -> [(reads, graph)], oldest first
        self.hits = self.misses = 0

    def get(self, builder, m: Machine, kw: dict):
        key = tuple(sorted(kw.items()))
        for reads, g in self.entries.get(key, ()):
            if all(getattr(m.sections[s], k) == v for (s, k), v in reads.items()):
                self.hits += 1
                self.entries.move_to_end(key)
                return g
        self.misses += 1
        log: dict = {}
        watched = dataclasses.replace(m, sections={s: _Reads(o, s, log) for s, o in m.sections.items()})
        g, _ = builder(watched, **kw)
        g.machine = m
        self.entries.setdefault(key, []).append((dict(log), g))
        self.entries.move_to_end(key)
        while sum(len(v) for v in self.entries.values()) > self.size:
            oldest = next(iter(self.entries))
            self.entries[oldest].pop(0)
            if not self.entries[oldest]:
                del self.entries[oldest]
        return g


_CACHE = GraphCache()


class GraphStudy:
    phases = ("graph",)
    paper_ms: dict = {}

    def __init__(self, name: str):
        from .user import GRAPHS
        self.name = name
        self.builder = BUILDERS.get(name) or GRAPHS[name]
        sig = inspect.signature(self.builder)
        self.workload_keys = {k: (p.default, f"{name} builder argument")
                              for k, p in sig.parameters.items()
                              if p.kind == p.KEYWORD_ONLY and k not in ("seed", "spes")}
        # ``spes`` is the machine's SPE count (the alias of spe.count), not the builders' task count: a
        # builder left to its default splits the work over every SPE of the point's machine

    def record(self, machine: Machine, opts: dict, progress: bool = True):
        if opts:
            raise CellsimError(f"sweep {self.name}: takes no recording options (got {sorted(opts)})")
        return None

    def describe(self, workload) -> dict:
        return {"graph": self.name, "defaults": {k: v[0] for k, v in self.workload_keys.items()}}

    def workload_defaults(self, workload) -> dict:
        return {}

    def evaluate(self, workload, m: Machine, params: dict) -> list[dict]:
        kw = {}
        for k, v in params.items():
            if not isinstance(v, int) or v <= 0:
                raise CellsimError(f"{self.name}: {k} = {v!r}: expected a positive integer")
            kw[k] = v
        g = _CACHE.get(self.builder, graph_machine(m), kw)
        return [time_phases([("graph", g)], m)]

    def roofline_graphs(self, workload, m: Machine) -> list:
        return [(self.name, self.builder(graph_machine(m))[0])]


def make_app(name: str) -> GraphStudy:
    return GraphStudy(name)
