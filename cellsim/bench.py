"""Microbenchmarks, built as task graphs on the runtime and timed by the machine model.

DMA patterns (``cellsim bench dma``):

* ``get`` / ``put``: each of ``spes`` SPEs moves ``commands`` transfers of ``size`` bytes between main
  memory and its local store, keeping at most ``depth`` outstanding (tag per slot, wait on the oldest);
* ``ls-ls``: ``pairs`` SPE pairs, each consumer getting from its producer's local store;
* ``exchange``: ``pairs`` SPE pairs, each SPE getting from the other's local store at the same time;
* ``fan-out``: ``spes`` SPEs all getting from SPE0's local store;
* ``hotspot``: ``spes`` SPEs all putting into SPE0's local store;
* ``latency``: one get of 16 B .. 16 KB, from memory and from another local store.

``gbps`` is bytes moved over the SPE tasks' span (first SPE start to last SPE end: the PPE's dispatch and
completion mailboxes are not DMA time); ``ns`` is that span per command on one SPE (for ``latency``: the
command's issue-to-completion time). Each point carries ``peak_gbps`` (for ``latency``, ``floor_ns``) and
``bound``: the physical limit the figure cannot beat and the resource that sets it.
"""
from __future__ import annotations

from typing import Iterator

from .errors import CellsimError
from .graph import Cost, TaskGraph
from .machine import Machine
from .plan import PeerBuffer
from .sim import simulate

NO_COMPUTE = {"spu": Cost(), "ppu": Cost(), "k8": Cost()}
SIZES = [128 << k for k in range(8)]        # 128 B .. 16 KB
LATENCY_SIZES = [16 << k for k in range(11)]   # 16 B .. 16 KB
SPE_COUNTS = [1, 2, 4, 6, 8]
DEPTHS = [1, 16]


def _require_cell(m: Machine) -> None:
    if m.kind != "cell":
        raise CellsimError(f"bench dma measures MFC transfers; machine {m.name!r} is a {m.kind} machine with no "
                           f"MFC. Use a cell machine (cell-be or a file of kind 'cell')")


def _stream_task(g: TaskGraph, name: str, spe: int, *, size: int, depth: int, commands: int,
                 far, put: bool, far_base: int = 0) -> None:
    """One SPE moving ``commands`` transfers of ``size`` bytes with at most ``depth`` in flight."""
    p = g.plan(name, check_hazards=False)  # contents are discarded: slots may share a buffer
    fit = (p.ls.capacity - p.ls.reserved) // size
    bufs = [p.ls.alloc(f"slot{i}", size) for i in range(max(1, min(depth, fit)))]
    peer = isinstance(far, PeerBuffer)
    span = far.buffer.size if peer else far.size
    move = p.put if put else p.get
    for c in range(commands):
        slot = c % depth
        if c >= depth:
            p.wait(slot)
        off = ((0 if peer else far_base) + c * size) % span
        move(bufs[slot % len(bufs)], far, size, slot, **({"dst_off": off} if put else {"src_off": off}))
    p.wait_all()
    regions = {} if peer else ({"writes": [far]} if put else {"reads": [far]})
    g.spe_task(name, "stream", p, cost=NO_COMPUTE, spe=spe, **regions)


def _port_gbps(m: Machine) -> float:
    return m.eib.port_bytes_per_bus_cycle * m.clock.bus_hz / 1e9


def _command_bus_gbps(m: Machine) -> float:
    """The address concentrator's limit: one request (at most one packet) per ``command_bus_cycles_per_request``."""
    return m.eib.packet_bytes * m.clock.bus_hz / m.eib.command_bus_cycles_per_request / 1e9


def _peak(m: Machine, pattern: str, spes: int) -> tuple[float, str]:
    """The physical peak a pattern's bandwidth is bounded by, and what sets it."""
    port, cmd = _port_gbps(m), _command_bus_gbps(m)
    mem = m.memory.bandwidth_bytes_per_s / 1e9
    if pattern in ("get", "put"):
        bounds = {"SPE ports": spes * port, "XDR": mem, "command bus": cmd}
    elif pattern == "ls-ls":
        bounds = {"SPE ports": (spes // 2) * port, "command bus": cmd}
    elif pattern == "exchange":
        bounds = {"SPE ports": spes * port, "command bus": cmd}
    elif pattern == "fan-out":
        bounds = {"SPE0 out port": port, "command bus": cmd}
    else:  # hotspot
        bounds = {"SPE0 in port": port, "command bus": cmd}
    name = min(bounds, key=bounds.get)
    return bounds[name], name


def _point(m: Machine, g: TaskGraph, pattern: str, spes: int, size: int, depth: int, commands: int,
           per_spe: bool = True) -> dict:
    res = simulate(g, m)
    spe = [r for r in res.tasks if r["unit"] != "PPE"]
    ns = max(r["end"] for r in spe) - min(r["start"] for r in spe)
    peak, bound = _peak(m, pattern, spes)
    return {"pattern": pattern, "spes": spes, "size": size, "depth": depth,
            "gbps": res.bytes_moved / ns if ns else 0.0, "peak_gbps": peak, "bound": bound,
            "ns": ns / commands if per_spe else ns, "commands": res.commands}


def memory_point(m: Machine, pattern: str, spes: int, size: int, depth: int, commands: int = 64) -> dict:
    g = TaskGraph(m, f"{pattern}-{spes}x{size}-d{depth}")
    for s in range(spes):     # a region each: puts into one shared region would be ordered one after another
        region = g.region(f"buf{s}", nbytes=commands * size)
        _stream_task(g, f"{pattern}{s}", s, size=size, depth=depth, commands=commands, far=region,
                     put=pattern == "put")
    return _point(m, g, pattern, spes, size, depth, commands)


def _peer_block(g: TaskGraph, m: Machine, name: str, size: int, cap: int = 64 << 10):
    return g.local_store(name).alloc("block", min(m.ls_data_bytes // 2, max(size, cap)))


def ls_ls_point(m: Machine, pairs: int, size: int, depth: int = 16, commands: int = 64) -> dict:
    g = TaskGraph(m, f"ls-ls-{pairs}x{size}")
    for i in range(pairs):
        _stream_task(g, f"pair{i}", 2 * i, size=size, depth=depth, commands=commands,
                     far=PeerBuffer(2 * i + 1, _peer_block(g, m, f"src{i}", size)), put=False)
    return _point(m, g, "ls-ls", 2 * pairs, size, depth, commands)


def exchange_point(m: Machine, pairs: int, size: int, depth: int = 16, commands: int = 64) -> dict:
    """Pairs (2i, 2i+1) each getting from the other's local store at once: both directions of every port."""
    g = TaskGraph(m, f"exchange-{pairs}x{size}")
    for i in range(pairs):
        a, b = 2 * i, 2 * i + 1
        for me, other in ((a, b), (b, a)):
            _stream_task(g, f"x{me}", me, size=size, depth=depth, commands=commands,
                         far=PeerBuffer(other, _peer_block(g, m, f"src{me}", size, 32 << 10)), put=False)
    return _point(m, g, "exchange", 2 * pairs, size, depth, commands)


def fan_out_point(m: Machine, readers: int, size: int, depth: int = 16, commands: int = 64) -> dict:
    """``readers`` SPEs all getting from SPE0's local store."""
    g = TaskGraph(m, f"fan-out-{readers}x{size}")
    block = _peer_block(g, m, "source", size)
    for s in range(1, readers + 1):
        _stream_task(g, f"reader{s}", s, size=size, depth=depth, commands=commands,
                     far=PeerBuffer(0, block), put=False)
    return _point(m, g, "fan-out", readers, size, depth, commands)


def hotspot_point(m: Machine, writers: int, size: int, depth: int = 16, commands: int = 64) -> dict:
    g = TaskGraph(m, f"hotspot-{writers}x{size}")
    target = g.local_store("target").alloc("inbox", min(m.ls_data_bytes, 128 << 10))
    for s in range(1, writers + 1):
        _stream_task(g, f"writer{s}", s, size=size, depth=depth, commands=commands,
                     far=PeerBuffer(0, target), put=True)
    return _point(m, g, "hotspot", writers, size, depth, commands)


def latency_point(m: Machine, source: str, size: int) -> dict:
    """One get of ``size`` bytes into SPE0, from memory or from SPE1's local store: issue to completion."""
    g = TaskGraph(m, f"latency-{source}-{size}")
    far = g.region("buf", nbytes=max(4096, size)) if source == "memory" else \
        PeerBuffer(1, g.local_store("peer").alloc("block", max(4096, size)))
    _stream_task(g, "lat", 0, size=size, depth=1, commands=1, far=far, put=False)
    res = simulate(g, m, trace=True)
    (_w, _slot, _name, _issue, dur, _size, _op), = res.trace["dma"]
    return {"pattern": "latency", "source": source, "spes": 1, "size": size, "depth": 1, "ns": dur,
            "gbps": size / dur, "floor_ns": size / _port_gbps(m), "bound": "SPE0 in port (wire time)",
            "commands": 1}


def latency_points(m: Machine, sizes=(128,)) -> list[dict]:
    sources = ["memory"] + (["local-store"] if m.spe.count >= 2 else [])
    return [latency_point(m, src, size) for src in sources for size in sizes]


def dma_points(m: Machine, quick: bool = False) -> Iterator[tuple[str, callable]]:
    """(label, thunk) for every point, so the caller can show progress."""
    _require_cell(m)
    sizes = SIZES[::3] + [SIZES[-1]] if quick else SIZES
    counts = [c for c in SPE_COUNTS if c <= m.spe.count]
    for pattern in ("get", "put"):
        for spes in counts:
            for depth in DEPTHS:
                for size in sizes:
                    yield (f"{pattern} {spes} SPE {size} B d{depth}",
                           lambda pattern=pattern, spes=spes, size=size, depth=depth:
                           memory_point(m, pattern, spes, size, depth))
    for pairs in range(1, min(4, m.spe.count // 2) + 1):
        for size in sizes:
            yield (f"ls-ls {pairs} pairs {size} B", lambda pairs=pairs, size=size: ls_ls_point(m, pairs, size))
            yield (f"exchange {pairs} pairs {size} B",
                   lambda pairs=pairs, size=size: exchange_point(m, pairs, size))
    for readers in range(1, m.spe.count):
        for size in (128, 16384):
            yield (f"fan-out SPE0 -> {readers} {size} B", lambda r=readers, size=size: fan_out_point(m, r, size))
    for writers in sorted({w for w in (1, 2, 4, m.spe.count - 1) if 1 <= w < m.spe.count}):
        yield (f"hotspot {writers} -> SPE0", lambda w=writers: hotspot_point(m, w, 16384))
    lat = LATENCY_SIZES[::2] if quick else LATENCY_SIZES
    yield ("latency", lambda: latency_points(m, lat))


def bench_dma(m: Machine, *, quick: bool = False, progress: bool = False) -> dict:
    points = list(dma_points(m, quick))
    results = []
    it = points
    if progress:
        from tqdm import tqdm
        it = tqdm(points, desc="bench dma", unit="pt", leave=False)
    for _label, thunk in it:
        r = thunk()
        results.extend(r if isinstance(r, list) else [r])
    return {"machine": m.name, "results": results}


# ------------------------------------------------------------------------------------------ SPU micro
# (name, micro.cl function, what it measures, SPU model key); the kernels are SPU-style OpenCL, counted by
# Oclgrind like every kernel and costed by the SPU issue model
SPU_BENCHES = [
    ("sp-fma", 0, "single-precision FMA throughput: 16 float4 mad chains", "spu"),
    ("dp-fma", 3, "double-precision FMA throughput: 16 double2 mad chains (the whole SPU stalls 6 cycles "
                  "after each DP instruction)", "spu"),
    ("dual-issue", 4, "8 shuffles (odd pipe) feeding 8 float4 mad chains (even pipe)", "spu"),
    ("branch-hinted", 5, "a branch taken every fourth quadword, each site hinted its majority way", "spu"),
    ("branch-unhinted", 5, "the same code with no hints: every taken branch mispredicts", "spu-nohint"),
]
SPU_BYTES = 64 << 10


def _spu_graph(m: Machine, fn: int, spes: int):
    """Each of ``spes`` SPEs gets the same 64 KB of input (floats in [0.25, 0.75], doubles for DP), runs
    ``micro`` function ``fn`` over it and puts its result back to a region of its own."""
    import numpy as np
    from .kernels.registry import FUNCTIONS
    ls_bytes, src_off, dst_off, nbytes, arg = FUNCTIONS[("micro", fn)].layout(SPU_BYTES)
    g = TaskGraph(m, f"spu-micro{fn}-{spes}")
    rng = np.random.default_rng(fn)
    data = rng.uniform(0.25, 0.75, SPU_BYTES // 8) if fn == 3 else \
        rng.uniform(0.25, 0.75, SPU_BYTES // 4).astype(np.float32)
    src = g.region("in", data)
    outs = []
    for s in range(spes):
        out = g.region(f"out{s}", nbytes=ls_bytes - dst_off)
        p = g.plan(f"micro{s}")
        a = p.ls.alloc("in", SPU_BYTES)
        b = p.ls.alloc("out", ls_bytes - dst_off)
        p.get_span(a, src, SPU_BYTES, 0)
        p.wait(0)
        p.compute(fn, a, b, nbytes, dst_size=b.size, arg=arg)
        p.put_span(b, out, b.size, 1)
        p.wait(1)
        g.spe_task(f"micro{s}", "micro", p, reads=[src], writes=[out], spe=s)
        outs.append(out)
    return g, src, outs


def spu_point(m: Machine, name: str, fn: int, processor: str, spes: int) -> dict:
    """One SPU microbenchmark on ``spes`` SPEs: each gets 64 KB of input, runs the kernel over it and puts
    its result back; timed by the machine model with the kernel's counted cost."""
    from .cost.issue import model_for
    from .cost.profile import histogram
    from .sim import make_model
    g, _, _ = _spu_graph(m, fn, spes)
    model = make_model(m)
    model.processor = processor       # the SPU issue model the compute steps are costed by
    res = model.run(g)
    compute_ns = max(w.compute_ns for w in res.workers[:spes])
    hist = histogram("micro", fn, SPU_BYTES)
    r = model_for(processor).cycles(hist)
    hz = m.clock.core_hz
    # R: SPU peak 8 SP flops a cycle; DP 4 flops per 7 cycles (a 2-wide FMA, then the 6-cycle stall)
    peak = {"dp-fma": 4 / 7 * hz / 1e9}.get(name, 8 * hz / 1e9)
    misses = hist.get(("branch.miss" if processor == "spu" else "branch.taken", 1, 0, 0), 0)
    return {"bench": name, "spes": spes, "cycles": r.cycles, "bound": r.bound, "ipc": r.instructions / r.cycles,
            "peak_ipc": 2.0, "gflops": r.flops * spes / compute_ns, "peak_gflops": peak * spes,
            "mispredicts": misses, "penalty_cycles": r.extra, "ms": res.makespan_ns / 1e6,
            "compute_ms": compute_ns / 1e6}


def bench_spu(m: Machine, *, spes=(1, 2, 4, 8), progress: bool = False) -> dict:
    """``cellsim bench spu``: each SPU microbenchmark on 1..8 SPEs (at most the machine's count)."""
    if m.kind != "cell":
        raise CellsimError(f"bench spu measures SPU kernels; machine {m.name!r} is a {m.kind} machine. "
                           f"Use a cell machine")
    todo = [(b, n) for b in SPU_BENCHES for n in spes if n <= m.spe.count]
    it = todo
    if progress:
        from tqdm import tqdm
        it = tqdm(todo, desc="bench spu", unit="pt", leave=False)
    results = [spu_point(m, name, fn, proc, n) for (name, fn, _what, proc), n in it]
    return {"machine": m.name, "benches": {name: what for name, _fn, what, _p in SPU_BENCHES}, "results": results}


def peak_gflops(m: Machine, units: int) -> float:
    """Single-precision peak of ``units`` workers (R: SPU 8 flops/cycle; PC 4 flops/cycle per core)."""
    per = 8 if m.kind == "cell" else m.cores.sp_flops_per_cycle
    return per * m.clock.core_hz * units / 1e9


def with_units(m: Machine, units: int) -> Machine:
    """``m`` cut down to ``units`` workers (an SMP keeps one socket for one core)."""
    if m.kind == "cell":
        return m if units == m.spe.count else m.with_overrides({"spe.count": units})
    if units == m.units:
        return m
    if units == 1:
        return m.with_overrides({"cores.sockets": 1, "cores.cores_per_socket": 1})
    per = m.cores.cores_per_socket
    if units % per:
        raise CellsimError(f"{m.name}: {units} cores is not a whole number of {per}-core sockets")
    return m.with_overrides({"cores.sockets": units // per})


def bench_sgemm(m: Machine, *, sizes=(256, 512), progress: bool = False) -> dict:
    """Predicted GFLOPS of the SPU-style sgemm (``examples.sgemm_graph``) on 1 and all workers of ``m``."""
    from .examples import sgemm_graph
    from .machine import load_machine
    from .sim import summarise
    builder = m if m.kind == "cell" else load_machine("cell-be")  # plans need a Cell; timed on ``m``
    results = []
    todo = [(n, u) for n in sizes for u in sorted({1, m.units})]
    it = todo
    if progress:
        from tqdm import tqdm
        it = tqdm(todo, desc="bench sgemm", unit="pt", leave=False)
    graphs = {}
    for n, units in it:
        if n not in graphs:
            graphs[n] = sgemm_graph(builder, n=n)[0]
        mu = with_units(m, units)
        s = summarise(simulate(graphs[n], mu))
        gflops = 2 * n ** 3 / (s["ms_total"] * 1e6)
        results.append({"units": units, "n": n, "gflops": gflops, "peak_gflops": peak_gflops(m, units),
                        "ms": s["ms_total"], "bound_by": s["bound_by"]})
    return {"machine": m.name, "results": results}
