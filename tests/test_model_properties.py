"""Properties of the timing model over random task graphs and machine overrides (hypothesis): traced and
untraced runs agree, bytes are conserved, more bandwidth or more SPEs never make a graph slower (or the
exception is pinned and explained), and no result depends on the process's hash seed."""
import os
import subprocess
import sys

from hypothesis import given, settings, strategies as st

from cellsim.graph import Cost, TaskGraph
from cellsim.machine import graph_machine, load_machine
from cellsim.sim import simulate

CELL = load_machine("cell-be")


@st.composite
def graphs(draw):
    """SPE tasks, each a random legal plan (gets, puts and lists on random tags, waits on masks, compute
    steps between them) writing its own block of the output; a task may also read blocks earlier tasks
    write, which makes it wait for them (a random DAG). [(steps, the earlier tasks it reads)]."""
    tasks = draw(st.integers(1, 12))
    specs = []
    for k in range(tasks):
        steps = []
        for _ in range(draw(st.integers(1, 16))):
            kind = draw(st.sampled_from(["get", "put", "getl", "wait", "compute"]))
            steps.append((kind, draw(st.sampled_from([16, 128, 1024, 4096, 16384])), draw(st.integers(0, 63)),
                          draw(st.integers(0, 31)), draw(st.integers(1, 4))))
        after = draw(st.lists(st.integers(0, k - 1), max_size=2, unique=True)) if k else []
        specs.append((steps, after))
    return specs


def build(m, specs) -> tuple[TaskGraph, int]:
    """The graph of ``specs`` for machine ``m``, and the bytes its plans move."""
    g = TaskGraph(graph_machine(m), "random")
    src, dst = g.region("src", nbytes=1 << 20), g.region("dst", nbytes=1 << 20)
    moved = 0
    for k, (steps, after) in enumerate(specs):
        p = g.plan(f"t{k}", check_hazards=False)
        buf, lst = p.ls.alloc("ls", 65536), p.ls.alloc("list", 64)
        base = k * 65536
        for kind, size, off, tag, n in steps:
            if kind == "get":
                p.get(buf, src, size, tag, src_off=base + off * 16)
                moved += size
            elif kind == "put":
                p.put(buf, dst, size, tag, dst_off=base + off * 16)
                moved += size
            elif kind == "getl":
                els = [(src, base + (off + 64 * j) % 4096 * 16, min(size, 2048)) for j in range(n)]
                p.getl(buf, lst, els, tag)
                moved += sum(e[2] for e in els)
            elif kind == "wait":
                p.wait(tag, (tag + n) % 32)
            else:
                p.compute(0, buf, buf, size, units=size)
        p.wait(*range(32))
        block = dst.slice(base, 65536)
        g.spe_task(f"t{k}", "stream", p, reads=[src, *(dst.slice(j * 65536, 65536) for j in after)],
                   writes=[block], cost={"spu": Cost(2.0), "k8": Cost(1.5)})
    return g, moved


def _key(res):
    return (res.makespan_ns, res.tasks, res.commands, res.bytes_moved, res.events,
            [(l.name, l.bytes, l.busy) for l in res.links])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(specs=graphs(), machine=st.sampled_from(["cell-be", "opteron280x2"]))
def test_traced_and_untraced_runs_agree_and_bytes_are_conserved(specs, machine):
    """The traced transfer path and the untraced fast path are separate code: they give the same
    times, records and counters; the bytes the model moved are the bytes the plans asked for."""
    m = load_machine(machine)
    g, moved = build(m, specs)
    a, b = simulate(g, m, trace=False), simulate(g, m, trace=True)
    assert _key(a) == _key(b)
    assert a.bytes_moved == moved
    assert a.commands == sum(1 for t in g.tasks for s in t.plan.steps if s.op.name in ("GET", "PUT", "GETL"))


# Time may rise by this much when a resource grows. The model books a transfer on each link it crosses
# as one block, first come first served (the memory controller's output, a ring, a port), so a resource
# that frees sooner can let a long transfer start earlier and book the link ahead of short ones issued
# after it, which then wait behind it (head-of-line blocking; the real MFC splits a transfer into 128-byte
# bus transactions that others' interleave with). With more SPEs, tasks that ran one after another run
# together and so contend (and list scheduling has Graham's anomalies). Seen: 11% with more bandwidth
# (pinned below), up to 9.5% with one more SPE (23 of 400 random graphs slower), and sgemm at queue depth 2
# faster than at 16 (pinned below).
TOLERANCE = 0.15


@settings(max_examples=40, deadline=None, derandomize=True)
@given(specs=graphs(), factor=st.sampled_from([1.25, 2.0, 4.0]))
def test_more_memory_bandwidth_never_makes_a_graph_slower(specs, factor):
    base = CELL.effective()["memory"]["bandwidth_bytes_per_s"]
    g, _ = build(CELL, specs)
    slow = simulate(g, CELL).makespan_ns
    fast_m = CELL.with_overrides({"memory.bandwidth_bytes_per_s": base * factor})
    fast = simulate(build(fast_m, specs)[0], fast_m).makespan_ns
    assert fast <= slow * (1 + TOLERANCE), (slow, fast)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(specs=graphs(), spes=st.integers(1, 7))
def test_more_spes_never_make_a_graph_slower(specs, spes):
    few = CELL.with_overrides({"spe.count": spes})
    more = CELL.with_overrides({"spe.count": spes + 1})
    t_few = simulate(build(few, specs)[0], few).makespan_ns
    t_more = simulate(build(more, specs)[0], more).makespan_ns
    assert t_more <= t_few * (1 + TOLERANCE), (t_few, t_more)


def test_random_graphs_do_not_depend_on_the_hash_seed():
    """Two processes with different PYTHONHASHSEEDs build and time a random graph identically."""
    code = ("import random, sys; sys.path.insert(0, 'tests'); from test_model_properties import build, CELL; "
            "from cellsim.sim import simulate; rnd = random.Random(7); "
            "specs = [([(rnd.choice(['get', 'put', 'getl', 'wait', 'compute']), rnd.choice([16, 1024, 16384]), "
            "rnd.randrange(64), rnd.randrange(32), rnd.randrange(1, 5)) for _ in range(12)], "
            "sorted({rnd.randrange(k) for _ in range(k % 3)}) if k else []) for k in range(9)]; "
            "g, _ = build(CELL, specs); r = simulate(g, CELL, trace=True); "
            "print(repr(r.makespan_ns), r.events, r.bytes_moved, [t['end'] for t in r.tasks], len(r.trace['dma']))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root,
                           env={**os.environ, "PYTHONHASHSEED": seed}).stdout for seed in ("1", "2", "3")}
    assert len(outs) == 1 and outs.pop().strip()


def test_pinned_a_long_transfer_books_the_memory_output_ahead_of_short_ones():
    """The exception to monotonicity, pinned: task 0 gets three 16-byte blocks and then 16 KB; three other
    SPEs each get 16 bytes, two of them issued 62.5 ns after the 16 KB request. At the base memory
    bandwidth the 16 KB transfer's booking of the memory controller's output is paced by the XDR
    channels and the two late gets finish at 397-399 ns; at 1.25x the bandwidth the 16 KB transfer books
    the output as one block first and they wait behind it until 1019-1020 ns, so the graph ends later
    (1517.5 ns against 1363.125). If a change to the model removes this (per-packet arbitration), this
    test fails: then drop the tolerance above."""
    specs = [([("get", 16, 0, 0, 1)] * 3 + [("get", 16384, 0, 0, 1)], []), ([("get", 16, 0, 0, 1)], []),
             ([("get", 16, 0, 0, 1)], []), ([("get", 16, 0, 0, 1)], [])]
    base = CELL.effective()["memory"]["bandwidth_bytes_per_s"]
    ends = {}
    for f in (1.0, 1.25):
        m = CELL.with_overrides({"memory.bandwidth_bytes_per_s": base * f})
        r = simulate(build(m, specs)[0], m, trace=True)
        late = sorted(e[4] for e in r.trace["dma"] if e[0] in (2, 3))
        ends[f] = (r.makespan_ns, late)
    assert ends[1.0][0] == 1363.125 and ends[1.25][0] == 1517.5
    assert max(ends[1.0][1]) < 400 and min(ends[1.25][1]) > 1000


def test_pinned_sgemm_is_faster_at_queue_depth_2_than_16():
    """The same mechanism on a real graph: sgemm at n = 128 takes 33.3 us at MFC queue depth 2 and 35.9 at
    4 to 16. Deeper queues let all eight SPEs' block fetches be in flight at once; booked first come first
    served, the long ones delay the rest, where two at a time interleave."""
    from cellsim.examples import sgemm_graph
    t = {}
    for d in (2, 16):
        m = CELL.with_overrides({"mfc.queue_depth": d})
        t[d] = simulate(sgemm_graph(m, n=128)[0], m).makespan_ns / 1e3
    assert abs(t[2] - 33.32) < 0.05 and abs(t[16] - 35.87) < 0.05
