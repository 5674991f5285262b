"""cellsim benchmarks: `make bench` (or `python perf/run.py [--json FILE]`).

Each figure is printed with its ratio to a baseline measured in the same run:

1. simulator throughput: simulated MFC commands per second of host time, for a streaming graph on 8 SPEs
   and for the DMA benchmark suite, with the compiled engine (the default) and the reference engine (pure
   Python, bit-identical: the baseline); also a bare heapq event loop doing one push and one pop per
   command (the floor any pure-Python event simulator pays), and the target of 1,000,000 commands/s;
2. functional streaming through local stores on PoCL: a streaming read (8 SPE work-groups get 32 KB chunks, two 16 KB commands each,
   double-buffered into their local stores and XOR-reduce them) in bytes read per second, and a streaming
   transform (XOR in, put out) in bytes read per second; baseline: this machine's streaming-read bandwidth
   measured now, with numpy (one thread) and with an OpenCL read kernel (all cores), the larger taken as
   the roof.
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import best_of  # noqa: E402
from cellsim.examples import read_graph, stream_graph  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402
from cellsim.runtime import get_device, run_functional  # noqa: E402
from cellsim.sim import simulate  # noqa: E402

TARGET_CMDS = 1_000_000


def heap_floor(n: int) -> float:
    def loop():
        h = []
        for i in range(n):
            heapq.heappush(h, (i * 1.5, i))
            heapq.heappop(h)
    dt, _ = best_of(loop)
    return n / dt


def sim_throughput(cell, engine: str) -> dict:
    os.environ["CELLSIM_ENGINE"] = engine
    g, _ = stream_graph(cell, nbytes=64 << 20, chunk=4096)
    simulate(g, cell)  # plans compiled once (cached on the plans), as in a sweep
    dt, res = best_of(lambda: simulate(g, cell))
    from cellsim.bench import bench_dma
    t = time.perf_counter()
    out = bench_dma(cell)
    bench_dt = time.perf_counter() - t
    bench_cmds = sum(r.get("commands", 0) for r in out["results"])
    return {"engine": engine, "stream_commands": res.commands, "stream_cmds_per_s": res.commands / dt,
            "makespan_ns": res.makespan_ns, "bench_commands": bench_cmds, "bench_cmds_per_s": bench_cmds / bench_dt,
            "heap_floor_cmds_per_s": heap_floor(res.commands)}


def read_roof(dev, nbytes: int) -> dict:
    a = np.random.default_rng(0).integers(0, 1 << 62, nbytes // 8, dtype=np.int64)
    dt_np, _ = best_of(lambda: np.bitwise_xor.reduce(a))
    cl = dev.cl
    src = """__kernel void rd(__global const ulong2 *p, __global ulong2 *out, const int n, const int per) {
        const int g = get_global_id(0); ulong2 acc = 0; const int lo = g * per;
        const int hi = min(n, lo + per);
        for (int i = lo; i < hi; ++i) acc ^= p[i];
        out[g] = acc; }"""
    prg = cl.Program(dev.ctx, src).build()
    k = cl.Kernel(prg, "rd")
    mf = cl.mem_flags
    buf = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
    groups = 64 * max(1, dev.device.max_compute_units)
    out = cl.Buffer(dev.ctx, mf.WRITE_ONLY, 16 * groups)
    n = nbytes // 16
    per = -(-n // groups)

    def run():
        k(dev.queue, (groups,), None, buf, out, np.int32(n), np.int32(per))
        dev.queue.finish()
    run()
    dt_cl, _ = best_of(run)
    return {"numpy_gbps": nbytes / dt_np / 1e9, "opencl_gbps": nbytes / dt_cl / 1e9}


def functional_stream(cell, dev, nbytes: int, build=stream_graph, chunk: int = 16384) -> dict:
    g, want = build(cell, nbytes=nbytes, chunk=chunk)
    res = run_functional(g, dev)
    (dst, expected), = want.items()
    assert np.array_equal(res.read(dst), expected), "functional stream result differs from numpy"
    dt, res = best_of(lambda: run_functional(g, dev))
    kernel_s = min(res.launch_seconds)
    return {"bytes": nbytes, "end_to_end_gbps": nbytes / dt / 1e9, "kernel_gbps": nbytes / kernel_s / 1e9}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--mbytes", type=int, default=128, help="streaming size in MB (default 128)")
    args = ap.parse_args()
    cell = load_machine("cell-be")
    dev = get_device()
    print(f"host: {os.cpu_count()} CPUs, OpenCL device {dev.description}")
    ref = sim_throughput(cell, "python")
    s = sim_throughput(cell, "compiled")
    os.environ.pop("CELLSIM_ENGINE")
    assert s["makespan_ns"] == ref["makespan_ns"], "the engines must agree"
    for r in (ref, s):
        print(f"simulator ({r['engine']} engine), streaming graph: {r['stream_commands']} commands, "
              f"{r['stream_cmds_per_s']:,.0f} commands/s = {r['stream_cmds_per_s'] / TARGET_CMDS:.2f}x the "
              f"1,000,000 target, {r['stream_cmds_per_s'] / r['heap_floor_cmds_per_s']:.2f}x a bare heapq loop "
              f"({r['heap_floor_cmds_per_s']:,.0f}/s)")
        print(f"simulator ({r['engine']} engine), bench dma suite: {r['bench_commands']} commands (graph building "
              f"included), {r['bench_cmds_per_s']:,.0f} commands/s = {r['bench_cmds_per_s'] / TARGET_CMDS:.2f}x target")
    print(f"compiled engine against the reference: streaming {s['stream_cmds_per_s'] / ref['stream_cmds_per_s']:.1f}x, "
          f"DMA suite {s['bench_cmds_per_s'] / ref['bench_cmds_per_s']:.1f}x")
    nbytes = args.mbytes << 20
    roof = read_roof(dev, nbytes)
    f = functional_stream(cell, dev, nbytes, read_graph, chunk=32768)
    x = functional_stream(cell, dev, nbytes, stream_graph)
    top = max(roof["numpy_gbps"], roof["opencl_gbps"])
    print(f"streaming-read roof (this machine, now): numpy {roof['numpy_gbps']:.2f} GB/s, "
          f"OpenCL {roof['opencl_gbps']:.2f} GB/s")
    print(f"functional streaming read through local stores: {f['kernel_gbps']:.2f} GB/s "
          f"= {f['kernel_gbps'] / top:.2f}x the roof (target >= 0.5x)")
    print(f"functional streaming transform (read + write): {x['kernel_gbps']:.2f} GB/s read "
          f"= {x['kernel_gbps'] / top:.2f}x the read roof (it also writes as many bytes)")
    print(f"end to end incl. building the arena, upload and download: read {f['end_to_end_gbps']:.2f} GB/s, "
          f"transform {x['end_to_end_gbps']:.2f} GB/s")
    if args.json:
        Path(args.json).write_text(json.dumps({"sim": s, "sim_reference": ref, "roof": roof, "functional_read": f,
                                               "functional_transform": x}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
