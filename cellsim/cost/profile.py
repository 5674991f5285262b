"""Cost profiles: per-call and per-unit instruction histograms of each kernel function, fitted from counts
at two sizes and checked at a third, stored as JSON beside the kernels (``kernels/profiles/``) and keyed by
the kernel's source hash, so a profile whose kernel changed is refused by name, never silently used.
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import CellsimError
from ..outputs import write_text
from ..runtime.ocl import KERNEL_DIR, kernel_source_hash
from .issue import IssueModel, combine, model_for

PROFILE_DIR = KERNEL_DIR / "profiles"
COUNTED_WITH = "Oclgrind 21.10 + cellsim width plugin (cellsim/cost/counter_plugin.cpp), one work-item"


class StaleProfile(CellsimError):
    """A kernel's source changed after its profile was counted."""


class MissingProfile(CellsimError):
    """No profile for a kernel function the model needs."""


def _rows(c: Counter) -> list:
    return [[*k, round(v, 6)] for k, v in sorted(c.items()) if abs(v) > 1e-9]


def _counter(rows) -> Counter:
    return Counter({(r[0], int(r[1]), int(r[2]), int(r[3])): float(r[4]) for r in rows})


def fit(counts: dict[int, Counter], sizes) -> tuple[Counter, Counter, float]:
    """Linear fit ``count = per_call + per_unit * n`` per instruction key from the first two sizes;
    returns (per_call, per_unit, relative error of the prediction at the third size, worst of the total
    instruction count and the SPU cycles)."""
    n1, n2, n3 = sizes
    c1, c2, c3 = counts[n1], counts[n2], counts[n3]
    per_call, per_unit = Counter(), Counter()
    for k in set(c1) | set(c2):
        b = (c2.get(k, 0) - c1.get(k, 0)) / (n2 - n1)
        per_unit[k] = b
        per_call[k] = c1.get(k, 0) - b * n1
    pred = combine(per_call, per_unit, n3)
    err_n = abs(sum(pred.values()) - sum(c3.values())) / max(1.0, sum(c3.values()))
    spu = model_for("spu")
    got, want = spu.cycles(pred).cycles, spu.cycles(c3).cycles
    err_c = abs(got - want) / max(1.0, want)
    return per_call, per_unit, max(err_n, err_c)


def calibrate_kernel(kernel: str, *, progress=None) -> dict:
    """Count every registered function of ``kernel`` and write its profile; returns the profile."""
    from .counter import count_function
    from ..kernels.registry import functions_of
    specs = functions_of(kernel)
    if not specs:
        raise CellsimError(f"kernel {kernel!r} has no registered compute functions (kernels/registry.py)")
    prof = {"kernel": kernel, "source_hash": kernel_source_hash(kernel), "counted_with": COUNTED_WITH,
            "counting_key": counting_key(kernel), "functions": {}}
    for spec in specs:
        counts = count_function(spec, spec.sizes)
        per_call, per_unit, err = fit(counts, spec.sizes)
        prof["functions"][str(spec.fn)] = {
            "name": spec.name, "unit": spec.unit, "description": spec.description,
            "fit_sizes": list(spec.sizes[:2]), "check_size": spec.sizes[2], "check_error": round(err, 6),
            "per_call": _rows(per_call), "per_unit": _rows(per_unit)}
        if progress:
            progress(spec, err)
    out = profile_path(kernel)
    write_text(out, json.dumps(prof, indent=1) + "\n", now=True)   # staged: an interrupted calibrate keeps the old
    load_profile.cache_clear()
    return prof


@lru_cache(maxsize=None)
def counting_key(kernel: str) -> str:
    """What a profile's counts depend on besides the kernel's source (``source_hash``): for every
    registered function its name, unit, sizes and tolerance, each counted run's layout and the exact
    local-store and parameter bytes it is counted on (``worker.harness_inputs``: the registry's layouts,
    the apps' cost inputs), the counting plugin's source and the counter named in ``COUNTED_WITH``. A
    profile whose key differs was counted on other inputs: ``cellsim calibrate --status`` says so, and the
    suite's recount (tests/test_cost.py) fails. Built on the host, so it needs no Oclgrind."""
    import hashlib
    from .counter import PLUGIN_SRC, harness_job
    from .worker import harness_inputs
    from ..kernels.registry import functions_of
    h = hashlib.sha256(COUNTED_WITH.encode())
    h.update(PLUGIN_SRC.read_bytes())
    for spec in functions_of(kernel):
        job = harness_job(spec, spec.sizes)
        h.update(json.dumps([spec.fn, spec.name, spec.unit, list(spec.sizes), spec.tolerance, job["runs"],
                             job["units"], job["params"], job["inputs"]]).encode())
        for data, params in harness_inputs(job):
            h.update(np.ascontiguousarray(data).tobytes())
            h.update(params)
    return h.hexdigest()[:16]


USED: dict[str, dict] = {}    # kernel -> hashes of each profile this process loaded (reports' provenance)


def file_sha256(p: Path) -> str:
    import hashlib
    return hashlib.sha256(p.read_bytes()).hexdigest()


def profile_path(kernel: str) -> Path:
    """Where ``kernel``'s profile lives: ``kernels/profiles/``, or for a user's kernel a ``profiles/`` folder
    beside its source (so it travels with the user's code)."""
    from ..runtime.ocl import USER_KERNELS
    if kernel in USER_KERNELS:
        return USER_KERNELS[kernel].parent / "profiles" / f"{kernel}.json"
    return PROFILE_DIR / f"{kernel}.json"


def all_profiles() -> dict[str, str]:
    """kernel -> SHA-256 of every cost profile on disk (a study's identity: a recount changes it)."""
    from ..runtime.ocl import USER_KERNELS
    paths = sorted(PROFILE_DIR.glob("*.json")) + [profile_path(k) for k in sorted(USER_KERNELS)]
    return {q.stem: file_sha256(q) for q in paths if q.exists()}


@lru_cache(maxsize=None)
def load_profile(kernel: str) -> dict:
    """``kernel``'s cost profile (per-call and per-unit instruction histograms per function), refused by
    name when missing or counted from another version of the kernel's source."""
    p = profile_path(kernel)
    if not p.exists():
        from ..runtime.ocl import USER_KERNELS
        how = (f"cellsim --plugin YOUR_PLUGIN.py calibrate {kernel}" if kernel in USER_KERNELS
               else f"cellsim calibrate {kernel}")
        raise MissingProfile(f"kernel {kernel!r} has no cost profile ({p}): run `{how}`")
    prof = json.loads(p.read_text())
    USED[kernel] = {"source_hash": prof.get("source_hash"), "profile_sha256": file_sha256(p)}
    now = kernel_source_hash(kernel)
    if prof["source_hash"] != now:
        raise StaleProfile(f"cost profile of kernel {kernel!r} was counted from source {prof['source_hash']}, "
                           f"but kernels/{kernel}.cl (with spe.h) is now {now}: run `cellsim calibrate {kernel}`")
    return prof


def function_profile(kernel: str, fn: int) -> dict:
    prof = load_profile(kernel)
    try:
        return prof["functions"][str(fn)]
    except KeyError:
        raise MissingProfile(f"kernel {kernel!r} profile has no function {fn} "
                             f"(has {sorted(prof['functions'])}): register it and run `cellsim calibrate {kernel}`") from None


@dataclass(frozen=True)
class ProfiledCost:
    """Cycles of one kernel function on one processor: ``max over resources of (a_r + b_r * units)`` plus
    the stalls ``extra_a + extra_b * units``, from the issue model applied to the per-call and per-unit
    histograms separately (each resource's slots are linear in the counts)."""
    kernel: str
    fn: int
    processor: str
    a: tuple
    b: tuple
    extra_a: float = 0.0
    extra_b: float = 0.0

    def cycles(self, units: float) -> float:
        best = 0.0
        for a, b in zip(self.a, self.b):
            c = a + b * units
            if c > best:
                best = c
        return best + self.extra_a + self.extra_b * units


@lru_cache(maxsize=None)
def profiled_cost(kernel: str, fn: int, processor: str) -> ProfiledCost:
    fp = function_profile(kernel, fn)
    model: IssueModel = model_for(processor)
    ra, rb = model.cycles(_counter(fp["per_call"])), model.cycles(_counter(fp["per_unit"]))
    sa, sb = ra.slots, rb.slots
    keys = sorted(set(sa) | set(sb))
    return ProfiledCost(kernel, fn, processor, tuple(sa.get(k, 0.0) for k in keys),
                        tuple(sb.get(k, 0.0) for k in keys), ra.extra, rb.extra)


def histogram(kernel: str, fn: int, units: float) -> Counter:
    fp = function_profile(kernel, fn)
    return combine(_counter(fp["per_call"]), _counter(fp["per_unit"]), units)
