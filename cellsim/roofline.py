"""Roofline: each workload's kernels placed under a machine's compute and bandwidth roofs.

A point is one workload graph (``cellsim.examples``): its operations come from the kernels' cost profiles
(flops for floating-point kernels, 8-bit lane operations for integer ones), its bytes are the DMA traffic
between main memory and the local stores in its plans, and its performance is operations over the
simulated time (``--machine cell-be`` / ``opteron280x2``) or over the measured PoCL kernel time on this
machine (``--machine host``), under roofs that are the machine's figures or, for the host, measured now.
"""
from __future__ import annotations

import json
import time
from collections import Counter

import numpy as np

from .cost.issue import classify
from .cost.profile import histogram
from .examples import BUILDERS
from .machine import Machine, load_machine
from .outputs import save_figure
from .plan import Op
from .sim import simulate

# the workloads and sizes the roofline uses (large enough that start-up does not dominate)
WORKLOADS = {"stream": {"nbytes": 8 << 20}, "read": {"nbytes": 8 << 20}, "gather": {},
             "exchange": {}, "sgemm": {"n": 256}}


def graph_ops(graph) -> tuple[float, float, set]:
    """(flops, integer lane-ops, kernel functions used) of a graph's compute steps, from the profiles."""
    flops = intops = 0.0
    used = set()
    from .kernels.registry import FUNCTIONS
    for t in graph.tasks:
        if not t.is_spe:
            continue
        per_fn: Counter = Counter()
        for s in t.plan.steps:
            if s.op == Op.COMPUTE:
                per_fn[s.fn] += s.units
        for fn, units in per_fn.items():
            used.add(f"{t.kernel}.{FUNCTIONS[(t.kernel, fn)].name}")
            for key, n in histogram(t.kernel, fn, units).items():
                c = classify(key)
                op, lanes, nbytes, _ = key
                if c in ("fma", "dfma"):
                    flops += 2 * n * lanes
                elif c in ("fp", "dfp") and op != "fcmp":
                    flops += n * lanes
                elif c in ("int", "shift") and lanes > 1:
                    intops += n * lanes
                elif c.startswith("call:") and lanes > 1:
                    intops += n * lanes
    return flops, intops, used


def memory_bytes(graph) -> int:
    return sum(s.size for t in graph.tasks if t.plan is not None for s in t.plan.dma_steps() if s.peer < 0)


def machine_roofs(m: Machine) -> dict:
    if m.kind == "cell":
        units, clock = m.spe.count, m.clock.core_hz
        return {"bandwidth_gbps": m.memory.bandwidth_bytes_per_s / 1e9,
                "peak_gflops": 8 * clock * units / 1e9,           # R: SPU 4-wide FMA per cycle
                "peak_gops_int8": 16 * clock * units / 1e9,       # one 16-lane even-pipe op per cycle
                "source": "REFERENCES.md figures"}
    units, clock = m.units, m.clock.core_hz
    return {"bandwidth_gbps": m.memory.bandwidth_bytes_per_s_per_socket * m.cores.sockets / 1e9,
            "peak_gflops": m.cores.sp_flops_per_cycle * clock * units / 1e9,
            "peak_gops_int8": 16 * clock * units / 1e9,           # 128-bit packed op as 2 halves on 2 pipes
            "source": "REFERENCES.md figures"}


def host_roofs(dev, nbytes: int = 64 << 20) -> dict:
    """This machine's measured roofs: streaming read (OpenCL, all cores) and float4 mad / uchar16 xor
    throughput of PoCL."""
    cl = dev.cl
    src = """
    __kernel void rd(__global const ulong2 *p, __global ulong2 *out, const int n, const int per) {
        const int g = get_global_id(0); ulong2 acc = 0; const int lo = g * per; const int hi = min(n, lo + per);
        for (int i = lo; i < hi; ++i) acc ^= p[i];
        out[g] = acc; }
    __kernel void peak_fma(__global float4 *out, const int iters) {
        float4 a0 = (float4)(get_global_id(0)), a1 = a0 + 1, a2 = a0 + 2, a3 = a0 + 3, a4 = a0 + 4,
               a5 = a0 + 5, a6 = a0 + 6, a7 = a0 + 7; const float4 b = (float4)(0.999f), c = (float4)(0.001f);
        for (int i = 0; i < iters; ++i) { a0 = mad(a0, b, c); a1 = mad(a1, b, c); a2 = mad(a2, b, c);
            a3 = mad(a3, b, c); a4 = mad(a4, b, c); a5 = mad(a5, b, c); a6 = mad(a6, b, c); a7 = mad(a7, b, c); }
        out[get_global_id(0)] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7; }
    __kernel void peak_xor(__global uchar16 *out, const int iters) {
        uchar16 a0 = (uchar16)(get_global_id(0)), a1 = a0 + (uchar16)1, a2 = a0 + (uchar16)2,
                a3 = a0 + (uchar16)3; const uchar16 k = (uchar16)(0x5a), r = (uchar16)(1);
        for (int i = 0; i < iters; ++i) { a0 = (a0 ^ k) + r; a1 = (a1 ^ k) + r; a2 = (a2 ^ k) + r; a3 = (a3 ^ k) + r; }
        out[get_global_id(0)] = a0 ^ a1 ^ a2 ^ a3; }
    """
    prg = cl.Program(dev.ctx, src).build()
    mf = cl.mem_flags
    a = np.random.default_rng(0).integers(0, 1 << 62, nbytes // 8, dtype=np.int64)
    buf = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
    groups = 64 * max(1, dev.device.max_compute_units)
    out = cl.Buffer(dev.ctx, mf.READ_WRITE, 16 * max(groups, 4096))
    n = nbytes // 16
    rd, fma, ixor = cl.Kernel(prg, "rd"), cl.Kernel(prg, "peak_fma"), cl.Kernel(prg, "peak_xor")

    def best(fn, reps=3):
        fn()
        t = []
        for _ in range(reps):
            s = time.perf_counter()
            fn()
            t.append(time.perf_counter() - s)
        return min(t)

    def run(k, *args, gsize):
        def go():
            k(dev.queue, (gsize,), None, *args)
            dev.queue.finish()
        return go
    t_rd = best(run(rd, buf, out, np.int32(n), np.int32(-(-n // groups)), gsize=groups))
    iters, items = 4096, 4096
    t_fma = best(run(fma, out, np.int32(iters), gsize=items))
    t_int = best(run(ixor, out, np.int32(iters), gsize=items))
    return {"bandwidth_gbps": nbytes / t_rd / 1e9,
            "peak_gflops": items * iters * 8 * 8 / t_fma / 1e9,
            "peak_gops_int8": items * iters * 4 * 16 * 2 / t_int / 1e9,
            "source": f"measured now on {dev.description}"}


def graph_point(name: str, g, seconds: float, roofs: dict) -> dict:
    """One graph under ``roofs``: its operations (flops, else 8-bit lane operations), main-memory bytes,
    intensity and performance over ``seconds``."""
    flops, intops, used = graph_ops(g)
    op = "flop" if flops else "int8-op"
    ops = flops or intops
    nbytes = memory_bytes(g)
    gops = ops / seconds / 1e9 if seconds else 0.0
    peak = roofs["peak_gflops"] if op == "flop" else roofs["peak_gops_int8"]
    ai = ops / nbytes if nbytes else float("inf")
    roof = min(peak, roofs["bandwidth_gbps"] * ai)
    return {"workload": name, "kernels": sorted(used), "op": op, "ops": ops, "bytes": nbytes,
            "intensity": ai, "gops": gops, "roof_gops": roof, "fraction_of_roof": gops / roof if roof else 0.0,
            "bound": "bandwidth" if roofs["bandwidth_gbps"] * ai < peak else "compute"}


def roofline(machine: str, kernel: str | None = None) -> dict:
    cell = load_machine("cell-be")
    host = machine == "host"
    m = None if host else load_machine(machine)
    dev = None
    if host:
        from .runtime import get_device
        dev = get_device()
    roofs = host_roofs(dev) if host else machine_roofs(m)
    points = []
    for name, kw in WORKLOADS.items():
        g, _ = BUILDERS[name](cell, **kw)
        if kernel and not any(t.kernel == kernel for t in g.tasks):
            continue
        if host:
            from .runtime import run_functional
            run_functional(g, dev)  # warm: PoCL compiles work-group functions on first launch
            seconds = min(sum(run_functional(g, dev).launch_seconds) for _ in range(2))
        else:
            seconds = simulate(g, m).makespan_ns / 1e9
        points.append(graph_point(name, g, seconds, roofs))
    return {"machine": machine, "roofs": roofs, "kernels": points}


def plot_roofline(data: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    r = data["roofs"]
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    ais = [p["intensity"] for p in data["kernels"]] or [1.0]
    x = np.logspace(np.log10(min(ais + [0.05]) / 2), np.log10(max(ais + [50]) * 2), 200)
    for peak, label, style in ((r["peak_gflops"], "fp32 peak", "-"), (r["peak_gops_int8"], "int8 peak", "--")):
        ax.loglog(x, np.minimum(peak, r["bandwidth_gbps"] * x), style, color="0.3",
                  label=f"{label} {peak:.0f} G/s, memory {r['bandwidth_gbps']:.1f} GB/s")
    seen: dict = {}
    for p in data["kernels"]:
        color = "tab:red" if p["bound"] == "bandwidth" else "tab:blue"
        ax.loglog([p["intensity"]], [p["gops"]], "o", color=color, ms=8)
        spot = (round(np.log10(p["intensity"]), 1), round(np.log10(max(p["gops"], 1e-9)), 1))
        k = seen[spot] = seen.get(spot, -1) + 1     # stagger labels of points that coincide
        ax.annotate(f"{p['workload']} ({p['op']}) {p['fraction_of_roof']:.0%} of roof",
                    (p["intensity"], p["gops"]), textcoords="offset points", xytext=(8, -4 - 12 * k), fontsize=8)
    ax.set_xlabel("operational intensity (operations per byte of main-memory DMA)")
    ax.set_ylabel("performance (G operations / s)")
    ax.set_title(f"roofline: {data['machine']}  (red: bandwidth-bound, blue: compute-bound)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def to_json(data: dict) -> str:
    return json.dumps(data, indent=2)
