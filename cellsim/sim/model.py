"""The timed machine models: the same task graph and DMA plans, executed on a simulated Cell or SMP.

The shared scheduler and plan interpreter are in ``interpreter.py``; the Cell's bus and memory side (MFC,
EIB, MIC, XDR) in ``cell.py``; the PC's in ``smp.py``. This module picks the model for a machine.
"""
from __future__ import annotations

from ..graph import TaskGraph
from ..machine import Machine
from .cell import CellModel
from .interpreter import PlanMachine, SimResult, WorkerStats
from .smp import SmpModel

__all__ = ["CellModel", "PlanMachine", "SimResult", "SmpModel", "WorkerStats", "make_model", "simulate"]


def make_model(machine: Machine, *, trace: bool = False, engine: str | None = None) -> PlanMachine:
    """The timed model of ``machine``; ``engine`` "compiled" (the default when built) or "python" (the
    reference engine, bit-identical and slower: ``interpreter.default_engine``)."""
    if machine.kind == "cell":
        return CellModel(machine, trace=trace, engine=engine)
    if machine.kind == "smp":
        return SmpModel(machine, trace=trace, engine=engine)
    raise ValueError(f"machine {machine.name!r}: no timed model for kind {machine.kind!r}")


def simulate(graph: TaskGraph, machine: Machine | None = None, *, trace: bool = False,
             engine: str | None = None) -> SimResult:
    """Time ``graph`` on ``machine`` (default: the machine the graph's plans were built for)."""
    return make_model(machine or graph.machine, trace=trace, engine=engine).run(graph)
