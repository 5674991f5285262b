import numpy as np
import pytest

from cellsim.examples import exchange_graph, gather_graph, stream_graph
from cellsim.graph import Cost, TaskGraph
from cellsim.plan import PeerBuffer
from cellsim.runtime import run_functional


def _exact(res, expected):
    return all(np.array_equal(res.read(r), w.reshape(-1).view(np.uint8)) for r, w in expected.items())


@pytest.mark.parametrize("kw", [dict(), dict(buffers=3, chunk=4096), dict(spes=3, nbytes=(1 << 20) + 4096),
                                dict(chunk=128, nbytes=64 << 10, spes=1)])
def test_streaming_transform_equals_numpy(cell, device, kw):
    """Streaming XOR through the local stores equals numpy exactly, for any chunking and SPE count."""
    kw.setdefault("nbytes", 2 << 20)
    g, want = stream_graph(cell, **kw)
    res = run_functional(g, device)
    assert _exact(res, want)
    assert res.launches == 1


def test_gather_by_dma_list_equals_numpy(cell, device):
    """Rows gathered by DMA lists (then incremented) equal numpy fancy indexing."""
    g, want = gather_graph(cell, rows=2048, per_task=256)
    assert len(g) == 8
    assert _exact(run_functional(g, device), want)


def test_spe_to_spe_exchange_equals_numpy(cell, device):
    """A consumer SPE reading its producer's local store over the EIB gets the producer's result."""
    g, want = exchange_graph(cell, pairs=4, nbytes=32 << 10)
    res = run_functional(g, device)
    assert _exact(res, want)
    assert res.launches == 2  # producers together, then consumers


def test_saxpy_float4(cell, device):
    """The float4 kernel path: y = a*x + b computed in the local store."""
    g = TaskGraph(cell, "saxpy")
    x = np.random.default_rng(5).standard_normal(1 << 16).astype(np.float32)
    src, dst = g.region("x", x), g.region("y", nbytes=x.nbytes)
    from cellsim.plan import stream_plan
    p = stream_plan(g.plan("s"), src, dst, 8192, fn=2)
    g.spe_task("s", "stream", p, reads=[src], writes=[dst], cost={"spu": Cost()},
               params=np.array([2.5, -1.0], np.float32))
    y = run_functional(g, device).read(dst, np.float32)
    np.testing.assert_allclose(y, np.float32(2.5) * x - 1, rtol=1e-6, atol=1e-6)


def test_a_kept_arena_copies_only_what_changed_and_gives_a_new_arenas_results(cell, device):
    """``runtime.Arena``: a graph run again in the arena of its run before gives what a new arena gives,
    while a region whose data is the same read-only memory is not copied again (a copy in the arena
    scribbled over survives: only what changed is refilled); new read-only data, writable data, a region
    a task wrote, and another layout are filled again."""
    from cellsim.plan import stream_plan
    from cellsim.runtime import Arena
    rng = np.random.default_rng(6)

    def saxpy(x, a):
        g = TaskGraph(cell, "saxpy")
        src, dst = g.region("x", x), g.region("y", nbytes=x.nbytes)
        g.spe_task("s", "stream", stream_plan(g.plan("s"), src, dst, 8192, fn=2), reads=[src], writes=[dst],
                   cost={"spu": Cost()}, params=np.array([a, -1.0], np.float32))
        return g, src, dst

    def run(x, a, arena):
        g, src, dst = saxpy(x, a)
        res = run_functional(g, device, arena=arena)
        return res, src, res.read(dst, np.float32).copy()
    arena = Arena()
    x1 = rng.standard_normal(1 << 15).astype(np.float32)
    x1.setflags(write=False)
    _, src, y = run(x1, 2.0, arena)
    assert np.array_equal(y, run(x1, 2.0, None)[2])
    assert set(arena.held) == {"x"}                       # read-only and not written: kept
    arena.image[src.ea:src.ea + 16] = 0                   # held memory is not copied again
    res, _, y = run(x1, 3.0, arena)
    assert res.image is arena.image and np.array_equal(y[4:], run(x1, 3.0, None)[2][4:])
    assert not np.array_equal(y[:4], run(x1, 3.0, None)[2][:4])
    xw = x1.copy()                                        # writable memory passed again, changed between
    run(xw, 3.0, arena)
    xw *= 2
    assert np.array_equal(run(xw, 3.0, arena)[2], run(xw, 3.0, None)[2])
    xr = rng.standard_normal(1 << 15).astype(np.float32)  # other read-only memory
    xr.setflags(write=False)
    assert np.array_equal(run(xr, 3.0, arena)[2], run(xr, 3.0, None)[2])
    x2 = rng.standard_normal(1 << 14).astype(np.float32)  # another layout
    x2.setflags(write=False)
    _, _, y = run(x2, 2.0, arena)
    assert np.array_equal(y, run(x2, 2.0, None)[2])
    # a region a task writes is refilled even when its data is read-only memory passed again
    g = TaskGraph(cell, "inplace")
    r = g.region("x", x2)
    g.spe_task("s", "stream", stream_plan(g.plan("s"), r, r, 8192, fn=2), reads=[r], writes=[r],
               cost={"spu": Cost()}, params=np.array([2.0, 0.0], np.float32))
    assert "x" not in (run_functional(g, device, arena=arena), arena.held)[1]
    out = run_functional(g, device, arena=arena).read(r, np.float32)
    assert np.array_equal(out, np.float32(2) * x2)


def test_hotspot_puts_into_one_local_store(cell, device):
    """Several SPEs put into SPE0's local store; SPE0 then imports and writes it out."""
    g = TaskGraph(cell, "hot")
    target = g.local_store("sink").alloc("inbox", 7 * 1024)
    ins = []
    for s in range(1, 8):
        data = np.full(1024, s, np.uint8)
        r = g.region(f"in{s}", data)
        ins.append(data)
        p = g.plan(f"w{s}")
        b = p.ls.alloc("b", 1024)
        p.get(b, r, 1024, 0)
        p.wait(0)
        p.put(b, PeerBuffer(0, target), 1024, 1, dst_off=(s - 1) * 1024)
        p.wait(1)
        g.spe_task(f"w{s}", "stream", p, reads=[r], cost={"spu": Cost()}, spe=s)
    out = g.region("out", nbytes=7 * 1024)
    p = g.plan("sink")
    inbox = p.ls.alloc("inbox", 7 * 1024)
    assert inbox.offset == target.offset
    p.import_(inbox)
    p.put(inbox, out, 7 * 1024, 0)
    p.wait(0)
    g.spe_task("sink", "stream", p, writes=[out], cost={"spu": Cost()}, spe=0,
               after=[f"w{s}" for s in range(1, 8)])
    assert np.array_equal(run_functional(g, device).read(out), np.concatenate(ins))


def test_ppe_step_reads_and_writes_memory(cell, device):
    """PPE steps run on the host between SPE tasks and see their results."""
    g, want = stream_graph(cell, nbytes=64 << 10, spes=2)
    (y,) = want
    total = g.region("sum", nbytes=16)

    def reduce(mem):
        mem.write(total, np.array([mem.read(y).astype(np.uint64).sum(), 0], np.uint64))

    g.ppe_step("reduce", reduce, reads=[y], writes=[total], cost={"ppu": Cost(100, 0)})
    res = run_functional(g, device)
    assert res.read(total, np.uint64)[0] == want[y].astype(np.uint64).sum()
    assert g["reduce"].deps == (0, 1)


def test_only_what_a_run_writes_comes_back_and_the_rest_is_as_it_went_in(cell, device):
    """``run_functional`` reads back only the tasks' declared writes and what PPE steps wrote: those hold
    the results, every other byte of the result's arena is its initial data (an input, a region no task
    touches)."""
    g, want = stream_graph(cell, nbytes=64 << 10, spes=2)
    (y,) = want
    keep = g.region("untouched", np.arange(64, dtype=np.uint8))
    total = g.region("sum", nbytes=16)

    def reduce(mem):
        mem.write(total, np.array([mem.read(y).astype(np.uint64).sum(), 7], np.uint64))

    g.ppe_step("reduce", reduce, reads=[y], writes=[total], cost={"ppu": Cost(100, 0)})
    res = run_functional(g, device)
    assert np.array_equal(res.read(y), want[y]) and list(res.read(total, np.uint64)) == [want[y].astype(np.uint64).sum(), 7]
    before = g.memory.initial_image()
    touched = np.zeros(len(before), bool)
    for t in g.tasks:
        for r in t.writes:
            touched[r.ea:r.ea + r.size] = True
    assert np.array_equal(res.image[~touched], before[~touched]) and np.array_equal(res.read(keep), np.arange(64))


def test_streaming_read_reduction_equals_numpy(cell, device):
    """Gets of 32 KB (two commands per chunk) XOR-reduced in the local store equal numpy."""
    from cellsim.examples import read_graph
    g, want = read_graph(cell, nbytes=(3 << 20) + 32768, chunk=32768)
    assert _exact(run_functional(g, device), want)
