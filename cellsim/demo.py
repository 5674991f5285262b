"""``make demo``: the runtime's graphs run for real and timed on both machines, plus the DMA benchmark."""
from __future__ import annotations

import json
import time
from pathlib import Path


from .bench import bench_dma
from .examples import BUILDERS, matches
from .machine import Machine
from .report import atomic_write, host_times, make_report, write_report
from .runtime import run_functional
from .sim import simulate, summarise
from .trace import write_trace


def demo(out: Path, cell: Machine, pc: Machine) -> int:
    out.mkdir(parents=True, exist_ok=True)
    ok = True
    summary = {}
    for app, build in BUILDERS.items():
        graph, expected = build(cell)
        results = [simulate(graph, m, trace=True) for m in (cell, pc)]
        sims = {r.machine.name: summarise(r) for r in results}
        fr = run_functional(graph)                  # the warm-up: PoCL builds the kernels
        exact = matches(fr, expected)
        ok &= exact
        host = host_times([run_functional(graph).seconds * 1e3 for _ in range(3)])
        host.update({"device": fr.device, "ms_total": host["ms_per_frame"], "warm_up_ms": fr.seconds * 1e3,
                     "launches": fr.launches, "timing": "median of 3 runs after a warm-up run"})
        rep = make_report(app, config={"machine": cell.effective(), "compared": [pc.name]}, machines=[cell, pc],
                          workload=graph.summary(), host=host, simulated=sims, quality={"matches_numpy": exact})
        write_report(out / f"{app}.report.json", rep)
        write_trace(out / f"{app}.trace.json", results, app=app,
                    covers=f"one run of the {app} graph on {cell.name} and {pc.name}")
        summary[app] = {"matches_numpy": exact, "host_ms": round(host["ms_per_frame"], 3),
                        **{n: {"ms": round(s["ms_total"], 4), "bound_by": s["bound_by"]} for n, s in sims.items()}}
        line = "  ".join(f"{n} {s['ms_total']:.4f} ms ({s['bound_by']})" for n, s in sims.items())
        print(f"{app:9s} equals numpy: {exact!s:5s}  host {host['ms_per_frame']:8.2f} ms  simulated: {line}")
    t = time.perf_counter()
    dma = bench_dma(cell, progress=True)
    atomic_write(out / "bench-dma.json", json.dumps(dma, indent=2))
    best = max((r for r in dma["results"] if r["pattern"] == "get"), key=lambda r: r["gbps"])
    lat = {r["source"]: r["ns"] for r in dma["results"] if r["pattern"] == "latency" and r["size"] == 128}
    print(f"bench dma: {len(dma['results'])} points in {time.perf_counter() - t:.1f} s; best get "
          f"{best['gbps']:.2f} GB/s ({best['spes']} SPEs, {best['size']} B, depth {best['depth']}); "
          f"128 B get latency {lat.get('memory', 0):.0f} ns from memory, {lat.get('local-store', 0):.1f} ns from a local store")
    atomic_write(out / "summary.json", json.dumps(summary, indent=2))
    print(f"wrote {out}/: *.report.json, *.trace.json (open in https://ui.perfetto.dev), bench-dma.json")
    return 0 if ok else 1
