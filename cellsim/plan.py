"""DMA plans and local-store layouts: the one place where the MFC's rules and the local-store budget live.

A plan is the exact program of one SPE task: MFC commands (get, put, get-list, put-list), tag waits and
compute steps over local-store buffers. The functional runtime (PoCL) and the timed models both execute the
same plan, so a plan that breaks a rule fails before either runs. Rules (REFERENCES.md, "MFC"):

* a transfer is 1, 2, 4 or 8 bytes naturally aligned with matching low 4 address bits on both ends, or a
  multiple of 16 bytes with both ends 16-byte aligned, and never more than ``mfc.max_transfer_bytes``;
* tags are ``0 .. mfc.tag_groups-1``; a wait names a tag mask;
* a list has at most ``mfc.list_max_elements`` elements, each following the transfer rule, and lives in the
  local store (``mfc.list_element_bytes`` per element, 8-byte aligned);
* buffers plus the reserved code/stack fit ``spe.local_store_bytes``;
* 128-byte alignment is preferred, not required: misaligned commands are counted (``PlanStats``) and the
  timed model charges the extra EIB packets they cause.

The queue depth (16) is a timing rule, not a validity rule: a 17th outstanding command stalls the SPU until
a slot frees, which the simulator models.

The builder also refuses data hazards an SPU programmer would get wrong silently: computing on (or putting
from) a buffer whose get has not been waited on, and overwriting a buffer whose put is still in flight.
"""
from __future__ import annotations


from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Iterable, NamedTuple, Sequence

import numpy as np

from .errors import (DmaAlignmentError, DmaListError, DmaRangeError, DmaSizeError, DmaTagError,
                     LocalStoreOverflow, PlanError)
from .memory import Region

if TYPE_CHECKING:
    from .machine import Machine


class Op(IntEnum):
    """Plan opcodes; the numbers are shared with ``kernels/spe.h``."""
    GET = 1
    PUT = 2
    GETL = 3
    PUTL = 4
    WAIT = 5
    COMPUTE = 6
    IMPORT = 7   # functional only: reload this SPE's local-store image (written by peers' puts)
    EXPORT = 8   # functional only: publish a buffer so peers can get it (the LS is memory-mapped on a Cell)


DMA_OPS = (Op.GET, Op.PUT, Op.GETL, Op.PUTL)
SMALL_SIZES = (1, 2, 4, 8)


@dataclass(frozen=True)
class Buffer:
    """A named range of one task's local store."""
    name: str
    offset: int
    size: int

    def at(self, off: int = 0) -> int:
        return self.offset + off

    def view(self, off: int) -> "Buffer":
        """The buffer from byte ``off`` on: where a DMA list (which fills its target contiguously) lands
        behind data already in the buffer."""
        return Buffer(self.name, self.offset + off, self.size - off)


class LocalStore:
    """The local-store layout of one task: reserved code/stack at the bottom, then 128-byte aligned buffers."""

    def __init__(self, machine: "Machine", task: str, reserved: int | None = None):
        self.machine, self.task = machine, task
        self.capacity = machine.spe.local_store_bytes
        self.reserved = machine.spe.reserved_bytes if reserved is None else reserved
        self.top = self.reserved
        self.buffers: list[Buffer] = []

    def alloc(self, name: str, size: int, align: int | None = None) -> Buffer:
        align = align or self.machine.mfc.best_alignment
        if size <= 0:
            raise PlanError(f"task {self.task!r}: buffer {name!r}: size {size} must be positive")
        base = -(-self.top // align) * align
        if base + size > self.capacity:
            used = sum(b.size for b in self.buffers)
            raise LocalStoreOverflow(
                f"task {self.task!r}: buffer {name!r} ({size} B) does not fit: {self.reserved} B reserved "
                f"+ {used} B of buffers already placed + {size} B = {base + size - (base - self.top)} B "
                f"> local store {self.capacity} B (short by {base + size - self.capacity} B)")
        buf = Buffer(name, base, size)
        self.buffers.append(buf)
        self.top = base + size
        return buf

    @property
    def used(self) -> int:
        return self.top


@dataclass
class PlanStats:
    commands: int = 0
    list_elements: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    misaligned128: int = 0


class Step(NamedTuple):
    """One plan step. For DMA: ``ea`` is a main-memory address, or a peer's local-store offset when
    ``peer >= 0``; ``elements`` holds a list's (ea, size) pairs. For WAIT ``tag`` is a mask. For COMPUTE
    ``fn`` selects the kernel function, ``ls``/``ea`` are its input/output buffer offsets, ``size`` bytes of
    input, ``units`` the amount of work the cost model is charged for, ``arg`` a free integer.

    Immutable, and a named tuple rather than a frozen dataclass: a plan makes one per command, and a frozen
    dataclass's field-by-field ``object.__setattr__`` made it a quarter of a graph's building time."""
    op: Op
    tag: int = 0
    ls: int = 0
    ea: int = 0
    size: int = 0
    peer: int = -1
    elements: tuple = ()
    list_ls: int = 0
    fn: int = 0
    units: float = 0.0
    arg: int = 0
    name: str = ""


_OP_NAMES = {op: op.name.lower() for op in Op}


class Pairs:
    """A list command's (ea, size) elements kept as the [n, 2] array ``pipeline`` built them from, read
    as the tuple of pairs ``getl`` makes (made the first time they are iterated, compared or hashed):
    a frame's plans hold tens of thousands of elements, which the runtime reads from the arrays and only
    the timed models iterate."""

    __slots__ = ("array", "_pairs")

    def __init__(self, array: np.ndarray):
        self.array = array
        self._pairs = None

    def pairs(self) -> tuple:
        if self._pairs is None:
            a = self.array
            self._pairs = tuple(zip(a[:, 0].tolist(), a[:, 1].tolist()))
        return self._pairs

    def __len__(self) -> int:
        return len(self.array)

    def __bool__(self) -> bool:
        return len(self.array) > 0

    def __getitem__(self, i):
        return self.pairs()[i]

    def __iter__(self):
        return iter(self.pairs())

    def __eq__(self, other) -> bool:
        return self.pairs() == (other.pairs() if isinstance(other, Pairs) else other)

    def __hash__(self) -> int:
        return hash(self.pairs())

    def __repr__(self) -> str:
        return repr(self.pairs())

    def __getstate__(self):
        return self.array

    def __setstate__(self, array):
        self.array, self._pairs = array, None


def check_transfer(where: str, size: int, ls: int, ea: int, machine: "Machine") -> None:
    """Raise unless one transfer (a command or a list element) obeys the MFC size and alignment rules."""
    mx = machine.mfc.max_transfer_bytes
    if size <= 0:
        raise DmaSizeError(f"{where}: size {size} B: a transfer moves at least 1 byte")
    if size > mx:
        raise DmaSizeError(f"{where}: size {size} B exceeds the MFC limit of {mx} B per command; "
                           f"split it or use a DMA list")
    if size in SMALL_SIZES:
        if ls % size or ea % size:
            raise DmaAlignmentError(f"{where}: {size}-byte transfer must be naturally aligned "
                                    f"(ls {ls:#x}, ea {ea:#x})")
        if (ls & 15) != (ea & 15):
            raise DmaAlignmentError(f"{where}: {size}-byte transfer needs the same low 4 address bits on "
                                    f"both ends (ls {ls:#x}, ea {ea:#x})")
        return
    if size % 16:
        raise DmaSizeError(f"{where}: size {size} B must be 1, 2, 4, 8 or a multiple of 16")
    if ls % 16 or ea % 16:
        raise DmaAlignmentError(f"{where}: transfers of 16 B or more need 16-byte aligned ends "
                                f"(ls {ls:#x}, ea {ea:#x}, limit: 16)")


class DmaPlan:
    """The checked program of one SPE task. Build it with the methods below; every call validates."""

    def __init__(self, machine: "Machine", task: str, ls: LocalStore | None = None, *,
                 check_hazards: bool = True):
        if machine.kind != "cell":
            raise PlanError(f"task {task!r}: DMA plans are built for a Cell machine (MFC rules, local store); "
                            f"{machine.name!r} is a {machine.kind} machine. Build the graph for cell-be and "
                            f"simulate it on {machine.name!r}")
        self.machine, self.task = machine, task
        self._mfc, self._memory = machine.mfc, machine.memory    # the sections, looked up once
        self.check_hazards = check_hazards
        self.ls = ls or LocalStore(machine, task)
        self.steps: list[Step] = []
        self.stats = PlanStats()
        self.peers: set[int] = set()
        self.uses_image = False
        self._inflight: list[tuple[int, int, int, Op, str]] = []   # (tag, lo, hi, op, name)
        # the (ea, size) pairs of lists built from arrays (``pipeline``), by step index: the executor and
        # the graph's declared-region check read these instead of converting the steps' tuples back
        self.list_arrays: dict[int, np.ndarray] = {}
        # the step ranges ``pipeline`` built, with their main-memory transfers as arrays: (first step, end,
        # gathers (ea, size, step of each), puts (ea, size, step of each)), for the declared-region check
        self.piped: list[tuple[int, int, tuple, tuple]] = []

    # ----------------------------------------------------------------- checks
    def _where(self, what: str) -> str:
        return f"task {self.task!r}: {what} (step {len(self.steps)})"

    def _tag(self, tag: int, what: str) -> None:
        n = self._mfc.tag_groups
        if not (0 <= tag < n):
            raise DmaTagError(f"{self._where(what)}: tag {tag} outside 0..{n - 1}")

    def _in_buffer(self, buf: Buffer, off: int, size: int, what: str) -> int:
        if off < 0 or off + size > buf.size:
            raise DmaRangeError(f"{self._where(what)}: bytes {off}..{off + size} outside local-store buffer "
                                f"{buf.name!r} of {buf.size} B")
        return buf.offset + off

    def _in_region(self, region: "Region", off: int, size: int, what: str) -> int:
        if off < 0 or off + size > region.size:
            raise DmaRangeError(f"{self._where(what)}: bytes {off}..{off + size} outside main-memory region "
                                f"{region.name!r} of {region.size} B")
        ea = region.ea + off
        if ea + size > self._memory.bytes:
            raise DmaRangeError(f"{self._where(what)}: ea {ea:#x}+{size} beyond main memory "
                                f"({self._memory.bytes} B)")
        return ea

    def _hazard(self, lo: int, hi: int, op: Op, what: str) -> None:
        if not self.check_hazards:
            return
        for tag, a, b, o, name in self._inflight:
            if a < hi and lo < b:
                reading = op in (Op.PUT, Op.PUTL, Op.COMPUTE, Op.EXPORT)
                if (o in (Op.GET, Op.GETL)) or (not reading and o in (Op.PUT, Op.PUTL)):
                    raise PlanError(f"{self._where(what)}: local-store bytes {lo}..{hi} are still in flight "
                                    f"in {name} (tag {tag}); wait on tag {tag} first")

    def _count(self, size: int, ls: int, ea: int, out: bool) -> None:
        a = self._mfc.best_alignment
        if ls % a or ea % a or size % a:
            self.stats.misaligned128 += 1
        if out:
            self.stats.bytes_out += size
        else:
            self.stats.bytes_in += size

    # ----------------------------------------------------------------- commands
    def get(self, buf: Buffer, src: "Region | PeerBuffer", size: int, tag: int, *,
            buf_off: int = 0, src_off: int = 0) -> None:
        """Main memory (or a peer SPE's local store) -> this local store."""
        self._dma(Op.GET, buf, src, size, tag, buf_off, src_off)

    def put(self, buf: Buffer, dst: "Region | PeerBuffer", size: int, tag: int, *,
            buf_off: int = 0, dst_off: int = 0) -> None:
        """This local store -> main memory (or a peer SPE's local store)."""
        self._dma(Op.PUT, buf, dst, size, tag, buf_off, dst_off)

    def get_span(self, buf: Buffer, src: "Region | PeerBuffer", size: int, tag: int, *,
                 buf_off: int = 0, src_off: int = 0) -> None:
        """A get of any size, issued as consecutive MFC-sized commands on one tag."""
        mx = self._mfc.max_transfer_bytes
        for off in range(0, size, mx):
            self.get(buf, src, min(mx, size - off), tag, buf_off=buf_off + off, src_off=src_off + off)

    def put_span(self, buf: Buffer, dst: "Region | PeerBuffer", size: int, tag: int, *,
                 buf_off: int = 0, dst_off: int = 0) -> None:
        """A put of any size, issued as consecutive MFC-sized commands on one tag."""
        mx = self._mfc.max_transfer_bytes
        for off in range(0, size, mx):
            self.put(buf, dst, min(mx, size - off), tag, buf_off=buf_off + off, dst_off=dst_off + off)

    def _dma(self, op: Op, buf: Buffer, far, size: int, tag: int, buf_off: int, far_off: int) -> None:
        name = f"{_OP_NAMES[op]} {buf.name!r}"
        self._tag(tag, name)
        ls = self._in_buffer(buf, buf_off, size, name)
        if isinstance(far, PeerBuffer):
            ea = far.check(self, far_off, size, name)
            peer = far.spe
            self.peers.add(peer)
        else:
            ea = self._in_region(far, far_off, size, name)
            peer = -1
        # the common case (whole aligned quadwords within the MFC's limit) inline; anything else through
        # the full rules, which accept small transfers or name the rule broken (the message built only then)
        if not (16 <= size <= self._mfc.max_transfer_bytes and not (size | ls | ea) & 15):
            check_transfer(self._where(f"{name} <-> {getattr(far, 'name', far)!r}"), size, ls, ea, self.machine)
        self._hazard(ls, ls + size, op, name)
        self._count(size, ls, ea, op == Op.PUT)
        self.stats.commands += 1
        self.steps.append(Step(op, tag=tag, ls=ls, ea=ea, size=size, peer=peer, name=name))
        self._inflight.append((tag, ls, ls + size, op, name))

    def getl(self, buf: Buffer, list_buf: Buffer, elements: Sequence[tuple["Region", int, int]], tag: int) -> None:
        """Gather ``(region, offset, size)`` elements contiguously into ``buf`` with one list command."""
        self._list(Op.GETL, buf, list_buf, elements, tag)

    def putl(self, buf: Buffer, list_buf: Buffer, elements: Sequence[tuple["Region", int, int]], tag: int) -> None:
        """Scatter ``buf``'s contiguous bytes to ``(region, offset, size)`` elements with one list command."""
        self._list(Op.PUTL, buf, list_buf, elements, tag)

    def _list(self, op: Op, buf: Buffer, list_buf: Buffer, elements, tag: int) -> None:
        name = f"{op.name.lower()} {buf.name!r}"
        mfc = self._mfc
        self._tag(tag, name)
        n = len(elements)
        self._list_head(name, list_buf, n)
        pairs, off = [], 0
        mx, memb, align = mfc.max_transfer_bytes, self._memory.bytes, mfc.best_alignment
        bsize, boff = buf.size, buf.offset
        misaligned = 0
        for i, (region, roff, size) in enumerate(elements):
            ls, ea = boff + off, region.ea + roff
            # the common case (a whole number of aligned quadwords, in bounds) checked inline; anything
            # else goes through the full checks, which accept small transfers or name the rule broken
            if not (16 <= size <= mx and not (size | ls | ea) & 15 and off + size <= bsize and roff >= 0
                    and roff + size <= region.size and ea + size <= memb):
                where = f"{name} element {i}"
                ls = self._in_buffer(buf, off, size, where)
                ea = self._in_region(region, roff, size, where)
                check_transfer(self._where(where), size, ls, ea, self.machine)
            if ls % align or ea % align or size % align:
                misaligned += 1
            pairs.append((ea, size))
            off += size
        self.stats.misaligned128 += misaligned
        if op == Op.PUTL:
            self.stats.bytes_out += off
        else:
            self.stats.bytes_in += off
        self._hazard(buf.offset, buf.offset + off, op, name)
        self.stats.commands += 1
        self.stats.list_elements += n
        self.steps.append(Step(op, tag=tag, ls=buf.offset, size=off, elements=tuple(pairs),
                               list_ls=list_buf.offset, name=name))
        self._inflight.append((tag, buf.offset, buf.offset + off, op, name))

    def _list_head(self, name: str, list_buf: Buffer, n: int, what: str = "") -> None:
        """A list's own rules: its element count, and its list buffer's alignment and size."""
        mfc = self._mfc
        where = self._where(name) + (f" ({what})" if what else "")
        if not 1 <= n <= mfc.list_max_elements:
            raise DmaListError(f"{where}: list of {n} elements; the MFC takes 1..{mfc.list_max_elements}")
        if list_buf.offset % 8:
            raise DmaListError(f"{where}: list buffer {list_buf.name!r} at {list_buf.offset} must be 8-byte aligned")
        if n * mfc.list_element_bytes > list_buf.size:
            raise DmaListError(f"{where}: {n} elements need {n * mfc.list_element_bytes} B of list buffer "
                               f"{list_buf.name!r}, which has {list_buf.size} B")

    def wait(self, *tags: int) -> None:
        """Block until every command in the named tag groups has completed."""
        mask = 0
        for t in tags:
            self._tag(t, "wait")
            mask |= 1 << t
        self._inflight = [x for x in self._inflight if not (mask >> x[0]) & 1]
        self.steps.append(Step(Op.WAIT, tag=mask, name=f"wait {sorted(tags)}"))

    def double_buffered(self, n: int, fetch, step, *, gets: int = 1, puts: int = 3) -> None:
        """The usual two-buffer pipeline over ``n`` items: ``fetch(i)`` gets item i into buffer i % 2 on
        tag ``gets + i % 2``; ``step(i)`` computes it and puts its results on tag ``puts + i % 2``. Item
        i + 1's fetch is issued before item i is computed, once the put that last used its buffer is done,
        so transfers overlap compute."""
        fetch(0)
        for i in range(n):
            if i + 1 < n:
                if i >= 1:
                    self.wait(puts + (i + 1) % 2)     # the put that last used this buffer
                fetch(i + 1)
            self.wait(gets + i % 2)
            step(i)

    def pipeline(self, bufs: Sequence[Buffer], lists: Sequence[Buffer], gather: "Gather",
                 computes: Sequence[Sequence[dict]], scatter: "Scatter", *, gets: int = 1, puts: int = 3) -> None:
        """``double_buffered`` over ``len(computes)`` items with its work given as arrays, for plans of
        thousands of commands built every frame: item i gathers its ``gather`` elements into
        ``bufs[i % 2]`` with one list (``lists[i % 2]``) on tag ``gets + i % 2``, runs its ``computes``
        (keyword arguments of ``compute``, buffers included), and puts its ``scatter`` commands from
        ``bufs``' other member or the same one on tag ``puts + i % 2``. The commands, waits and order are
        those of ``double_buffered`` with ``getl``, ``compute`` and ``put``, under the same rules; the
        element and transfer rules are checked for all items at once. The two buffers and two list
        buffers must be distinct and nothing may be in flight on them when it starts: then the pipeline's
        waits are what keeps it free of hazards, as in ``double_buffered``."""
        n = len(computes)
        if n == 0:
            return
        own = [*bufs, *lists, *scatter.buffers]
        ranges = sorted({(b.offset, b.offset + b.size) for b in own})
        four = [(b.offset, b.offset + b.size) for b in (*bufs, *lists)]
        if len(set(four)) != 4 or any(a < d and c < b for i, (a, b) in enumerate(four) for (c, d) in four[i + 1:]):
            raise PlanError(f"task {self.task!r}: pipeline: its two buffers and two list buffers must not overlap")
        for lo, hi in ranges:
            self._hazard(lo, hi, Op.GET, "pipeline")
        tags = (gets, gets + 1, puts, puts + 1)
        for t in tags:
            self._tag(t, "pipeline")
        busy = sorted({x[0] for x in self._inflight if x[0] in tags})
        if busy:
            raise PlanError(f"{self._where('pipeline')}: tags {busy} still have commands in flight; the pipeline "
                            f"waits on its own tags, so wait on them first")
        # the gathers: every element's rules at once, then each item's list against its buffers
        g = gather
        item, roff, size = (np.asarray(a, np.int64) for a in (g.item, g.offsets, g.sizes))
        which = np.asarray(g.which, np.int64)
        if len(item) and (np.any(np.diff(item) < 0) or item[0] < 0 or item[-1] >= n):
            raise PlanError(f"task {self.task!r}: pipeline: gather elements must be grouped by item, 0..{n - 1}")
        count = np.bincount(item, minlength=n)
        first = np.cumsum(count) - count
        off = np.cumsum(size) - size
        off -= np.repeat(off[first[count > 0]], count[count > 0])          # the offset within its buffer
        base = np.array([bufs[0].offset, bufs[1].offset], np.int64)[item % 2]
        bsize = np.array([bufs[0].size, bufs[1].size], np.int64)[item % 2]
        ls = base + off
        reg_ea = np.array([r.ea for r in g.regions], np.int64)[which]
        reg_size = np.array([r.size for r in g.regions], np.int64)[which]
        ea = reg_ea + roff
        lmax, esz = self._mfc.list_max_elements, self._mfc.list_element_bytes
        lsize = np.array([lists[0].size, lists[1].size])[np.arange(n) % 2]
        lalign = np.array([lists[0].offset % 8, lists[1].offset % 8])[np.arange(n) % 2]
        for i in np.nonzero((count < 1) | (count > lmax) | (count * esz > lsize) | (lalign != 0))[0][:1]:
            self._list_head(f"getl {bufs[i % 2].name!r}", lists[i % 2], int(count[i]), f"item {i}")   # raises
        mis_g = self._transfers(size, off, bsize, ls, roff, reg_size, ea,
                                lambda j: (bufs[int(item[j]) % 2], g.regions[int(which[j])],
                                           f"getl {bufs[int(item[j]) % 2].name!r} element {int(j - first[item[j]])}"))
        pair_arr = np.stack([ea, size], axis=1)
        filled = np.bincount(item, weights=size, minlength=n).astype(np.int64)
        # the scatters: each a put of one item from one of the buffers
        sc = scatter
        s_item, s_buf, s_off, s_dst, s_size = (np.asarray(x, np.int64) for x in
                                                (sc.item, sc.buffer, sc.offsets, sc.dst_offsets, sc.sizes))
        if len(s_item) and (np.any(np.diff(s_item) < 0) or s_item[0] < 0 or s_item[-1] >= n):
            raise PlanError(f"task {self.task!r}: pipeline: scatter commands must be grouped by item, 0..{n - 1}")
        s_count = np.bincount(s_item, minlength=n)
        sb_off = np.array([b.offset for b in sc.buffers], np.int64)[s_buf]
        sb_size = np.array([b.size for b in sc.buffers], np.int64)[s_buf]
        s_ls, s_ea = sb_off + s_off, sc.region.ea + s_dst
        mis_s = self._transfers(s_size, s_off, sb_size, s_ls, s_dst, sc.region.size, s_ea,
                                lambda j: (sc.buffers[int(s_buf[j])], sc.region,
                                           f"put {sc.buffers[int(s_buf[j])].name!r}"))
        # every step made up front: the commands' and waits' records are immutable, so shared. Made with
        # tuple.__new__ (a named tuple's own __new__ is a Python call a step), each list's elements sliced
        # once, and the computes whose buffer ranges are checked already made here directly
        N, new_ = Op, tuple.__new__
        put_names = [f"put {b.name!r}" for b in sc.buffers]
        puts_made = [new_(Step, (N.PUT, tag, ls_, ea_, sz, -1, (), 0, 0, 0.0, 0, put_names[bi]))
                     for tag, ls_, ea_, sz, bi in zip((puts + s_item % 2).tolist(), s_ls.tolist(), s_ea.tolist(),
                                                      s_size.tolist(), s_buf.tolist())]
        first_l, count_l, filled_l = first.tolist(), count.tolist(), filled.tolist()
        elems = [pair_arr[f:f + c] for f, c in zip(first_l, count_l)]
        getl_names = [f"getl {b.name!r}" for b in bufs]
        gb, lb = [bufs[0].offset, bufs[1].offset], [lists[0].offset, lists[1].offset]
        getls = [new_(Step, (N.GETL, gets + i % 2, gb[i % 2], 0, filled_l[i], -1, Pairs(elems[i]), lb[i % 2], 0,
                             0.0, 0, getl_names[i % 2])) for i in range(n)]
        wait_get, wait_put = ([new_(Step, (N.WAIT, 1 << t, 0, 0, 0, -1, (), 0, 0, 0.0, 0, f"wait [{t}]")) for t in (a, a + 1)]
                              for a in (gets, puts))
        s_first = (np.cumsum(s_count) - s_count).tolist()
        s_end = np.cumsum(s_count).tolist()
        steps, arrays, checked = self.steps, self.list_arrays, {}
        append, extend, make, known = steps.append, steps.extend, self._compute_step, checked.get
        C = N.COMPUTE

        def compute(c: dict) -> Step:
            size = c["size"]
            dst_size = c.get("dst_size")
            dst_size = size if dst_size is None else dst_size
            ab = known((id(c["src"]), id(c["dst"]), size, dst_size, c.get("src_off", 0), c.get("dst_off", 0)))
            if ab is None:                     # these ranges' first use: checked (and remembered)
                return make(checked=checked, **c)
            units = c.get("units")
            return new_(Step, (C, 0, ab[0], ab[1], size, -1, (), 0, c["fn"], float(size if units is None else units),
                               c.get("arg", 0), c.get("name") or f"compute fn {c['fn']}"))

        start = len(steps)
        getl_at, put_start = [start] + [0] * (n - 1), [0] * n
        arrays[start] = elems[0]
        append(getls[0])
        for i in range(n):
            if i + 1 < n:
                if i >= 1:
                    append(wait_put[(i + 1) % 2])     # the put that last used this buffer
                j = len(steps)
                getl_at[i + 1] = j
                arrays[j] = elems[i + 1]
                append(getls[i + 1])
            append(wait_get[i % 2])
            for c in computes[i]:
                append(compute(c))
            put_start[i] = len(steps)
            extend(puts_made[s_first[i]:s_end[i]])
        put_at = (np.repeat(np.array(put_start, np.int64), s_count) + np.arange(len(puts_made), dtype=np.int64)
                  - np.repeat(np.array(s_first, np.int64), s_count))
        self.piped.append((start, len(steps), (ea, size, np.array(getl_at, np.int64)[item]), (s_ea, s_size, put_at)))
        # in flight at the end: the last two items' puts (each earlier one's tag has been waited on since)
        lo = s_first[max(0, n - 2)]
        self._inflight += [(s.tag, s.ls, s.ls + s.size, N.PUT, s.name) for s in puts_made[lo:]]
        st = self.stats
        st.commands += n + len(puts_made)
        st.list_elements += len(pair_arr)
        st.bytes_in += int(size.sum())
        st.bytes_out += int(s_size.sum())
        st.misaligned128 += int(mis_g.sum()) + int(mis_s.sum())

    def _transfers(self, size, off, bsize, ls, roff, rsize, ea, name_of) -> np.ndarray:
        """The transfer and range rules over arrays of transfers (``pipeline``): ``size`` bytes between
        ``off`` of a local-store buffer of ``bsize`` B (at ``ls``) and ``roff`` of a region of ``rsize`` B
        (at ``ea``). The common case (whole aligned quadwords within the MFC's limit, in bounds) is
        checked at once; any other transfer goes through the scalar checks, which accept small transfers
        or name the rule broken (``name_of(j)``: transfer j's buffer, region and name). Returns which
        transfers are not 128-byte aligned."""
        ok = ((size >= 16) & (size <= self._mfc.max_transfer_bytes) & (((size | ls | ea) & 15) == 0)
              & (off >= 0) & (off + size <= bsize) & (roff >= 0) & (roff + size <= rsize)
              & (ea + size <= self._memory.bytes))
        for j in np.nonzero(~ok)[0]:
            buf, region, where = name_of(j)
            self._in_buffer(buf, int(off[j]), int(size[j]), where)
            self._in_region(region, int(roff[j]), int(size[j]), where)
            check_transfer(self._where(where), int(size[j]), int(ls[j]), int(ea[j]), self.machine)
        a = self._mfc.best_alignment
        return (ls % a != 0) | (ea % a != 0) | (size % a != 0)

    def wait_all(self) -> None:
        tags = sorted({x[0] for x in self._inflight})
        if tags:
            self.wait(*tags)

    def compute(self, fn: int, src: Buffer, dst: Buffer, size: int, *, units: float | None = None,
                arg: int = 0, src_off: int = 0, dst_off: int = 0, dst_size: int | None = None,
                name: str = "") -> None:
        """Run kernel function ``fn`` over ``size`` bytes of ``src`` into ``dst_size`` (default ``size``)
        bytes of ``dst`` (may be the same buffer)."""
        self.steps.append(self._compute_step(fn, src, dst, size, units=units, arg=arg, src_off=src_off,
                                             dst_off=dst_off, dst_size=dst_size, name=name))

    def _compute_step(self, fn: int, src: Buffer, dst: Buffer, size: int, *, units: float | None = None,
                      arg: int = 0, src_off: int = 0, dst_off: int = 0, dst_size: int | None = None,
                      name: str = "", checked: dict | None = None) -> Step:
        """``compute``'s checked step. ``checked``: the buffer ranges already checked while nothing in
        flight has changed (``pipeline``'s items), so that each distinct range is checked once."""
        what = name or f"compute fn {fn}"
        dst_size = size if dst_size is None else dst_size
        key = (id(src), id(dst), size, dst_size, src_off, dst_off)    # the buffers live while ``checked`` does
        ab = checked.get(key) if checked is not None else None
        if ab is None:
            a = self._in_buffer(src, src_off, size, what)
            b = self._in_buffer(dst, dst_off, dst_size, what)
            self._hazard(a, a + size, Op.COMPUTE, what)
            self._hazard(b, b + dst_size, Op.GET, what)
            ab = (a, b)
            if checked is not None:
                checked[key] = ab
        return Step(Op.COMPUTE, 0, ab[0], ab[1], size, -1, (), 0, fn, float(size if units is None else units),
                    arg, what)

    def set_units(self, index: int, units: float) -> None:
        """Charge compute step ``index`` ``units`` of work (data-dependent work measured by a functional
        run, e.g. the feature evaluations a cascade actually did); the models see it at the next run."""
        self.set_units_many([index], [units])

    def set_units_many(self, indices, units) -> None:
        """``set_units`` for many compute steps at once (a detection frame recharges thousands)."""
        steps, k = self.steps, Step._fields.index("units")
        for i, u in zip(indices, units):
            s = steps[i]
            if s.op != Op.COMPUTE:
                raise PlanError(f"task {self.task!r}: step {i} is {s.op.name}, not a compute step")
            steps[i] = tuple.__new__(Step, (*s[:k], float(u), *s[k + 1:]))
        if hasattr(self, "_compiled"):
            del self._compiled

    def export(self, buf: Buffer) -> None:
        self._hazard(buf.offset, buf.offset + buf.size, Op.EXPORT, f"export {buf.name!r}")
        self.uses_image = True
        self.steps.append(Step(Op.EXPORT, ls=buf.offset, size=buf.size, name=f"export {buf.name!r}"))

    def import_(self, buf: Buffer) -> None:
        self.uses_image = True
        self.steps.append(Step(Op.IMPORT, ls=buf.offset, size=buf.size, name=f"import {buf.name!r}"))

    def finish(self) -> "DmaPlan":
        """Close the plan: every command must have been waited on before the task ends."""
        if self._inflight:
            tags = sorted({x[0] for x in self._inflight})
            raise PlanError(f"task {self.task!r}: plan ends with commands still in flight on tags {tags}; "
                            f"wait on them before the task completes")
        return self

    def dma_steps(self) -> Iterable[Step]:
        return (s for s in self.steps if s.op in DMA_OPS)


class Gather(NamedTuple):
    """``pipeline``'s gathers as arrays: element ``j`` of item ``item[j]``'s list moves ``sizes[j]`` bytes
    from ``offsets[j]`` of ``regions[which[j]]`` (elements grouped by item, in order)."""
    regions: tuple
    item: "np.ndarray"
    which: "np.ndarray"
    offsets: "np.ndarray"
    sizes: "np.ndarray"


class Scatter(NamedTuple):
    """``pipeline``'s puts as arrays: command ``j`` of item ``item[j]`` puts ``sizes[j]`` bytes from
    ``offsets[j]`` of ``buffers[buffer[j]]`` to ``dst_offsets[j]`` of ``region`` (grouped by item)."""
    region: "Region"
    buffers: tuple
    item: "np.ndarray"
    buffer: "np.ndarray"
    offsets: "np.ndarray"
    dst_offsets: "np.ndarray"
    sizes: "np.ndarray"


@dataclass(frozen=True)
class PeerBuffer:
    """A buffer in another SPE's local store, addressed through the memory-mapped LS alias."""
    spe: int
    buffer: Buffer
    name: str = field(default="")

    def check(self, plan: DmaPlan, off: int, size: int, what: str) -> int:
        if not 0 <= self.spe < plan.machine.spe.count:
            raise DmaRangeError(f"{plan._where(what)}: peer SPE {self.spe} outside 0..{plan.machine.spe.count - 1}")
        if off < 0 or off + size > self.buffer.size:
            raise DmaRangeError(f"{plan._where(what)}: bytes {off}..{off + size} outside SPE{self.spe}'s buffer "
                                f"{self.buffer.name!r} of {self.buffer.size} B")
        return self.buffer.offset + off


def stream_plan(plan: DmaPlan, src: "Region", dst: "Region", chunk: int, *, fn: int, arg: int = 0,
                buffers: int = 2, src_off: int = 0, dst_off: int = 0, nbytes: int | None = None,
                units_per_byte: float = 1.0) -> DmaPlan:
    """Stream ``nbytes`` of ``src`` through the local store in ``chunk``-byte pieces, ``buffers``-deep.

    Chunk i lives in buffer i % buffers and uses tag i % buffers for its get and tag buffers + i % buffers
    for its put: the get of chunk i+buffers-1 overlaps the compute of chunk i (double buffering when 2).
    """
    nbytes = src.size - src_off if nbytes is None else nbytes
    bufs = [plan.ls.alloc(f"stream{i}", chunk) for i in range(buffers)]
    n = -(-nbytes // chunk)
    sizes = [min(chunk, nbytes - i * chunk) for i in range(n)]

    def issue(i):
        b = i % buffers
        plan.wait(buffers + b) if i >= buffers else None
        plan.get(bufs[b], src, sizes[i], b, src_off=src_off + i * chunk)

    for i in range(min(buffers - 1, n)):
        issue(i)
    for i in range(n):
        if i + buffers - 1 < n:
            issue(i + buffers - 1)
        b = i % buffers
        plan.wait(b)
        plan.compute(fn, bufs[b], bufs[b], sizes[i], units=sizes[i] * units_per_byte, arg=arg)
        plan.put(bufs[b], dst, sizes[i], buffers + b, dst_off=dst_off + i * chunk)
    plan.wait_all()
    return plan.finish()
