"""A user's own kernel, source to study: a 7-point 3-D stencil as an SPE program (``stencil.cl``).

This file is both a cellsim plugin (``cellsim --plugin examples/stencil/stencil.py ...`` registers the kernel
for ``calibrate`` and the graph for ``sweep``) and a script (``python examples/stencil/stencil.py``) that
runs the graph for real on PoCL, checks it against numpy and times it on both machines. README.md beside
it walks through every step; copy the folder to start your own.
"""
from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np

from cellsim.errors import CellsimError
from cellsim.graph import TaskGraph
from cellsim.machine import Machine
from cellsim.user import FnSpec, register_graph, register_kernel

HERE = Path(__file__).resolve().parent
C0, C1 = 0.5, 1.0 / 12.0                 # u' = u/2 + (sum of the six neighbours)/12: a smoothing step
PARAMS = struct.pack("<2f", C0, C1) + bytes(8)
FN_STENCIL = 0


def _layout(cells: int):
    """The cost harness's local store for one call on an n x n plane (``cells`` = n^2 floats): the ring of
    four planes, then the output plane. Returns (ls bytes, src offset, dst offset, nbytes, arg)."""
    plane = 4 * cells
    return 5 * plane, 0, 4 * plane, 4 * plane, 0


register_kernel("stencil", HERE / "stencil.cl", [
    FnSpec("stencil", FN_STENCIL, "stencil7", "cell", _layout, sizes=(256, 1024, 576), params=PARAMS,
           description="7-point stencil over one n x n plane (float32, scalar)")])


def reference(u: np.ndarray) -> np.ndarray:
    """numpy's answer, in float32 in the kernel's order of operations; planes 0 and n-1 and every plane's
    x and y edges keep their values."""
    c0, c1 = np.float32(C0), np.float32(C1)
    out = u.copy()
    m = u[1:-1, 1:-1, 1:-1]
    s = (u[1:-1, 1:-1, :-2] + u[1:-1, 1:-1, 2:] + u[1:-1, :-2, 1:-1] + u[1:-1, 2:, 1:-1]
         + u[:-2, 1:-1, 1:-1] + u[2:, 1:-1, 1:-1])
    out[1:-1, 1:-1, 1:-1] = c0 * m + c1 * s
    return out


def stencil_graph(machine: Machine, *, n: int = 64, seed: int = 0):
    """One stencil sweep over an n x n x n float32 grid, its interior z-planes split over the machine's SPEs
    (one task each; sweep ``spes`` to change their number).

    Each task streams its planes through a ring of four local-store slots: plane z + 2 is fetched while
    plane z is computed, and the output planes are double-buffered (put while the next is computed). Every
    plane is fetched once per task (plus two halo planes), so memory traffic is the grid in and out once."""
    if n < 3 or n % 4:
        raise CellsimError(f"stencil: n = {n}: must be at least 4 and a multiple of 4 (16-byte rows)")
    spes = machine.spe.count
    g = TaskGraph(machine, "stencil")
    u = np.random.default_rng(seed).standard_normal((n, n, n)).astype(np.float32)
    src = g.region("u", u)
    dst = g.region("v", u)                          # planes 0 and n - 1 are the boundary: kept as they are
    plane = 4 * n * n
    interior = n - 2
    per = -(-interior // spes)
    for i in range(spes):
        z0, z1 = 1 + i * per, min(n - 1, 1 + (i + 1) * per)
        if z0 >= z1:
            break
        name = f"stencil{i}"
        # The compute step is given the whole ring but reads three of its slots while the fourth fills:
        # the plan's hazard check sees one buffer, so it is off here; the exact PoCL run against numpy
        # (tests/test_example_stencil.py) is what shows the slot is never read early.
        p = g.plan(name, check_hazards=False)
        ring = p.ls.alloc("ring", 4 * plane)
        outs = [p.ls.alloc(f"out{k}", plane) for k in range(2)]

        def fetch(z, slot):
            p.get_span(ring, src, plane, slot, buf_off=slot * plane, src_off=z * plane)

        for k in range(3):                          # planes z0 - 1, z0, z0 + 1 into slots 0, 1, 2
            fetch(z0 - 1 + k, k)
        for k, z in enumerate(range(z0, z1)):
            if z + 2 <= z1:                         # the next iteration's top plane, into the free slot
                fetch(z + 2, (k + 3) % 4)
            p.wait(k % 4, (k + 1) % 4, (k + 2) % 4)
            o = k % 2
            if k >= 2:
                p.wait(4 + o)                       # the put that last used this output buffer
            p.compute(FN_STENCIL, ring, outs[o], 4 * plane, dst_size=plane, units=n * n, arg=k % 4,
                      name="stencil7")
            p.put_span(outs[o], dst, plane, 4 + o, dst_off=z * plane)
        p.wait_all()
        g.spe_task(name, "stencil", p, reads=[src.slice((z0 - 1) * plane, (z1 - z0 + 2) * plane)],
                   writes=[dst.slice(z0 * plane, (z1 - z0) * plane)],
                   params=np.frombuffer(PARAMS, np.uint8))
    return g, {dst: reference(u).view(np.uint8).reshape(-1)}


register_graph("stencil", stencil_graph)


def main(argv=None) -> int:
    """Run it for real, check it, time it on both machines."""
    import argparse

    from cellsim.examples import matches
    from cellsim.machine import graph_machine, load_machine
    from cellsim.runtime import get_device, run_functional
    from cellsim.sim import simulate, summarise
    ap = argparse.ArgumentParser(description="the stencil example: PoCL against numpy, then both machines")
    ap.add_argument("--n", type=int, default=64)
    args = ap.parse_args(argv)
    cell = load_machine("cell-be")
    g, want = stencil_graph(cell, n=args.n)
    res = run_functional(g, get_device())
    exact = matches(res, want)
    print(f"PoCL ({res.device}): {'equals' if exact else 'DIFFERS FROM'} numpy on the {args.n}^3 grid")
    for name in ("cell-be", "opteron280x2"):
        m = load_machine(name)
        gm, _ = stencil_graph(graph_machine(m), n=args.n)
        s = summarise(simulate(gm, m))
        cells = (args.n - 2) ** 3
        print(f"{name:13s} {s['ms_per_frame']:.4f} ms a sweep ({cells / s['ms_per_frame'] / 1e6:.2f} G cells/s), "
              f"bound by {s['bound_by']}")
    return 0 if exact else 1


if __name__ == "__main__":
    sys.exit(main())
