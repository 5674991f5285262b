"""The public Python API: the names a user's own script needs, from source to study (docs/API.md lists each
one with its signature and what it does; examples/stencil/ uses them end to end)."""
from __future__ import annotations

from .cost.profile import calibrate_kernel, load_profile
from .examples import matches
from .graph import Cost, HostCall, TaskGraph
from .machine import Machine, graph_machine, load_machine
from .plan import DmaPlan, PeerBuffer
from .runtime import get_device, run_functional
from .sim import make_model, simulate, summarise
from .sweep import Sweep, read_results, run_sweep
from .user import FnSpec, load_plugin, register_graph, register_kernel

from ._names import API

__all__ = list(API)
