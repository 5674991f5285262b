"""Subprocess entry point for Oclgrind runs (``python -m cellsim.cost.worker`` reads one JSON job on stdin).

* ``harness``: launch a kernel's ``NAME_cost`` harness without and with its compute call for each layout;
* ``graph``: build one of :mod:`cellsim.examples`'s graphs and run it functionally on this process's
  OpenCL platform (Oclgrind, with its checks on), then say whether the result equals numpy.
"""
from __future__ import annotations

import json
import sys

import numpy as np


def harness_inputs(job: dict):
    """Each run's (local-store bytes, parameter bytes) of a harness job, in order: the function's real
    input (``inputs``) or finite random floats (one generator over the runs). What is counted, so a
    profile's counting key hashes exactly these (``profile.counting_key``)."""
    params = bytes.fromhex(job["params"]) or bytes(16)
    rng = np.random.default_rng(7)
    factory = None
    if job.get("inputs"):
        import importlib
        mod, fn = job["inputs"].split(":")
        factory = getattr(importlib.import_module(mod), fn)
    for run_index, (ls_bytes, *_rest) in enumerate(job["runs"]):
        ls_bytes = -(-ls_bytes // 16) * 16
        if factory is not None:   # real input: the function's own data and parameters
            content, p = factory(job["units"][run_index])
            data = np.zeros(ls_bytes, np.uint8)
            data[:len(content)] = content
            yield data, bytes(p)
        else:
            yield rng.standard_normal(ls_bytes // 4).astype(np.float32).view(np.uint8), params  # finite floats


def harness(job: dict) -> dict:
    from ..runtime.ocl import get_device, register_source
    for name, path in (job.get("user_kernels") or {}).items():   # a user's own kernels, by their files
        register_source(name, path)
    dev = get_device()
    cl = dev.cl
    k = dev.kernel(job["kernel"], f"{job['kernel']}_cost")
    mf = cl.mem_flags
    for (ls_bytes, src_off, dst_off, nbytes, arg), (data, p) in zip(job["runs"], harness_inputs(job)):
        ls_bytes = -(-ls_bytes // 16) * 16
        prm = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.frombuffer(p, np.uint8))
        inp = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=data)
        out = cl.Buffer(dev.ctx, mf.READ_WRITE, ls_bytes)
        for run in (0, 1):
            k(dev.queue, (1,), (1,), inp, out, cl.LocalMemory(ls_bytes), np.int32(ls_bytes), np.int32(job["fn"]),
              np.int32(src_off), np.int32(dst_off), np.int32(nbytes), np.int32(arg), prm, np.int32(run))
            dev.queue.finish()
    return {"ok": True}


def graph(job: dict) -> dict:
    from ..examples import BUILDERS, matches
    from ..machine import load_machine
    from ..runtime import run_functional
    g, want = BUILDERS[job["builder"]](load_machine(job.get("machine", "cell-be")), **job.get("kwargs", {}))
    res = run_functional(g, work_items=job.get("work_items", 4))
    exact = matches(res, want)
    return {"exact": bool(exact), "device": res.device, "tasks": len(g.tasks)}


def treedist(job: dict) -> dict:
    """The tree builder's host kernels on this platform, against numpy, on random bit-plane silhouettes."""
    from ..apps.mocap.silhouette import numerators_packed, weighted_area
    from ..apps.mocap.treedist import TreeDistances
    rng = np.random.default_rng(5)
    P = rng.integers(0, 1 << 63, (40, 5, 36), dtype=np.uint64)
    P[:, 1:] &= P[:, :1]                     # weights only inside the mask
    A = weighted_area(P)
    t = TreeDistances(P, A)
    idx = np.arange(1, 40)
    d = t.dist_one(t.upload_index(idx), idx, 0, A)
    ok1 = np.allclose(d, numerators_packed(P[idx], P[0][None]) / np.maximum(1, A[idx] + A[0]))
    reps = np.array([0, 7, 19])
    best, _ = t.nearest(np.arange(40), reps)
    D = np.stack([numerators_packed(P, P[r][None]) / np.maximum(1, A + A[r]) for r in reps], axis=1)
    return {"exact": bool(ok1 and np.array_equal(best, D.argmin(axis=1))), "device": t.dev.description}


def main() -> int:
    job = json.loads(sys.stdin.read())
    out = {"harness": harness, "graph": graph, "treedist": treedist}[job["type"]](job)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
