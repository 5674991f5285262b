"""A user's own kernels and graphs: registered from a plugin file, then run, counted, timed and swept like
cellsim's own (docs/API.md; the worked example is examples/stencil/).

A plugin is a Python file that calls :func:`register_kernel` (an SPE program in OpenCL C against ``spe.h``
and its compute functions, for ``cellsim calibrate``) and :func:`register_graph` (a builder of task graphs,
for ``cellsim sweep``). The CLI loads it with ``cellsim --plugin FILE ...`` (or ``$CELLSIM_PLUGINS``, paths
separated by ``:``); a sweep loads it on every Dask worker too, and records it in the study's identity.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

from .errors import CellsimError
from .kernels.registry import FnSpec   # re-exported: a compute function's counting recipe

__all__ = ["FnSpec", "load_plugin", "load_plugins", "plugins", "register_graph", "register_kernel"]

GRAPHS: dict[str, Callable] = {}      # name -> builder(machine, **keys) -> (graph, expected)
_LOADED: dict[str, str] = {}          # plugin path -> SHA-256 of its bytes


def register_kernel(name: str, source: str | Path, functions: Sequence[FnSpec] = ()) -> Path:
    """Make ``source`` (an ``.cl`` file ending in ``SPE_KERNEL(name)``) kernel ``name``: task graphs name it in
    ``spe_task(..., kernel=name)``, ``run_functional`` builds it on PoCL, and ``cellsim calibrate name``
    counts each of ``functions`` with Oclgrind into ``profiles/name.json`` beside the source."""
    from .kernels.registry import FUNCTIONS
    from .runtime.ocl import register_source
    path = register_source(name, source)
    for spec in functions:
        if spec.kernel != name:
            raise CellsimError(f"register_kernel({name!r}): function {spec.name!r} names kernel {spec.kernel!r}")
        FUNCTIONS[(name, spec.fn)] = spec
    return path


def register_graph(name: str, builder: Callable) -> None:
    """Make ``builder`` (``builder(machine, *, key=default, ...) -> (graph, expected)``, like
    ``cellsim.examples``'s) sweepable as ``cellsim sweep name``: its keyword-only arguments are the workload
    keys, every machine key works as for cellsim's own graphs."""
    GRAPHS[name] = builder      # (a name cellsim's own studies use is refused when the sweep loads it)


def load_plugin(path: str | Path) -> None:
    """Import a plugin file once (by its resolved path)."""
    p = Path(path).resolve()
    if str(p) in _LOADED:
        return
    if not p.is_file():
        raise CellsimError(f"--plugin {path}: no such file")
    spec = importlib.util.spec_from_file_location(f"cellsim_plugin_{hashlib.sha1(str(p).encode()).hexdigest()[:8]}", p)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    try:
        spec.loader.exec_module(mod)
    except CellsimError:
        raise
    except Exception as e:  # noqa: BLE001 -- a user's file: say which and why, in one line
        raise CellsimError(f"--plugin {path}: {type(e).__name__}: {e}") from None
    _LOADED[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()


def load_plugins(paths: Sequence[str | Path] = ()) -> None:
    """The given plugins and those in ``$CELLSIM_PLUGINS``."""
    env = [x for x in os.environ.get("CELLSIM_PLUGINS", "").split(":") if x]
    for p in [*env, *paths]:
        load_plugin(p)


def plugins() -> dict[str, str]:
    """Loaded plugin files -> SHA-256 (a study's identity)."""
    return dict(_LOADED)
