"""Timed execution: a discrete-event model of the machine running the same task graph and DMA plans."""
from .analysis import summarise
from .model import CellModel, SimResult, SmpModel, make_model, simulate

__all__ = ["CellModel", "SimResult", "SmpModel", "make_model", "simulate", "summarise"]
