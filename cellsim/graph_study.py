"""The runtime's own graphs (``cellsim.examples``: stream, read, gather, exchange, sgemm) as sweepable
studies: their builders' size arguments are the workload keys, and a point builds the graph for its machine
and simulates it (one phase, ``graph``; ``ms_per_frame`` is the graph's time)."""
from __future__ import annotations

import inspect

from .errors import CellsimError
from .examples import BUILDERS
from .machine import Machine, graph_machine
from .sim.analysis import time_phases


class GraphStudy:
    phases = ("graph",)
    paper_ms: dict = {}

    def __init__(self, name: str):
        self.name = name
        self.builder = BUILDERS[name]
        sig = inspect.signature(self.builder)
        self.workload_keys = {k: (p.default, f"{name} builder argument")
                              for k, p in sig.parameters.items()
                              if p.kind == p.KEYWORD_ONLY and k != "seed"}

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
        g, _ = self.builder(graph_machine(m), **kw)
        return [time_phases([("graph", g)], m)]

    def roofline_graphs(self, workload, m: Machine) -> list:
        return [(self.name, self.builder(graph_machine(m))[0])]


def make_app(name: str) -> GraphStudy:
    return GraphStudy(name)
