"""The runtime's own task graphs: streaming transform, gather by DMA list, SPE-to-SPE exchange.

Each builder returns ``(graph, expected)`` where ``expected`` maps output regions to the numpy result the
functional run must equal exactly. They are the runtime's acceptance tests and ``cellsim run``'s workloads.
"""
from __future__ import annotations

import numpy as np

from .graph import TaskGraph
from .machine import Machine
from .plan import PeerBuffer, stream_plan

# Compute costs come from the kernels' profiles (kernels/profiles/, `cellsim calibrate`).
FN_COPY, FN_XOR, FN_SAXPY, FN_ADDU8, FN_XORRED = 0, 1, 2, 3, 4


def _data(nbytes: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, nbytes, dtype=np.uint8)


def stream_graph(machine: Machine, *, nbytes: int = 8 << 20, chunk: int = 16384, buffers: int = 2,
                 spes: int | None = None, seed: int = 0) -> tuple[TaskGraph, dict]:
    """XOR ``nbytes`` with a 16-byte key, split over ``spes`` SPE tasks, streamed ``buffers``-deep."""
    spes = spes or machine.spe.count
    g = TaskGraph(machine, "stream")
    x = _data(nbytes, seed)
    key = np.arange(1, 17, dtype=np.uint8) * 37
    src, dst = g.region("x", x), g.region("y", nbytes=nbytes)
    per = -(-nbytes // spes // 16) * 16
    for i in range(spes):
        lo = i * per
        n = min(per, nbytes - lo)
        if n <= 0:
            break
        p = g.plan(f"xor{i}")
        stream_plan(p, src, dst, chunk, fn=FN_XOR, buffers=buffers, src_off=lo, dst_off=lo, nbytes=n)
        g.spe_task(f"xor{i}", "stream", p, reads=[src.slice(lo, n)], writes=[dst.slice(lo, n)], params=key)
    return g, {dst: x ^ np.tile(key, -(-nbytes // 16))[:nbytes]}


def gather_graph(machine: Machine, *, rows: int = 4096, row_bytes: int = 128, per_task: int = 256,
                 seed: int = 1) -> tuple[TaskGraph, dict]:
    """Gather rows of a table by an index list with DMA lists, add 1 (saturating), write them densely."""
    g = TaskGraph(machine, "gather")
    table = _data(rows * row_bytes, seed).reshape(rows, row_bytes)
    idx = np.random.default_rng(seed + 1).permutation(rows)
    src = g.region("table", table)
    dst = g.region("gathered", nbytes=rows * row_bytes)
    for k, start in enumerate(range(0, rows, per_task)):
        sel = idx[start:start + per_task]
        p = g.plan(f"gather{k}")
        buf = p.ls.alloc("rows", len(sel) * row_bytes)
        lst = p.ls.alloc("list", len(sel) * machine.mfc.list_element_bytes, align=8)
        p.getl(buf, lst, [(src, int(r) * row_bytes, row_bytes) for r in sel], tag=0)
        p.wait(0)
        p.compute(FN_ADDU8, buf, buf, buf.size, arg=1)
        p.put_span(buf, dst, buf.size, 1, dst_off=start * row_bytes)
        p.wait(1)
        g.spe_task(f"gather{k}", "stream", p, reads=[src], writes=[dst.slice(start * row_bytes, buf.size)])
    want = np.minimum(table[idx].astype(np.int16) + 1, 255).astype(np.uint8)
    return g, {dst: want.reshape(-1)}


def exchange_graph(machine: Machine, *, pairs: int | None = None, nbytes: int = 64 << 10,
                   seed: int = 2) -> tuple[TaskGraph, dict]:
    """Producer SPE 2i XORs a block into its local store; consumer SPE 2i+1 gets it straight from the
    producer's local store over the EIB, adds 1, and puts the result to memory."""
    pairs = pairs or machine.spe.count // 2
    g = TaskGraph(machine, "exchange")
    key = np.full(16, 0x5A, np.uint8)
    expected = {}
    for i in range(pairs):
        x = _data(nbytes, seed + i)
        src, dst = g.region(f"in{i}", x), g.region(f"out{i}", nbytes=nbytes)
        prod, cons = 2 * i, 2 * i + 1
        p = g.plan(f"produce{i}")
        block = p.ls.alloc("block", nbytes)
        p.get_span(block, src, nbytes, 0)
        p.wait(0)
        p.compute(FN_XOR, block, block, nbytes)
        p.export(block)
        g.spe_task(f"produce{i}", "stream", p, reads=[src], spe=prod, params=key)
        c = g.plan(f"consume{i}")
        mine = c.ls.alloc("block", nbytes)
        c.get_span(mine, PeerBuffer(prod, block), nbytes, 0)
        c.wait(0)
        c.compute(FN_ADDU8, mine, mine, nbytes, arg=1)
        c.put_span(mine, dst, nbytes, 1)
        c.wait(1)
        g.spe_task(f"consume{i}", "stream", c, writes=[dst], spe=cons,
                   after=[f"produce{i}"])
        expected[dst] = np.minimum((x ^ 0x5A).astype(np.int16) + 1, 255).astype(np.uint8)
    return g, expected




def read_graph(machine: Machine, *, nbytes: int = 8 << 20, chunk: int = 16384, buffers: int = 2,
               spes: int | None = None, work_items: int | None = None, seed: int = 3) -> tuple[TaskGraph, dict]:
    """Streaming read: each SPE gets its share chunk by chunk (``buffers``-deep) and XOR-reduces it into a
    per-work-item accumulator in its local store, then puts the accumulators (one quadword per work-item).

    The expected value assumes the runtime's ``work_items`` per work-group (quadword i of a chunk is folded
    by work-item i % work_items)."""
    from .runtime.executor import WORK_ITEMS
    work_items = work_items or WORK_ITEMS
    spes = spes or machine.spe.count
    g = TaskGraph(machine, "read")
    x = _data(nbytes, seed)
    src = g.region("x", x)
    acc_bytes = 16 * work_items
    out = g.region("acc", nbytes=acc_bytes * spes)
    per = -(-nbytes // spes // chunk) * chunk
    want = np.zeros((spes, work_items, 16), np.uint8)
    for i in range(spes):
        lo, n = i * per, min(per, nbytes - i * per)
        if n <= 0:
            break
        p = g.plan(f"read{i}")
        acc = p.ls.alloc("acc", acc_bytes)
        bufs = [p.ls.alloc(f"in{b}", chunk) for b in range(buffers)]
        sizes = [min(chunk, n - k) for k in range(0, n, chunk)]
        for k in range(min(buffers - 1, len(sizes))):
            p.get_span(bufs[k % buffers], src, sizes[k], k % buffers, src_off=lo + k * chunk)
        for k, size in enumerate(sizes):
            nxt = k + buffers - 1
            if nxt < len(sizes):
                p.get_span(bufs[nxt % buffers], src, sizes[nxt], nxt % buffers, src_off=lo + nxt * chunk)
            p.wait(k % buffers)
            p.compute(FN_XORRED, bufs[k % buffers], acc, size, dst_size=acc_bytes, arg=int(k == 0),
                      name="xor-reduce")
        p.put(acc, out, acc_bytes, 31, dst_off=i * acc_bytes)
        p.wait(31)
        g.spe_task(f"read{i}", "stream", p, reads=[src.slice(lo, n)], writes=[out.slice(i * acc_bytes, acc_bytes)])
        q = x[lo:lo + n].reshape(-1, 16)
        for k in range(0, len(sizes)):
            blk = q[k * chunk // 16:(k * chunk + sizes[k]) // 16]
            idx = np.arange(len(blk)) % work_items
            for wi in range(min(work_items, len(blk))):
                want[i, wi] ^= np.bitwise_xor.reduce(blk[idx == wi], axis=0)
    return g, {out: want.reshape(-1)}


BUILDERS = {"stream": stream_graph, "read": read_graph, "gather": gather_graph, "exchange": exchange_graph}


def sgemm_graph(machine: Machine, *, n: int = 256, kb: int = 64, buffers: int = 2, seed: int = 4,
                tasks: int | None = None) -> tuple[TaskGraph, dict]:
    """C = A @ B for n x n float32 matrices, one SPE task per 32 x 32 tile of C.

    A task streams its A row panel and B column panel through the local store ``kb`` columns/rows at a
    time with DMA lists (the panels are strided in main memory), ``buffers``-deep, runs the SPU-style tile
    kernel (``kernels/sgemm.cl``) on each pair, and puts its C tile back as one 4 KB command: C is stored
    tile-major (each 32 x 32 tile contiguous, tiles in row order), the blocked layout Cell codes used, so
    every task writes one contiguous slice and tasks stay independent."""
    if n % 32 or kb % 4 or n % kb:
        raise ValueError(f"sgemm: n={n} must be a multiple of 32 and of kb={kb}; kb a multiple of 4")
    g = TaskGraph(machine, f"sgemm{n}")
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n)).astype(np.float32)
    b = rng.standard_normal((n, n)).astype(np.float32)
    A, B = g.region("A", a), g.region("B", b)
    C = g.region("C", nbytes=n * n * 4)
    row = n * 4
    tiles = [(ti, tj) for ti in range(n // 32) for tj in range(n // 32)][:tasks]
    esz = machine.mfc.list_element_bytes
    for ti, tj in tiles:
        name = f"tile{ti}_{tj}"
        p = g.plan(name)
        panel = (32 * kb + kb * 32) * 4
        ab = [p.ls.alloc(f"ab{i}", panel) for i in range(buffers)]
        la = [p.ls.alloc(f"listA{i}", 32 * esz, align=8) for i in range(buffers)]
        lb = [p.ls.alloc(f"listB{i}", kb * esz, align=8) for i in range(buffers)]
        c = p.ls.alloc("C", 32 * 32 * 4)
        c_off = (ti * (n // 32) + tj) * c.size
        p.compute(1, c, c, c.size, name="zero C")
        steps = n // kb

        def fetch(k):  # the compute that last used this slot has finished: compute steps are synchronous
            s = k % buffers
            a_rows = [(A, (ti * 32 + r) * row + k * kb * 4, kb * 4) for r in range(32)]
            b_rows = [(B, (k * kb + r) * row + tj * 128, 128) for r in range(kb)]
            p.getl(ab[s], la[s], a_rows, s)
            p.getl(ab[s].view(32 * kb * 4), lb[s], b_rows, s)

        for k in range(min(buffers - 1, steps)):
            fetch(k)
        for k in range(steps):
            if k + buffers - 1 < steps:
                fetch(k + buffers - 1)
            p.wait(k % buffers)
            p.compute(0, ab[k % buffers], c, 32 * kb * 4, dst_size=c.size, units=kb, arg=kb,
                      name="sgemm tile")
        p.put(c, C, c.size, 30, dst_off=c_off)
        p.wait(30)
        g.spe_task(name, "sgemm", p, reads=[A, B], writes=[C.slice(c_off, c.size)])
    want = (a.astype(np.float64) @ b.astype(np.float64)).astype(np.float32)
    tiled = want.reshape(n // 32, 32, n // 32, 32).transpose(0, 2, 1, 3)
    return g, {C: np.ascontiguousarray(tiled)}


BUILDERS["sgemm"] = sgemm_graph


def check_graph_args(machine: Machine, kw: dict) -> None:
    """Refuse, naming the flag, graph arguments the builders cannot honour (before anything is built): a
    stream smaller than one quadword per SPE task would leave tasks with nothing to move."""
    from .errors import InputError
    nbytes = kw.get("nbytes", 8 << 20)
    spes = kw.get("spes", machine.spe.count)
    if nbytes % 16:
        raise InputError(f"--size {nbytes}: must be a multiple of 16 bytes (the MFC moves quadwords)")
    if nbytes < 16 * spes:
        raise InputError(f"--size {nbytes}: must be at least 16 bytes per SPE task ({spes} tasks: "
                         f"{16 * spes} bytes)")
    if nbytes > machine.memory.bytes // 2:
        raise InputError(f"--size {nbytes}: input and output must fit {machine.name}'s "
                         f"{machine.memory.bytes} bytes of memory (at most {machine.memory.bytes // 2})")


def matches(result, expected: dict) -> bool:
    """Does a functional run equal the numpy reference? Integer results exactly; float results to the
    rounding a different summation order gives (rtol 1e-4)."""
    for region, want in expected.items():
        got = result.read(region, want.dtype).reshape(want.shape)
        if np.issubdtype(want.dtype, np.floating):
            if not np.allclose(got, want, rtol=1e-4, atol=1e-4):
                return False
        elif not np.array_equal(got, want):
            return False
    return True
