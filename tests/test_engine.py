"""The compiled engine (cellsim/sim/_core.pyx) against the reference engine (pure Python): bit-identical
makespans, task records, counters and traces on every runtime graph, an app graph with PPE steps, the DMA
benchmark suite and random plans, on both machines and on changed ones."""
import math
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st

from cellsim.graph import Cost, TaskGraph
from cellsim.machine import graph_machine, load_machine
from cellsim.sim import simulate
from cellsim.sim.interpreter import _core, default_engine

pytestmark = pytest.mark.skipif(_core is None, reason="the compiled engine was not built")


def _fingerprint(res) -> dict:
    """Everything a run reports, exactly (floats compared bit for bit)."""
    return {
        "makespan": res.makespan_ns, "tasks": res.tasks, "workers": res.workers, "commands": res.commands,
        "bytes": res.bytes_moved, "events": res.events, "ppe_busy": res.ppe_busy_ns,
        "links": [(l.name, l.kind, l.bytes, l.busy) for l in res.links],
        "lanes": [(l.name, l.packets) for l in res.lanes],
        "trace": res.trace,
    }


def _same(graph, machine, trace):
    a = simulate(graph, machine, trace=trace, engine="python")
    b = simulate(graph, machine, trace=trace, engine="compiled")
    fa, fb = _fingerprint(a), _fingerprint(b)
    for k in fa:
        assert fa[k] == fb[k], f"{graph.name} on {machine.name} (trace={trace}): {k} differs"
    return b


MACHINES = {
    "cell-be": lambda: load_machine("cell-be"),
    "opteron280x2": lambda: load_machine("opteron280x2"),
    "cell-3spe": lambda: load_machine("cell-be").with_overrides({"spe.count": 3}),
    # the chip-wide in-flight limit binds, the queue is shallow, three channels (not a power of two)
    "cell-odd": lambda: load_machine("cell-be").with_overrides(
        {"mfc.queue_depth": 2, "mfc.chip_max_in_flight": 3, "memory.banks": 4, "memory.channels": 3}),
}


@pytest.mark.parametrize("machine", sorted(MACHINES))
@pytest.mark.parametrize("name", ["stream", "read", "gather", "exchange", "sgemm"])
@pytest.mark.parametrize("trace", [False, True])
def test_runtime_graphs_identical(machine, name, trace):
    from cellsim import examples
    m = MACHINES[machine]()
    kw = {"stream": {"nbytes": 1 << 20, "chunk": 4096}, "read": {"nbytes": 1 << 20, "chunk": 8192},
          "gather": {"rows": 1024}, "exchange": {}, "sgemm": {"n": 64}}[name]
    g, _ = getattr(examples, f"{name}_graph")(graph_machine(m), **kw)
    res = _same(g, m, trace)
    assert res.commands > 0


@pytest.mark.parametrize("machine", ["cell-be", "opteron280x2"])
def test_app_graph_with_ppe_steps_identical(machine):
    """The mocap frame: PPE steps (caches, the pipeline, their misses over the EIB) beside SPE phases."""
    from cellsim.apps.mocap.bgsub import bgsub_graph
    m = load_machine(machine)
    from cellsim.graph import HostCall
    g, mask = bgsub_graph(graph_machine(m), 320, 240)
    g.ppe_step("features", None, calls=[HostCall("host", 6, 2000, 76800)], reads=[mask])
    _same(g, m, trace=False)
    _same(g, m, trace=True)


@pytest.mark.parametrize("machine", ["cell-be", "cell-odd"])
def test_pipelined_graphs_identical(machine):
    """Graphs whose DMA lists ``pipelines`` laid out as arrays (``plan.Pairs``, which the compiled engine
    reads as an array): the face's matcher and make-up graphs on a frame of the built-in clip."""
    import cv2
    import numpy as np
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.makeup import makeup_graph, makeup_layers, rgb_to_tiles
    from cellsim.apps.face.match import match_graph
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import to_camera
    from cellsim.apps.face.track import State, cut_templates, seed, windows
    from cellsim.plan import Pairs
    m = MACHINES[machine]()
    frames, truth, cam = builtin_clip(n=3, progress=False)
    model = load_model(truth.model)
    st = State(model, truth.R[1], truth.t[1], truth.expr[1].copy())
    gray = cv2.cvtColor(frames[2], cv2.COLOR_RGB2GRAY)
    seed(st, cv2.cvtColor(frames[1], cv2.COLOR_RGB2GRAY), cam)
    tl, corners = windows(st.pos, cam)
    P = to_camera(model.shape(dict(zip(("jaw", "blink", "smile"), truth.expr[2]))), truth.R[2], truth.t[2])
    for g in (match_graph(m, gray, cut_templates(gray, tl), corners)[0],
              makeup_graph(m, rgb_to_tiles(frames[2]), P, model, cam, makeup_layers("glam"))[0]):
        lists = [s_ for t in g.tasks if t.plan is not None for s_ in t.plan.steps if s_.elements]
        assert lists and all(isinstance(s_.elements, Pairs) and s_.elements.array.dtype == np.int64
                             for s_ in lists)
        _same(g, m, trace=False)


def test_dma_bench_suite_identical(monkeypatch):
    from cellsim import bench
    m = load_machine("cell-be")
    out = {}
    for engine in ("python", "compiled"):
        monkeypatch.setenv("CELLSIM_ENGINE", engine)
        out[engine] = bench.bench_dma(m)["results"]
    strip = [[{k: v for k, v in r.items() if "wall" not in k and "host" not in k} for r in rs] for rs in out.values()]
    assert strip[0] == strip[1]


@st.composite
def plans(draw):
    """Random legal plans: several commands in flight on different tags, lists, peers, waits on masks."""
    n = draw(st.integers(1, 30))
    steps = []
    for _ in range(n):
        kind = draw(st.sampled_from(["get", "put", "getl", "wait", "compute"]))
        size = draw(st.sampled_from([16, 128, 256, 1024, 4096, 16384]))
        off = draw(st.integers(0, 63)) * 16
        tag = draw(st.integers(0, 31))
        steps.append((kind, size, off, tag, draw(st.integers(1, 4))))
    return steps


@settings(max_examples=40, deadline=None)
@given(steps=plans(), spes=st.integers(1, 8), tasks=st.integers(1, 6),
       machine=st.sampled_from(["cell-be", "opteron280x2", "cell-odd"]), trace=st.booleans())
def test_random_plans_identical(steps, spes, tasks, machine, trace):
    m = MACHINES[machine]()
    g = TaskGraph(graph_machine(m), "random")
    src = g.region("src", nbytes=1 << 20)
    dst = g.region("dst", nbytes=1 << 20)
    for k in range(tasks):
        p = g.plan(f"t{k}", check_hazards=False)
        buf = p.ls.alloc("ls", 65536)
        lst = p.ls.alloc("list", 64)
        base = k * 65536
        for kind, size, off, tag, n in steps:
            if kind == "get":
                p.get(buf, src, size, tag, src_off=base + off * 16)
            elif kind == "put":
                p.put(buf, dst, size, tag, dst_off=base + off * 16)
            elif kind == "getl":
                p.getl(buf, lst, [(src, base + (off + 64 * j) * 16, min(size, 2048)) for j in range(n)], tag)
            elif kind == "wait":
                p.wait(tag, (tag + n) % 32)
            else:
                p.compute(0, buf, buf, size, units=size)
        p.wait(*range(32))
        g.spe_task(f"t{k}", "stream", p, reads=[src], writes=[dst], cost={"spu": Cost(2.0), "k8": Cost(1.5)},
                   spe=(k % min(spes, m.units)) if k % 2 else None)
    _same(g, m, trace)


def test_default_engine_is_the_compiled_one(monkeypatch):
    monkeypatch.delenv("CELLSIM_ENGINE", raising=False)
    assert default_engine() == "compiled"
    monkeypatch.setenv("CELLSIM_ENGINE", "python")
    assert default_engine() == "python"
    monkeypatch.setenv("CELLSIM_ENGINE", "fortran")
    with pytest.raises(ValueError, match="CELLSIM_ENGINE"):
        default_engine()


def test_results_do_not_depend_on_the_hash_seed():
    """Two processes with different PYTHONHASHSEEDs time a graph identically (no set or dict order leaks)."""
    code = ("from cellsim.examples import gather_graph; from cellsim.machine import load_machine; "
            "from cellsim.sim import simulate; m = load_machine('cell-be'); g, _ = gather_graph(m, rows=512); "
            "r = simulate(g, m); print(repr(r.makespan_ns), r.events, [t['end'] for t in r.tasks])")
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": seed}).stdout for seed in ("1", "2")}
    assert len(outs) == 1


@pytest.mark.skipif(_core is None, reason="compiled engine not built")
@settings(max_examples=3000, deadline=None)
@given(st.floats(0.0, 1e13, allow_nan=False), st.floats(1e-3, 1e7, allow_nan=False), st.integers(0, 10**6))
def test_refresh_remainder_is_pythons(a, b, k):
    """The compiled engine's refresh phase takes ``t % refresh_interval`` with a fused multiply-add instead of
    fmod; it must be Python's remainder bit for bit, also at exact multiples and just beside them."""
    for x in (a, k * b, math.nextafter(k * b, 0.0), math.nextafter(k * b, math.inf)):
        got, want = _core.posmod(x, b), x % b
        assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), (x, b)
