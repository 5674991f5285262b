"""Run a task graph for real: SPE tasks as OpenCL work-groups on PoCL, PPE steps as host code.

Ready SPE tasks that share a kernel are launched together, one work-group per SPE (at most the machine's
SPE count per launch, pinned tasks on their own SPE), each work-group executing its task's DMA plan from the
encoded records (``kernels/spe.h``). Main memory is one device buffer holding the graph's whole
effective-address arena, so the plan's effective addresses are real byte offsets.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import GraphError, KernelError
from ..graph import Region, Task, TaskGraph, aligned_empty
from ..plan import Op, Pairs
from .ocl import OclDevice, get_device

WORK_ITEMS = 16  # work-items per work-group (per SPE); 16 measured fastest on PoCL here (perf/run.py)


def encode_plan(task: Task, list_base: int) -> tuple[np.ndarray, np.ndarray]:
    """The int32 records of one plan (layout in ``kernels/spe.h``) and its list elements ([n, 2] int32
    (ea, size)): the ranges ``pipeline`` built taken as the records it made for them (``plan._Block``),
    every other step's record as a tuple."""
    plan = task.plan
    base = plan.ls.reserved  # the __local buffer holds the data area only
    G, P, GL, PL, W, C = Op.GET, Op.PUT, Op.GETL, Op.PUTL, Op.WAIT, Op.COMPUTE
    steps = plan._steps
    recs, rows, parts, nlist, pos = [], [], [], list_base, 0
    for blk in [*plan._blocks, None]:
        for i in range(pos, len(steps) if blk is None else blk.start):
            s = steps[i]
            op = s.op
            if op == G or op == P:
                rows.append((op, s.tag, s.ls - base, s.ea, s.size, s.peer, 0, 0))
            elif op == GL or op == PL:
                n = len(s.elements)
                rows.append((op, s.tag, s.ls - base, 0, s.size, nlist, n, 0))
                parts.append(s.elements.array if isinstance(s.elements, Pairs) else s.elements)
                nlist += n
            elif op == W:
                rows.append((op, s.tag - (1 << 32) if s.tag >= 1 << 31 else s.tag, 0, 0, 0, 0, 0, 0))
            elif op == C:
                rows.append((op, 0, s.ls - base, s.ea - base, s.size, s.fn, s.arg, 0))
            else:  # IMPORT / EXPORT: the image is addressed by absolute local-store offsets
                rows.append((op, 0, s.ls - base, s.ls, s.size, 0, 0, 0))
        if rows:
            recs.append(np.array(rows, np.int32).reshape(-1, 8))
            rows = []
        if blk is None:
            break
        recs.append(blk.records(nlist))
        parts.append(blk.pairs)
        nlist += len(blk.pairs)
        pos = blk.start + len(blk)
    rec = np.concatenate(recs) if recs else np.zeros((0, 8), np.int32)
    lists = (np.concatenate([np.asarray(x, np.int64).reshape(-1, 2) for x in parts]).astype(np.int32) if parts
             else np.zeros((0, 2), np.int32))
    return rec, lists


@dataclass
class FunctionalResult:
    """Main memory after the run, and how long this host took."""
    graph: TaskGraph
    image: np.ndarray
    device: str
    seconds: float
    launches: int
    launch_seconds: list[float] = field(default_factory=list)
    variant: str = "spu"           # which build of the SPE kernels ran (runtime/ocl.py VARIANTS)

    def read(self, region: Region, dtype=np.uint8, shape=None) -> np.ndarray:
        a = self.image[region.ea:region.ea + region.size].view(dtype)
        return a.reshape(shape) if shape is not None else a


class _Memory:
    """Host view of the device arena for PPE steps."""

    def __init__(self, dev: OclDevice, buf, image: np.ndarray):
        self.dev, self.buf, self.image = dev, buf, image
        self.written: list[Region] = []       # what PPE steps wrote, read back with the tasks' writes

    def read(self, region: Region, dtype=np.uint8, shape=None) -> np.ndarray:
        out = aligned_empty(region.size)
        self.dev.cl.enqueue_copy(self.dev.queue, out, self.buf, src_offset=region.ea)
        a = out.view(dtype)
        return a.reshape(shape) if shape is not None else a

    def write(self, region: Region, data: np.ndarray) -> None:
        data = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
        if data.size != region.size:
            raise GraphError(f"PPE write to region {region.name!r}: {data.size} B for a {region.size} B region")
        self.dev.cl.enqueue_copy(self.dev.queue, self.buf, data, dst_offset=region.ea)
        self.written.append(region)


class Arena:
    """Main memory kept from one run to the next, for a caller that runs a graph each frame and is done
    with a run's results before the next (they share the arena): the arena's pages are reused instead of
    a new one's being mapped and faulted in each run, and a region laid out as in the run before whose
    initial data is the same read-only array (address and size), which no task of that run wrote, is not
    copied again (the face's hair: the same four database views, 6.6 MB, frame after frame). Every other
    region, and the gaps, are filled as for a new arena. (A read-only array is taken to be unchanged while
    the same memory is passed: a mapped file's pages opened read-only, or an array made read-only; the
    arrays are held, so their memory is not reused.)"""

    def __init__(self):
        self.buf = None                 # the pages: the largest arena asked for, in whole MiB (a frame
        #                                 whose arena is a little larger than the last keeps them)
        self.image = None
        self.regions: dict = {}         # region name -> (ea, size) in the last run's arena
        self.held: dict = {}            # region name -> its data array, as the last run's arena holds it
        self.kept: frozenset = frozenset()   # the regions the last run found held and did not copy

    def image_for(self, graph: TaskGraph, writes=None) -> np.ndarray:
        """``graph``'s arena for its run, filled in these pages; ``writes``: the regions its tasks write
        (``_fixed``'s, when the caller has them)."""
        mem = graph.memory
        n = max(mem.top, 16)
        if self.buf is None or len(self.buf) < n:
            self.buf, self.regions, self.held = aligned_empty(-(-n // (1 << 20)) << 20), {}, {}
        data = mem._init
        holding = frozenset(k for k, d in data.items()
                            if self.regions.get(k) == (mem.regions[k].ea, mem.regions[k].size)
                            and _same_memory(self.held.get(k), d))
        image = mem.initial_image(self.buf[:n], holding)
        self.kept = holding
        written = {r.key for r in (_fixed(graph).writes if writes is None else writes)}
        self.image = image
        self.regions = {k: (r.ea, r.size) for k, r in mem.regions.items()}
        self.held = {k: d for k, d in data.items() if not d.flags.writeable and k not in written}
        return image


def _same_memory(a, b) -> bool:
    return (a is not None and not b.flags.writeable and a.nbytes == b.nbytes
            and a.__array_interface__["data"][0] == b.__array_interface__["data"][0])


def run_functional(graph: TaskGraph, device: OclDevice | None = None, *,
                   work_items: int = WORK_ITEMS, variant: str = "spu", arena: Arena | None = None) -> FunctionalResult:
    """Run ``graph`` for real on the OpenCL device (PoCL by default): every SPE task's plan executes as one
    work-group (its DMA into a __local local store, its compute calls the kernel's ``spe_compute``), PPE
    steps run in order; ``.read(region)`` gives the results to check against numpy. ``arena``: main memory
    kept from the caller's run before (``Arena``), whose results this run overwrites."""
    dev = device or get_device()
    cl = dev.cl
    m = graph.machine
    spes = m.spe.count if m.kind == "cell" else m.units
    ls_bytes = m.spe.local_store_bytes if m.kind == "cell" else 262144
    fixed = _fixed(graph)
    for k in fixed.kernels:
        dev.kernel(k, variant=variant)  # build before the clock starts

    mf = cl.mem_flags
    image = graph.memory.initial_image() if arena is None else arena.image_for(graph, fixed.writes)
    t0 = time.perf_counter()
    # the arena is the device buffer's storage (PoCL's CPU device then copies nothing either way); the
    # results are read through a map, which on a device that copies hands back its own array
    mem = cl.Buffer(dev.ctx, mf.READ_WRITE | mf.USE_HOST_PTR, hostbuf=image)
    lsimg = cl.Buffer(dev.ctx, mf.READ_WRITE, ls_bytes * spes if fixed.needs_img else 16)
    host_mem = _Memory(dev, mem, image)

    remaining = [len(t.deps) for t in graph.tasks]
    dependents = fixed.dependents
    ready = [t.index for t in graph.tasks if not t.deps]
    done = 0
    launches, launch_s = 0, []
    while ready:
        ready.sort()
        first = graph.tasks[ready[0]]
        if not first.is_spe:
            batch = [first]
            if first.ppe_fn is not None:
                first.ppe_fn(host_mem)
        else:
            batch, used = [], set()
            for i in ready:
                t = graph.tasks[i]
                if t.kernel != first.kernel or len(batch) == spes:
                    continue
                if t.spe is not None and t.spe in used:
                    continue
                batch.append(t)
                if t.spe is not None:
                    used.add(t.spe)
            free = [s for s in range(spes) if s not in used]
            assign = [t.spe if t.spe is not None else free.pop(0) for t in batch]
            ts = time.perf_counter()
            _launch(dev, batch, assign, mem, lsimg, ls_bytes, work_items, variant)
            launch_s.append(time.perf_counter() - ts)
            launches += 1
        for t in batch:
            ready.remove(t.index)
            done += 1
            for d in dependents[t.index]:
                remaining[d] -= 1
                if remaining[d] == 0:
                    ready.append(d)
    if done != len(graph.tasks):
        raise GraphError(f"graph {graph.name!r}: {len(graph.tasks) - done} tasks never became ready (a cycle?)")
    # only what the run can have changed comes back: the tasks' declared writes (a plan moves no byte
    # outside them, graph._check_declared) and what PPE steps wrote; the rest of the arena is as it went in.
    # On a device that works in the arena itself (PoCL's CPU device maps it in place) the writes are there
    # already; a device with its own copy maps its array, and those ranges are copied from it
    back = _merged([*fixed.writes, *host_mem.written]) if host_mem.written else fixed.back
    dev.queue.finish()
    if back:
        view, _ = cl.enqueue_map_buffer(dev.queue, mem, cl.map_flags.READ, 0, image.shape, image.dtype,
                                        is_blocking=True)
        if view.ctypes.data != image.ctypes.data:        # a device with its own copy of the arena
            for a, b in back:
                image[a:b] = view[a:b]
        view.base.release(dev.queue)
        dev.queue.finish()
    return FunctionalResult(graph, image, dev.description, time.perf_counter() - t0, launches, launch_s, variant)


@dataclass
class _Fixed:
    """What a run needs of a graph that does not change between its runs (the pose fit runs one graph
    six times a frame): its SPE kernels, whether any plan addresses local-store images, each task's
    dependents, and the ranges its tasks declare they write."""
    size: int
    kernels: frozenset
    needs_img: bool
    dependents: list
    writes: tuple
    back: list


def _fixed(graph: TaskGraph) -> _Fixed:
    """``_Fixed`` of ``graph``, kept on it until a task is added."""
    got = graph.__dict__.get("_run_fixed")
    if got is None or got.size != len(graph.tasks):
        tasks = graph.tasks
        writes = tuple(r for t in tasks for r in t.writes)
        got = _Fixed(len(tasks), frozenset(t.kernel for t in tasks if t.is_spe),
                     any(t.plan is not None and (t.plan.peers or t.plan.uses_image) for t in tasks),
                     graph.dependents(), writes, _merged(writes))
        graph.__dict__["_run_fixed"] = got
    return got


def _merged(regions) -> list[tuple[int, int]]:
    """The byte ranges [a, b) the regions cover, overlapping and touching ones merged, in order."""
    out: list[list[int]] = []
    for a, b in sorted((r.ea, r.ea + r.size) for r in regions):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _launch(dev: OclDevice, batch: list[Task], assign: list[int], mem, lsimg, ls_bytes: int,
            work_items: int, variant: str = "spu") -> None:
    cl = dev.cl
    recs, groups, lists, params = [], [], [], bytearray()
    start = nlist = 0
    for t, spe in zip(batch, assign):
        enc = getattr(t, "_encoded", None)
        if enc is None or enc[2] != nlist:
            rec, lst = encode_plan(t, nlist)       # once per task, not per launch
            enc = (rec, lst, nlist)
            t._encoded = enc  # type: ignore[attr-defined]
        rec, lst, _ = enc
        p = b"" if t.params is None else np.ascontiguousarray(t.params).tobytes()
        groups.append((start, len(rec), spe, len(params)))
        params += p + bytes(-len(p) % 16)
        recs.append(rec)
        lists.append(lst)
        nlist += len(lst)
        start += len(rec)
    mf = cl.mem_flags
    ops = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.concatenate(recs))
    grp = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.array(groups, np.int32))
    lst_arr = np.concatenate(lists) if nlist else np.zeros((1, 2), np.int32)
    lst = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lst_arr)
    prm = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.frombuffer(bytes(params) or bytes(16), np.uint8))
    ls_used = max(t.plan.ls.used - t.plan.ls.reserved for t in batch)
    ls_used = -(-ls_used // 16) * 16
    if ls_used > dev.local_mem_bytes:
        big = max(batch, key=lambda t: t.plan.ls.used)
        raise KernelError(f"task {big.name!r} needs {ls_used} B of local store data, more than this OpenCL "
                          f"device's {dev.local_mem_bytes} B of local memory ({dev.description})")
    k = dev.kernel(batch[0].kernel, variant=variant)
    try:
        k(dev.queue, (work_items * len(batch),), (work_items,), ops, grp, lst, mem, lsimg,
          cl.LocalMemory(ls_used), prm, np.int32(ls_bytes))
        dev.queue.finish()
    except cl.Error as e:
        raise KernelError(f"kernel {batch[0].kernel!r} failed on tasks {[t.name for t in batch]}: {e}") from None
