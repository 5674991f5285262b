"""Property tests over random plans: whatever legal plan is drawn, the PoCL run equals a numpy interpreter
of the same plan, and the timed model completes it within the MFC's limits."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from cellsim.graph import Cost, TaskGraph
from cellsim.sim import simulate

SIZES = [1, 2, 4, 8, 16, 32, 48, 128, 256, 1024, 4096, 16384]


@st.composite
def plans(draw):
    n = draw(st.integers(1, 24))
    cmds = []
    for _ in range(n):
        size = draw(st.sampled_from(SIZES))
        align = size if size < 16 else 16
        ls = draw(st.integers(0, (65536 - size) // align)) * align
        ea = draw(st.integers(0, (65536 - size) // 16)) * 16 + (ls & 15 if size < 16 else 0)
        if ea + size > 65536:
            ea -= 16
        tag = draw(st.integers(0, 31))
        cmds.append((size, ls, ea, tag))
    return cmds


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cmds=plans())
def test_random_get_put_plans(cell, device, cmds):
    from cellsim.runtime import run_functional
    g = TaskGraph(cell, "random")
    src_data = np.random.default_rng(len(cmds)).integers(0, 256, 65536, dtype=np.uint8)
    src, dst = g.region("src", src_data), g.region("dst", nbytes=65536)
    p = g.plan("r", check_hazards=False)
    buf = p.ls.alloc("ls", 65536)
    ls_ref = np.zeros(65536, np.uint8)
    out_ref = np.zeros(65536, np.uint8)
    for size, ls, ea, tag in cmds:     # each get is waited on, then put back out at the same offset
        p.get(buf, src, size, tag, buf_off=ls, src_off=ea)
        p.wait(tag)
        p.put(buf, dst, size, tag, buf_off=ls, dst_off=ea)
        p.wait(tag)
        ls_ref[ls:ls + size] = src_data[ea:ea + size]
        out_ref[ea:ea + size] = ls_ref[ls:ls + size]
    g.spe_task("r", "stream", p, reads=[src], writes=[dst], cost={"spu": Cost(), "k8": Cost()})
    res = run_functional(g, device)
    assert np.array_equal(res.read(dst), out_ref)
    sim = simulate(g, cell, trace=True)
    assert sim.tasks[0] is not None and sim.commands == 2 * len(cmds)
    assert max(k for _, k, *_ in sim.trace["dma"]) < cell.mfc.queue_depth


@settings(max_examples=60, deadline=None)
@given(depth=st.integers(1, 16), n=st.integers(1, 80), size=st.sampled_from([128, 2048, 16384]),
       spes=st.integers(1, 8))
def test_random_streams_respect_queue_and_bandwidth(cell, depth, n, size, spes):
    """Any depth, count and size: never more than 16 commands in flight per SPE, memory never above XDR."""
    from cellsim.bench import _stream_task
    g = TaskGraph(cell, "q")
    r = g.region("r", nbytes=8 << 20)
    for s in range(spes):
        _stream_task(g, f"t{s}", s, size=size, depth=depth, commands=n, far=r, put=bool(s % 2),
                     far_base=s * n * size)
    res = simulate(g, cell, trace=True)
    per_spe = {}
    for w, k, *_ in res.trace["dma"]:
        per_spe[w] = max(per_spe.get(w, 0), k + 1)
    assert all(v <= min(depth, cell.mfc.queue_depth) for v in per_spe.values())
    assert res.bytes_moved / res.makespan_ns <= 25.6 + 1e-9


@st.composite
def concurrent_plans(draw):
    """Groups of gets on distinct tags, issued back to back into disjoint local-store buffers; a random
    subset of the tags waited on by one mask; those groups put back out; then the rest."""
    groups = draw(st.integers(2, 6))
    tags = draw(st.lists(st.integers(0, 31), min_size=groups, max_size=groups, unique=True))
    cmds, ls, ea_out = [], 0, 0
    for tag in tags:
        for _ in range(draw(st.integers(1, 4))):
            size = draw(st.sampled_from([16, 32, 48, 128, 256, 1024, 4096]))
            if ls + size > 65536 or ea_out + size > 65536:
                break
            ea_in = draw(st.integers(0, (65536 - size) // 16)) * 16
            cmds.append((tag, size, ls, ea_in, ea_out))
            ls += size
            ea_out += size
    first = draw(st.lists(st.sampled_from(tags), min_size=1, max_size=len(tags), unique=True))
    return cmds, first


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(spec=concurrent_plans())
def test_concurrent_commands_on_several_tags(cell, device, spec):
    """Several commands in flight on different tags, waited on by tag mask: PoCL equals numpy, and the
    timed model used more than one MFC slot for them."""
    from cellsim.runtime import run_functional
    cmds, first = spec
    g = TaskGraph(cell, "concurrent")
    src_data = np.random.default_rng(len(cmds)).integers(0, 256, 65536, dtype=np.uint8)
    src, dst = g.region("src", src_data), g.region("dst", nbytes=65536)
    p = g.plan("c")                              # hazard-checked: the plan is legal as written
    buf = p.ls.alloc("ls", 65536)
    for tag, size, ls, ea_in, _ in cmds:         # every get issued before any wait
        p.get(buf, src, size, tag, buf_off=ls, src_off=ea_in)
    p.wait(*first)                               # one mask of several tags
    waited = set(first)
    for tag, size, ls, _, ea_out in [c for c in cmds if c[0] in first] + [c for c in cmds if c[0] not in first]:
        if tag not in waited:                    # a group not in the mask: waited on alone, then put
            p.wait(tag)
            waited.add(tag)
        p.put(buf, dst, size, tag, buf_off=ls, dst_off=ea_out)
    p.wait_all()
    out_ref = np.zeros(65536, np.uint8)
    for _, size, _, ea_in, ea_out in cmds:
        out_ref[ea_out:ea_out + size] = src_data[ea_in:ea_in + size]
    g.spe_task("c", "stream", p, reads=[src], writes=[dst], cost={"spu": Cost(), "k8": Cost()})
    assert np.array_equal(run_functional(g, device).read(dst), out_ref)
    for traced in (True, False):
        sim = simulate(g, cell, trace=traced)
        assert sim.commands == 2 * len(cmds)
    slots = {k for _, k, *_ in simulate(g, cell, trace=True).trace["dma"]}
    assert len(cmds) < 2 or len(slots) > 1          # commands were in flight together
    assert max(slots) < cell.mfc.queue_depth
