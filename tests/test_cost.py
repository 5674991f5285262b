from collections import Counter

import numpy as np
import pytest

from cellsim.bench import bench_sgemm
from cellsim.cost import profile as prof
from cellsim.cost.issue import UnknownInstruction, model_for
from cellsim.errors import CellsimError
from cellsim.graph import HostCall
from cellsim.kernels.registry import FUNCTIONS


def V(op, lanes=16, nbytes=1, space=0):
    return (op, lanes, nbytes, space)


def test_every_registered_kernel_has_a_current_profile():
    """Committed profiles match today's kernel sources, so users need no counter."""
    for kernel in sorted({k for k, _ in FUNCTIONS}):
        p = prof.load_profile(kernel)
        for (k, fn), spec in FUNCTIONS.items():
            if k == kernel:
                f = p["functions"][str(fn)]
                assert f["name"] == spec.name and f["check_error"] <= spec.tolerance


def test_every_profile_was_counted_on_todays_inputs():
    """A profile's counting key (the registry's layouts, the exact bytes each function is counted on,
    the plugin) is today's: a changed cost input or layout means a recount."""
    for kernel in sorted({k for k, _ in FUNCTIONS}):
        assert prof.load_profile(kernel)["counting_key"] == prof.counting_key(kernel), kernel


def test_the_render_profile_counts_as_many_triangles_as_it_says():
    """The render kernel's cost input takes its first n triangles of the body that meet the band; a size
    beyond what meets it is refused (with the quadric-decimated body only 508 meet it, and the 900 the
    registry asked for silently counted 508, a 17% fit error)."""
    from cellsim.apps.mocap.render import _subset
    spec = FUNCTIONS[("render", 0)]
    for n in spec.sizes:
        assert len(_subset(n)[1]) == n
    with pytest.raises(CellsimError, match="meet the band"):
        spec.layout(10_000)


def test_every_function_recounts_to_its_committed_profile(oclgrind):
    """Every registered function of every kernel, counted again under Oclgrind as `cellsim calibrate`
    counts it, gives exactly the committed per-call and per-unit histograms (a changed Oclgrind, plugin
    or input that moves a count fails here)."""
    from concurrent.futures import ThreadPoolExecutor

    from cellsim.cost.counter import count_function

    def recount(item):
        (kernel, fn), spec = item
        per_call, per_unit, _ = prof.fit(count_function(spec, spec.sizes), spec.sizes)
        return kernel, fn, prof._rows(per_call), prof._rows(per_unit)
    with ThreadPoolExecutor(max_workers=2) as pool:      # each count is Oclgrind subprocesses
        got = list(pool.map(recount, sorted(FUNCTIONS.items())))
    assert len(got) == len(FUNCTIONS) >= 25
    for kernel, fn, per_call, per_unit in got:
        f = prof.load_profile(kernel)["functions"][str(fn)]
        assert (per_call, per_unit) == (f["per_call"], f["per_unit"]), f"{kernel} fn {fn}"


def test_a_stale_profile_is_refused_by_name(monkeypatch, cell):
    """A profile whose kernel source changed is reported by name, never used."""
    prof.load_profile.cache_clear()
    prof.profiled_cost.cache_clear()
    monkeypatch.setattr(prof, "kernel_source_hash", lambda k: "0" * 16)
    with pytest.raises(prof.StaleProfile, match="kernel 'stream'.*run `cellsim calibrate stream`"):
        prof.load_profile("stream")
    from cellsim.examples import stream_graph
    from cellsim.sim import simulate
    with pytest.raises(CellsimError, match="stream"):
        simulate(stream_graph(cell, nbytes=1 << 16)[0], cell)
    monkeypatch.undo()
    prof.load_profile.cache_clear()
    prof.profiled_cost.cache_clear()


def test_spu_model_by_hand():
    """Even/odd dual issue: 100 xors (even) with 100 loads and 100 stores (odd) take 200 cycles; scalar
    loads add a rotate, scalar stores a load and a shuffle."""
    spu = model_for("spu")
    h = Counter({V("xor"): 100, V("load", space=3): 100, V("store", space=3): 100})
    r = spu.cycles(h)
    assert (r.slots["even"], r.slots["odd"], r.cycles) == (100, 200, 200)
    h = Counter({V("load", 1, 4, 3): 10, V("store", 1, 4, 3): 10, V("add", 1, 4): 5})
    s = spu.cycles(h).slots
    assert (s["even"], s["odd"]) == (5, 10 * 2 + 10 * 3)
    wide = Counter({V("xor", 32, 1): 10})  # a 256-bit value is two SPU registers
    assert spu.cycles(wide).cycles == 20
    geps = Counter({V("getelementptr", 1, 8): 12, V("load", space=3): 10})  # 10 folded, 2 are adds
    assert spu.cycles(geps).slots["even"] == 2


def test_spu_latency_and_branch_penalties_by_hand():
    """A dependency chain longer than the pipes' work bounds the time; each mispredicted branch adds 18."""
    spu = model_for("spu")
    h = Counter({V("xor"): 100, ("@critical", 0, 0, 0): 600})
    assert spu.cycles(h).cycles == 600
    h[("branch.miss", 1, 0, 0)] = 3
    assert spu.cycles(h).cycles == 600 + 3 * 18


def test_a_dependent_chain_is_latency_bound():
    """One float4 mad chain costs the 6-cycle FP latency per element on an SPU (counted, not assumed)."""
    h = prof.histogram("micro", 2, 4096)
    r = model_for("spu").cycles(h)
    assert r.bound == "critical"
    assert 6.0 <= r.cycles / 256 <= 6.5   # 256 quadwords, 6 cycles each, plus loop entry and exit


def test_k8_model_by_hand():
    """A float4 mad is a multiply and an add, each as two 64-bit halves: 4 flops per cycle per core."""
    k8 = model_for("k8")
    r = k8.cycles(Counter({V("call _Z3madDv4_fS_S_", 4, 4): 100}))
    assert r.cycles == 200 and r.flops / r.cycles == 4.0
    r = k8.cycles(Counter({V("load", 16, 1, 3): 100}))  # 16-byte loads, two 64-bit loads per cycle
    assert r.slots["loadstore"] == 100


def test_unknown_instructions_are_refused():
    with pytest.raises(UnknownInstruction, match="atomicrmw"):
        model_for("spu").cycles(Counter({V("atomicrmw", 1, 4): 1}))
    with pytest.raises(UnknownInstruction, match="'tanh'"):
        model_for("spu").cycles(Counter({V("call _Z4tanhDv4_f", 4, 4): 1}))


def test_micro_kernels_meet_the_hand_figures():
    """The float4 mad loop approaches 8 flops/cycle on an SPU and reaches 4 on a K8; the uchar16 xor
    loop is one even-pipe instruction per 16 bytes plus loop control."""
    fma = prof.histogram("micro", 0, 4096)
    spu = model_for("spu").cycles(fma)
    assert 7.0 < spu.flops / spu.cycles <= 8.0
    k8 = model_for("k8").cycles(fma)
    assert k8.flops / k8.cycles == pytest.approx(4.0, rel=0.01)
    xor = prof.histogram("micro", 1, 4096)
    assert xor[("xor", 16, 1, 0)] == pytest.approx(4096 / 16)
    even = model_for("spu").cycles(xor).slots["even"]
    assert 13.0 <= 4096 / even <= 16.0


def test_sgemm_predictions_stay_under_peak(cell, pc):
    """`bench sgemm` never predicts more than the peak; one SPE gets close to its 25.6 GFLOPS."""
    for m in (cell, pc):
        out = bench_sgemm(m, sizes=(128, 256))
        for r in out["results"]:
            assert 0 < r["gflops"] <= r["peak_gflops"]
        one = [r for r in out["results"] if r["units"] == 1 and r["n"] == 256]
        assert all(r["gflops"] > 0.8 * r["peak_gflops"] for r in one)
    assert set(out) == {"machine", "results"} and {"units", "n", "gflops"} <= set(out["results"][0])


def test_sgemm_equals_numpy(cell, device):
    from cellsim.examples import sgemm_graph
    from cellsim.runtime import run_functional
    g, want = sgemm_graph(cell, n=96, kb=32)
    (c, w), = want.items()
    got = run_functional(g, device).read(c, np.float32).reshape(w.shape)
    np.testing.assert_allclose(got, w, rtol=1e-4, atol=1e-4)


def test_counts_scale_linearly(oclgrind):
    """Counted live at two sizes, a kernel's instructions predict a third size within 2%."""
    from cellsim.cost.counter import count_function
    spec = FUNCTIONS[("stream", 4)]
    counts = count_function(spec, (512, 2048, 8192))
    per_call, per_unit, err = prof.fit(counts, (512, 2048, 8192))
    assert err <= 0.02
    stored = prof._counter(prof.function_profile("stream", 4)["per_unit"])
    assert {k: round(v, 6) for k, v in per_unit.items() if abs(v) > 1e-9} == dict(stored)


def test_ppe_steps_cost_from_a_kernel_profile(cell, pc):
    """A PPE step costed by a kernel profile takes the PPE's (VMX) time on a Cell and a core's on the PC."""
    from cellsim.graph import TaskGraph
    from cellsim.sim import simulate
    g = TaskGraph(cell, "ppe")
    g.ppe_step("xor on the PPE", None, calls=[HostCall("stream", 1, 1 << 20)])
    t_cell = simulate(g, cell).makespan_ns
    t_pc = simulate(g, pc).makespan_ns
    ppu = prof.profiled_cost("stream", 1, "ppu").cycles(1 << 20) / 3.2
    k8 = prof.profiled_cost("stream", 1, "k8").cycles(1 << 20) / 2.4
    assert t_cell == pytest.approx(ppu) and t_pc == pytest.approx(k8)
