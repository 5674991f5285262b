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

    def parts(self, names: Sequence[str], sizes: Sequence[int], align: int) -> "list[Buffer]":
        """Consecutive named parts of this buffer, each starting ``align``-aligned: one item's buffers laid
        in a slot sized by ``parts_bytes`` for the largest item, where items differ in which part is
        biggest (sizing each part by its own largest could need more than any one item does)."""
        out = []
        for name, size, off in zip(names, sizes, _part_offsets(sizes, align), strict=True):
            if size <= 0 or off + size > self.size:
                raise PlanError(f"buffer {self.name!r}: part {name!r} ({size} B at {off}) does not fit its "
                                f"{self.size} B")
            out.append(Buffer(name, self.offset + off, size))
        return out


def _part_offsets(sizes: Sequence[int], align: int) -> list[int]:
    """Where ``Buffer.parts`` lays parts of ``sizes``: each ``align``-aligned after the one before."""
    offs, end = [], 0
    for size in sizes:
        offs.append(-(-end // align) * align)
        end = offs[-1] + size
    return offs


def parts_bytes(sizes: Sequence[int], align: int) -> int:
    """The bytes ``Buffer.parts`` needs for parts of ``sizes`` (from an ``align``-aligned start)."""
    return _part_offsets(sizes, align)[-1] + sizes[-1] if len(sizes) else 0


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
            pad = base - self.reserved - used          # every buffer's alignment padding, this one's included
            raise LocalStoreOverflow(
                f"task {self.task!r}: buffer {name!r} ({size} B) does not fit: {self.reserved} B reserved "
                f"+ {used} B of buffers already placed + {size} B"
                + (f" + {pad} B of alignment padding" if pad else "")
                + f" = {base + size} B > local store {self.capacity} B (short by {base + size - self.capacity} B)")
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


# what a DmaPlan holds (``__init__``'s attributes): ``readdressed`` copies these and nothing a run or a
# timing caches on a plan
_PLAN_STATE = ("machine", "task", "_mfc", "_memory", "check_hazards", "ls", "_steps", "_blocks", "stats", "peers",
               "uses_image", "_inflight", "piped")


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
        self._steps: list[Step | None] = []   # ``steps``: None where a ``_Block`` still holds them
        self._blocks: list[_Block] = []
        self.stats = PlanStats()
        self.peers: set[int] = set()
        self.uses_image = False
        self._inflight: list[tuple[int, int, int, Op, str]] = []   # (tag, lo, hi, op, name)
        # the step ranges ``pipeline`` built, with their main-memory transfers as arrays: (first step, end,
        # gathers (ea, size, step of each), puts (ea, size, step of each)), for the declared-region check
        self.piped: list[tuple[int, int, tuple, tuple]] = []

    # ----------------------------------------------------------------- checks
    @property
    def steps(self) -> list[Step]:
        """The plan's steps in order (the ranges ``pipeline`` keeps as arrays made into ``Step`` tuples the
        first time they are read)."""
        if self._blocks:
            for b in self._blocks:
                self._steps[b.start:b.start + len(b)] = b.steps()
            self._blocks = []
        return self._steps

    def readdressed(self, ea) -> "DmaPlan":
        """A copy of this plan, made by one ``pipelines`` call, whose gathers' list elements read from the
        main-memory addresses ``ea`` (one per element, in the order the gathers listed them) instead: the
        same steps, sizes, buffers and puts. For a plan whose shape stays while its data moves (the
        matcher's search windows each frame): the new addresses are checked here as a list's elements are
        (size and alignment rules, within main memory), and the regions they fall in by the graph's
        ``spe_tasks``, as any plan's are; the 128-byte alignment count is taken again. The copy shares
        nothing a run or a timing may change (its steps and blocks are its own)."""
        if len(self._blocks) != 1 or len(self.piped) != 1:
            raise PlanError(f"task {self.task!r}: readdressed: a plan made by one pipeline, not yet read "
                            f"step by step, has one block ({len(self._blocks)} here)")
        blk = self._blocks[0]
        ea = np.asarray(ea, np.int64).reshape(-1)
        if len(ea) != len(blk.pairs):
            raise PlanError(f"task {self.task!r}: readdressed: {len(ea)} addresses for {len(blk.pairs)} list "
                            f"elements")
        a = self._mfc.best_alignment
        shape = self.__dict__.get("_shape_of_lists")
        if shape is None:               # what the elements' rules need of the plan's shape, once per plan
            size = blk.pairs[:, 1]
            lists = blk.lists
            el0, nel = blk.col["el0"][lists], blk.col["nel"][lists]
            inner = np.cumsum(size) - size                # each element's place in its list's buffer
            inner -= np.repeat(inner[el0], nel)
            ls = np.repeat(blk.col["ls"][lists], nel) + inner
            small = size < 16
            shape = self._shape_of_lists = (size, ls, small, bool(small.any()), size | ls,
                                            int(((size | ls | blk.pairs[:, 0]) % a != 0).sum()))
        size, ls, small, any_small, size_ls, old_mis = shape
        ok = (ea >= 0) & (ea + size <= self._memory.bytes)
        if any_small:
            ok &= np.where(small, (ea % np.maximum(size, 1) == 0) & ((ea & 15) == (ls & 15)), (ea & 15) == 0)
        else:
            ok &= (ea & 15) == 0
        if not ok.all():
            j = int(np.argmin(ok))
            check_transfer(self._where(f"readdressed list element {j}"), int(size[j]), int(ls[j]), int(ea[j]),
                           self.machine)
            raise DmaRangeError(f"{self._where(f'readdressed list element {j}')}: ea {int(ea[j]):#x}+"
                                f"{int(size[j])} outside main memory ({self._memory.bytes} B)")
        out = DmaPlan.__new__(DmaPlan)
        out.__dict__.update({k: self.__dict__[k] for k in _PLAN_STATE})
        out._steps = list(self._steps)
        out._blocks = [_Block(blk.start, blk.op, blk.col, blk.units, blk.names, np.stack([ea, size], 1),
                              blk.rec, blk.lists)]
        start, end, gets, puts = self.piped[0]
        out.piped = [(start, end, (ea, gets[1], gets[2]), puts)]
        out.stats = PlanStats(**{**vars(self.stats), "misaligned128": self.stats.misaligned128
                                 - old_mis + int(((size_ls | ea) % a != 0).sum())})
        out._inflight = list(self._inflight)
        out.peers = set(self.peers)
        return out

    def _where(self, what: str, step: int | None = None) -> str:
        return f"task {self.task!r}: {what} (step {len(self._steps) if step is None else step})"

    def _tag(self, tag: int, what: str) -> None:
        n = self._mfc.tag_groups
        if not (0 <= tag < n):
            raise DmaTagError(f"{self._where(what)}: tag {tag} outside 0..{n - 1}")

    def _in_buffer(self, buf: Buffer, off: int, size: int, what: str, step: int | None = None) -> int:
        if off < 0 or off + size > buf.size:
            raise DmaRangeError(f"{self._where(what, step)}: bytes {off}..{off + size} outside local-store buffer "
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
        self._steps.append(Step(op, tag=tag, ls=ls, ea=ea, size=size, peer=peer, name=name))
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
        self._steps.append(Step(op, tag=tag, ls=buf.offset, size=off, elements=tuple(pairs),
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
        self._steps.append(Step(Op.WAIT, tag=mask, name=f"wait {sorted(tags)}"))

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
                 computes: "Computes | Sequence[Sequence[dict]]", scatter: "Scatter", *, gets: int = 1,
                 puts: int = 3) -> None:
        """``double_buffered`` over the items with its work given as arrays, for plans of thousands of
        commands built every frame: item i gathers its ``gather`` elements into ``bufs[i % 2]`` with one
        list (``lists[i % 2]``) on tag ``gets + i % 2``, runs its ``computes`` (a ``Computes``, or per item
        a list of ``compute``'s keyword arguments, buffers included), and puts its ``scatter`` commands
        from ``bufs``' other member or the same one on tag ``puts + i % 2``. The commands, waits and order
        are those of ``double_buffered`` with ``getl``, ``compute`` and ``put``, under the same rules and
        the same hazard checks, checked over the arrays at once. The two buffers and two list buffers must
        be distinct and nothing may be in flight on them when it starts. ``pipelines`` does this for the
        plans of many tasks in one pass.

        The steps are kept as arrays (``_Block``): the functional runtime encodes its records from them
        directly, and ``steps`` makes the ``Step`` tuples the models read the first time it is asked."""
        if not isinstance(computes, Computes):
            computes = Computes.from_dicts(computes)
        if computes.items == 0:
            return
        pipelines([self], [computes.items], [bufs], [lists], gather, computes._replace(buffers=(computes.buffers,)),
                  scatter._replace(buffers=(tuple(scatter.buffers),)), gets=gets, puts=puts)

    def wait_all(self) -> None:
        tags = sorted({x[0] for x in self._inflight})
        if tags:
            self.wait(*tags)

    def compute(self, fn: int, src: Buffer, dst: Buffer, size: int, *, units: float | None = None,
                arg: int = 0, src_off: int = 0, dst_off: int = 0, dst_size: int | None = None,
                name: str = "") -> None:
        """Run kernel function ``fn`` over ``size`` bytes of ``src`` into ``dst_size`` (default ``size``)
        bytes of ``dst`` (may be the same buffer)."""
        self._steps.append(self._compute_step(fn, src, dst, size, units=units, arg=arg, src_off=src_off,
                                             dst_off=dst_off, dst_size=dst_size, name=name))

    def _compute_step(self, fn: int, src: Buffer, dst: Buffer, size: int, *, units: float | None = None,
                      arg: int = 0, src_off: int = 0, dst_off: int = 0, dst_size: int | None = None,
                      name: str = "") -> Step:
        """``compute``'s checked step."""
        what = name or f"compute fn {fn}"
        dst_size = size if dst_size is None else dst_size
        a = self._in_buffer(src, src_off, size, what)
        b = self._in_buffer(dst, dst_off, dst_size, what)
        self._hazard(a, a + size, Op.COMPUTE, what)
        self._hazard(b, b + dst_size, Op.GET, what)
        return Step(Op.COMPUTE, 0, a, b, size, -1, (), 0, fn, float(size if units is None else units), arg, what)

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
        self._steps.append(Step(Op.EXPORT, ls=buf.offset, size=buf.size, name=f"export {buf.name!r}"))

    def import_(self, buf: Buffer) -> None:
        self.uses_image = True
        self._steps.append(Step(Op.IMPORT, ls=buf.offset, size=buf.size, name=f"import {buf.name!r}"))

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


class Computes(NamedTuple):
    """``pipeline``'s computes as arrays, grouped by item: compute ``j`` of item ``item[j]`` runs kernel
    function ``fn[j]`` over ``size[j]`` bytes of ``buffers[src[j]]`` from ``src_off[j]`` into
    ``dst_size[j]`` bytes (default ``size``) of ``buffers[dst[j]]`` from ``dst_off[j]``, is charged
    ``units[j]`` of work (default its size) and passed ``arg[j]``; its step is named ``names[name[j]]``
    (without names, ``compute fn N``). ``items``: the pipeline's item count (an item may have no compute).
    Any field but ``item`` may be a scalar, the same for every compute."""
    items: int
    buffers: tuple
    item: "np.ndarray"
    fn: object
    src: object
    dst: object
    size: object
    dst_size: object = None
    units: object = None
    arg: object = 0
    src_off: object = 0
    dst_off: object = 0
    names: tuple = ()
    name: object = 0

    @classmethod
    def from_dicts(cls, computes: Sequence[Sequence[dict]]) -> "Computes":
        """Per item a list of ``compute``'s keyword arguments (buffers included), as arrays."""
        bufs: list = []
        where: dict = {}
        names: dict = {}
        rows = []
        for i, cs in enumerate(computes):
            for d in cs:
                for key in ("src", "dst"):
                    if id(d[key]) not in where:
                        where[id(d[key])] = len(bufs)
                        bufs.append(d[key])
                size = d["size"]
                dst_size, units = d.get("dst_size"), d.get("units")
                nm = d.get("name") or f"compute fn {d['fn']}"
                rows.append((i, d["fn"], where[id(d["src"])], where[id(d["dst"])], size,
                             size if dst_size is None else dst_size, size if units is None else units,
                             d.get("arg", 0), d.get("src_off", 0), d.get("dst_off", 0), names.setdefault(nm, len(names))))
        cols = list(zip(*rows)) if rows else [()] * 11
        a = [np.array(x, np.float64 if k == 6 else np.int64) for k, x in enumerate(cols)]
        return cls(len(computes), tuple(bufs), *a[:10], names=tuple(names), name=a[10])

    def arrays(self):
        """(item, fn, src, dst, size, dst_size, units, arg, src_off, dst_off, name, names): arrays of one
        length, ``units`` float64, the rest int64, and the step names ``name`` indexes."""
        i64 = np.int64
        item = np.asarray(self.item, i64)
        k = len(item)

        def col(x, dtype=i64):
            return np.broadcast_to(np.asarray(x, dtype), (k,))
        size = col(self.size)
        dst_size = size if self.dst_size is None else col(self.dst_size)
        units = size.astype(np.float64) if self.units is None else col(self.units, np.float64)
        fn = col(self.fn)
        if self.names:
            name, names = col(self.name), list(self.names)
        else:
            fns, name = np.unique(fn, return_inverse=True)
            name, names = name.astype(i64).reshape(k), [f"compute fn {f}" for f in fns.tolist()]
        return (item, fn, col(self.src), col(self.dst), size, dst_size, units, col(self.arg), col(self.src_off),
                col(self.dst_off), name, names)


def item_numbers(counts) -> np.ndarray:
    """Each item's number within its plan, for items numbered on from plan to plan (``pipelines``' order):
    plan p has ``counts[p]`` of them. An item's buffers are its number's parity."""
    counts = np.asarray(counts, np.int64)
    return np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)


_OPS = {int(op): op for op in Op}


class _Block:
    """A range of steps ``pipeline`` made, kept as columns: the runtime takes their records (``records``),
    and ``steps`` makes the ``Step`` tuples (what the models read) the first time a plan's steps are asked
    for. ``pairs``: every list's (ea, size) elements, in order; ``rec``: the steps' records with the lists'
    elements numbered from the block's first, ``lists``: which steps are lists."""

    __slots__ = ("start", "op", "col", "units", "names", "pairs", "rec", "lists")

    def __init__(self, start: int, op: np.ndarray, col: dict, units: np.ndarray, names: list, pairs: np.ndarray,
                 rec: np.ndarray, lists: np.ndarray):
        self.start, self.op, self.col, self.units, self.names, self.pairs = start, op, col, units, names, pairs
        self.rec, self.lists = rec, lists

    def __len__(self) -> int:
        return len(self.op)

    def steps(self) -> list[Step]:
        c, names, new_ = self.col, self.names, tuple.__new__
        els: list = [()] * len(self.op)
        for p, a, k in zip(self.lists.tolist(), c["el0"][self.lists].tolist(), c["nel"][self.lists].tolist()):
            els[p] = Pairs(self.pairs[a:a + k])
        return [new_(Step, (_OPS[o], t, ls, ea, s, -1, e, ll, f, u, a, names[nm]))
                for o, t, ls, ea, s, e, ll, f, u, a, nm in
                zip(self.op.tolist(), c["tag"].tolist(), c["ls"].tolist(), c["ea"].tolist(), c["size"].tolist(),
                    els, c["list_ls"].tolist(), c["fn"].tolist(), self.units.tolist(), c["arg"].tolist(),
                    c["name"].tolist())]

    def records(self, nlist: int) -> np.ndarray:
        """The steps' int32 records (``kernels/spe.h``, as ``runtime.executor.encode_plan`` lays them out),
        ``nlist`` the index of the block's first list element among the plan's."""
        rec = self.rec.copy()
        rec[self.lists, 5] += nlist
        return rec


def _records(op: np.ndarray, c: dict, base: np.ndarray) -> np.ndarray:
    """``pipelines``' steps as int32 records (``kernels/spe.h``): ``base`` each step's local store's reserved
    bytes (the kernel's local store holds the data area only), lists' elements numbered as in ``el0``."""
    gl, pu, wt, cp = op == Op.GETL, op == Op.PUT, op == Op.WAIT, op == Op.COMPUTE
    rec = np.zeros((len(op), 8), np.int64)
    rec[:, 0] = op
    rec[:, 1] = np.where(cp, 0, np.where(wt & (c["tag"] >= 1 << 31), c["tag"] - (1 << 32), c["tag"]))
    rec[:, 2] = np.where(wt, 0, c["ls"] - base)
    rec[:, 3] = np.where(pu, c["ea"], np.where(cp, c["ea"] - base, 0))
    rec[:, 4] = c["size"]
    rec[:, 5] = np.where(pu, -1, np.where(gl, c["el0"], np.where(cp, c["fn"], 0)))
    rec[:, 6] = np.where(gl, c["nel"], np.where(cp, c["arg"], 0))
    return rec.astype(np.int32)


def pipelines(plans: Sequence[DmaPlan], items, bufs: Sequence[Sequence[Buffer]], lists: Sequence[Sequence[Buffer]],
              gather: Gather, computes: Computes, scatter: Scatter, *, gets: int = 1, puts: int = 3) -> None:
    """``DmaPlan.pipeline`` for many plans at once (an SPE task each, of one graph), checked and laid out
    over arrays of all their items together: the per-plan work is a few slices. Plan ``p`` has
    ``items[p]`` items, numbered on from the plan before's (the arrays' ``item`` columns are these
    numbers, grouped by plan in order), its two buffers ``bufs[p]`` and list buffers ``lists[p]``;
    ``computes.buffers[p]`` and ``scatter.buffers[p]`` are its tuples of the buffers their ``src``,
    ``dst`` and ``buffer`` columns index. Every plan gets the steps ``pipeline`` would give it alone."""
    i64 = np.int64
    P = len(plans)
    counts_p = np.asarray(items, i64).reshape(P)
    if not P:
        return
    if np.any(counts_p < 1):
        raise PlanError(f"task {plans[int(np.argmin(counts_p))].task!r}: pipeline: a plan with no items")
    m0 = plans[0]
    if any(plan.machine is not m0.machine for plan in plans):
        raise PlanError(f"pipeline: tasks {[plan.task for plan in plans]} are planned for different machines")
    mfc, memb = m0._mfc, m0._memory.bytes
    tags = (gets, gets + 1, puts, puts + 1)
    for p, plan in enumerate(plans):
        own = [*bufs[p], *lists[p], *scatter.buffers[p]]
        four = [(b.offset, b.offset + b.size) for b in (*bufs[p], *lists[p])]
        if len(set(four)) != 4 or any(a < d and c < b for i, (a, b) in enumerate(four) for (c, d) in four[i + 1:]):
            raise PlanError(f"task {plan.task!r}: pipeline: its two buffers and two list buffers must not overlap")
        if plan._inflight:
            for lo, hi in sorted({(b.offset, b.offset + b.size) for b in own}):
                plan._hazard(lo, hi, Op.GET, "pipeline")
        for t in tags:
            plan._tag(t, "pipeline")
        busy = sorted({x[0] for x in plan._inflight if x[0] in tags})
        if busy:
            raise PlanError(f"{plan._where('pipeline')}: tags {busy} still have commands in flight; the pipeline "
                            f"waits on its own tags, so wait on them first")
    N = int(counts_p.sum())
    p_start = np.cumsum(counts_p) - counts_p                  # each plan's first item
    pidx = np.repeat(np.arange(P, dtype=i64), counts_p)       # each item's plan
    li = item_numbers(counts_p)                               # and its number in the plan
    par = li % 2
    gb = np.array([[b.offset for b in bb] for bb in bufs], i64).reshape(P, 2)
    gsz = np.array([[b.size for b in bb] for bb in bufs], i64).reshape(P, 2)
    lb = np.array([[b.offset for b in bb] for bb in lists], i64).reshape(P, 2)
    lsz = np.array([[b.size for b in bb] for bb in lists], i64).reshape(P, 2)

    def grouped(x, what):
        if len(x) and (np.any(x[1:] < x[:-1]) or x[0] < 0 or x[-1] >= N):
            raise PlanError(f"task {plans[0].task!r}{' (of several)' if P > 1 else ''}: pipeline: {what} must be "
                            f"grouped by item, 0..{N - 1}")

    # the gathers: every element's rules at once, then each item's list against its buffers
    g = gather
    item, roff, size = (np.asarray(a, i64) for a in (g.item, g.offsets, g.sizes))
    which = np.asarray(g.which, i64)
    grouped(item, "gather elements")
    count = np.bincount(item, minlength=N)
    first = np.cumsum(count) - count
    off = np.cumsum(size) - size
    off -= np.repeat(off[first[count > 0]], count[count > 0])          # the offset within its buffer
    e_plan, e_par = pidx[item], par[item]
    ls = gb[e_plan, e_par] + off
    ea = np.array([r.ea for r in g.regions], i64)[which] + roff
    reg_size = np.array([r.size for r in g.regions], i64)[which]
    lmax, esz = mfc.list_max_elements, mfc.list_element_bytes
    for i in np.nonzero((count < 1) | (count > lmax) | (count * esz > lsz[pidx, par]) | (lb[pidx, par] % 8 != 0))[0][:1]:
        p, k = int(pidx[i]), int(par[i])
        plans[p]._list_head(f"getl {bufs[p][k].name!r}", lists[p][k], int(count[i]), f"item {int(li[i])}")  # raises

    def g_names(j):
        p, k = int(e_plan[j]), int(e_par[j])
        return (plans[p], bufs[p][k], g.regions[int(which[j])], f"getl {bufs[p][k].name!r} element {int(j - first[item[j]])}")
    mis_g = _transfer_rules(mfc, memb, size, off, gsz[e_plan, e_par], ls, roff, reg_size, ea, g_names)
    filled = np.bincount(item, weights=size, minlength=N).astype(i64)
    # the scatters: each a put of one item from one of its plan's buffers
    sc = scatter
    s_item, s_buf, s_off, s_dst, s_size = (np.asarray(x, i64) for x in
                                            (sc.item, sc.buffer, sc.offsets, sc.dst_offsets, sc.sizes))
    grouped(s_item, "scatter commands")
    s_count = np.bincount(s_item, minlength=N)
    s_plan = pidx[s_item]
    nsb = max(len(bb) for bb in sc.buffers)
    sbo = np.array([[b.offset for b in bb] + [0] * (nsb - len(bb)) for bb in sc.buffers], i64).reshape(P, nsb)
    sbs = np.array([[b.size for b in bb] + [0] * (nsb - len(bb)) for bb in sc.buffers], i64).reshape(P, nsb)
    s_ls, s_ea = sbo[s_plan, s_buf] + s_off, sc.region.ea + s_dst

    def s_names(j):
        p = int(s_plan[j])
        b = sc.buffers[p][int(s_buf[j])]
        return plans[p], b, sc.region, f"put {b.name!r}"
    mis_s = _transfer_rules(mfc, memb, s_size, s_off, sbs[s_plan, s_buf], s_ls, s_dst, sc.region.size, s_ea, s_names)
    # the computes, grouped by item
    c = computes
    c_item, fn, c_src, c_dst, c_size, c_dsize, c_units, c_arg, c_soff, c_doff, c_name, cnames = c.arrays()

    def cname(j):
        return cnames[int(c_name[j])]
    grouped(c_item, "computes")
    c_count = np.bincount(c_item, minlength=N)
    c_plan = pidx[c_item]
    # where every step goes: per item, [the wait for item i - 1's puts (when i >= 1 and an item
    # follows), item i + 1's list (when it follows)], item i's wait, its computes, its puts
    nxt = li + 1 < counts_p[pidx]
    wp = (li >= 1) & nxt
    h = wp.astype(i64) + nxt + 1 + c_count + s_count       # each item's steps
    base = np.array([len(plan._steps) for plan in plans], i64)
    cs = np.cumsum(h) - h
    at = base[pidx] + 1 + cs - cs[p_start][pidx]           # each item's first step, in its plan
    wg_at = at + wp + nxt                                  # its wait on its list
    getl_at = np.where(li == 0, base[pidx], np.r_[0, (at + wp)[:-1]])   # its list
    c_at = np.repeat(wg_at + 1, c_count) + np.arange(len(c_item)) - np.repeat(np.cumsum(c_count) - c_count, c_count)
    put_at = (np.repeat(wg_at + 1 + c_count, s_count) + np.arange(len(s_item))
              - np.repeat(np.cumsum(s_count) - s_count, s_count))
    # the computes' ranges in their buffers, then their hazards
    ncb = max(len(bb) for bb in c.buffers) if len(c.buffers) else 1
    cbo = np.array([[b.offset for b in bb] + [0] * (ncb - len(bb)) for bb in c.buffers] or [[0]], i64)
    cbs = np.array([[b.size for b in bb] + [0] * (ncb - len(bb)) for bb in c.buffers] or [[0]], i64)
    c_a, c_b = cbo[c_plan, c_src] + c_soff, cbo[c_plan, c_dst] + c_doff
    bad = np.nonzero((c_soff < 0) | (c_soff + c_size > cbs[c_plan, c_src]) | (c_doff < 0)
                     | (c_doff + c_dsize > cbs[c_plan, c_dst]))[0]
    if len(bad):
        j = int(bad[0])
        p = int(c_plan[j])
        plans[p]._in_buffer(c.buffers[p][c_src[j]], int(c_soff[j]), int(c_size[j]), cname(j), int(c_at[j]))
        plans[p]._in_buffer(c.buffers[p][c_dst[j]], int(c_doff[j]), int(c_dsize[j]), cname(j), int(c_at[j]))
    checked = np.array([plan.check_hazards for plan in plans])
    if checked.any():
        _pipeline_hazards(plans, checked, cname, c_item, c_plan, c_at, (c_a, c_a + c_size), (c_b, c_b + c_dsize), li,
                          counts_p, pidx, bufs, gets, gb, filled, nxt, sc, s_item, s_buf, s_plan, s_ls, s_size,
                          put_at, puts)
    # the steps' columns, all plans' blocks one after another
    S_p = 1 + np.bincount(pidx, weights=h, minlength=P).astype(i64)
    col0 = np.cumsum(S_p) - S_p                           # each plan's block in the columns
    shift = col0 - base                                    # a step's place in its plan -> its column
    T = int(S_p.sum())
    op = np.empty(T, i64)
    col = {k: np.zeros(T, i64) for k in ("tag", "ls", "ea", "size", "list_ls", "fn", "arg", "nel", "el0", "name")}
    units = np.zeros(T, np.float64)
    e_first = first - np.repeat(first[p_start], counts_p)  # an item's first element, within its plan's
    k = getl_at + shift[pidx]
    op[k] = Op.GETL
    col["tag"][k], col["ls"][k], col["size"][k] = gets + par, gb[pidx, par], filled
    col["list_ls"][k], col["nel"][k], col["el0"][k], col["name"][k] = lb[pidx, par], count, e_first, par
    k = (at + shift[pidx])[wp]
    op[k], col["tag"][k], col["name"][k] = Op.WAIT, 1 << (puts + (li[wp] + 1) % 2), 4 + (li[wp] + 1) % 2
    k = wg_at + shift[pidx]
    op[k], col["tag"][k], col["name"][k] = Op.WAIT, 1 << (gets + par), 2 + par
    k = c_at + shift[c_plan]
    op[k], col["ls"][k], col["ea"][k], col["size"][k] = Op.COMPUTE, c_a, c_b, c_size
    col["fn"][k], col["arg"][k], units[k], col["name"][k] = fn, c_arg, c_units, 6 + c_name
    k = put_at + shift[s_plan]
    op[k], col["tag"][k], col["ls"][k], col["ea"][k], col["size"][k] = Op.PUT, puts + par[s_item], s_ls, s_ea, s_size
    col["name"][k] = 6 + len(cnames) + s_buf
    pair_arr = np.stack([ea, size], axis=1)
    rec = _records(op, col, np.repeat(np.array([plan.ls.reserved for plan in plans], i64), S_p))
    g_local = getl_at - base[pidx]                         # each plan's lists, within its block
    # per plan: its block, its transfers for the declared-region check, its state at the end
    e_lo = np.searchsorted(item, p_start)
    e_hi = np.searchsorted(item, p_start + counts_p)
    s_lo = np.searchsorted(s_item, np.maximum(p_start, p_start + counts_p - 2))
    s_hi = np.searchsorted(s_item, p_start + counts_p)
    s_lo_all = np.searchsorted(s_item, p_start)
    g_at_e = getl_at[item]
    mis = (np.bincount(e_plan, weights=mis_g, minlength=P) + np.bincount(s_plan, weights=mis_s, minlength=P)).astype(i64)
    b_in = np.bincount(e_plan, weights=size, minlength=P).astype(i64)
    b_out = np.bincount(s_plan, weights=s_size, minlength=P).astype(i64)
    for p, plan in enumerate(plans):
        a, b = int(col0[p]), int(col0[p] + S_p[p])
        ea_, eb_ = int(e_lo[p]), int(e_hi[p])
        names = [*(f"getl {x.name!r}" for x in bufs[p]), *(f"wait [{t}]" for t in tags), *cnames,
                 *(f"put {x.name!r}" for x in sc.buffers[p])]
        plan._blocks.append(_Block(int(base[p]), op[a:b], {key: v[a:b] for key, v in col.items()}, units[a:b],
                                   names, pair_arr[ea_:eb_], rec[a:b],
                                   g_local[int(p_start[p]):int(p_start[p] + counts_p[p])]))
        plan._steps.extend([None] * (b - a))
        sa, sb = int(s_lo_all[p]), int(s_hi[p])
        plan.piped.append((int(base[p]), int(base[p] + S_p[p]), (ea[ea_:eb_], size[ea_:eb_], g_at_e[ea_:eb_]),
                           (s_ea[sa:sb], s_size[sa:sb], put_at[sa:sb])))
        # in flight at the end: the last two items' puts (each earlier one's tag has been waited on since)
        for j in range(int(s_lo[p]), sb):
            plan._inflight.append((puts + int(par[s_item[j]]), int(s_ls[j]), int(s_ls[j] + s_size[j]), Op.PUT,
                                   f"put {sc.buffers[p][int(s_buf[j])].name!r}"))
        st = plan.stats
        st.commands += int(counts_p[p]) + (sb - sa)
        st.list_elements += eb_ - ea_
        st.bytes_in += int(b_in[p])
        st.bytes_out += int(b_out[p])
        st.misaligned128 += int(mis[p])


def _transfer_rules(mfc, memory_bytes: int, size, off, bsize, ls, roff, rsize, ea, name_of) -> np.ndarray:
    """The transfer and range rules over arrays of transfers (``pipelines``): ``size`` bytes between
    ``off`` of a local-store buffer of ``bsize`` B (at ``ls``) and ``roff`` of a region of ``rsize`` B
    (at ``ea``). The common case (whole aligned quadwords within the MFC's limit, in bounds) is checked
    at once; any other transfer goes through the scalar checks, which accept small transfers or name the
    rule broken (``name_of(j)``: transfer j's plan, buffer, region and name). Returns which transfers are
    not 128-byte aligned."""
    low = size | ls | ea
    ok = ((size >= 16) & (size <= mfc.max_transfer_bytes) & ((low & 15) == 0)
          & (off >= 0) & (off + size <= bsize) & (roff >= 0) & (roff + size <= rsize)
          & (ea + size <= memory_bytes))
    if not ok.all():
        for j in np.nonzero(~ok)[0]:
            plan, buf, region, where = name_of(j)
            plan._in_buffer(buf, int(off[j]), int(size[j]), where)
            plan._in_region(region, int(roff[j]), int(size[j]), where)
            check_transfer(plan._where(where), int(size[j]), int(ls[j]), int(ea[j]), plan.machine)
    a = mfc.best_alignment
    if a & (a - 1) == 0:                       # a power of two (128): one mask
        return (low & (a - 1)) != 0
    return (ls % a != 0) | (ea % a != 0) | (size % a != 0)


def _pipeline_hazards(plans, checked, cname, c_item, c_plan, c_at, src, dst, li, counts_p, pidx, bufs, gets, gb, filled,
                      nxt, sc, s_item, s_buf, s_plan, s_ls, s_size, put_at, puts) -> None:
    """``pipelines``' hazards, those ``double_buffered`` with ``compute`` and ``put`` would refuse: a compute
    reading or writing bytes a list still fills (one in flight before the pipeline, or the next item's),
    a compute writing bytes a put still reads (one in flight before, or, on a plan's last item, whose
    compute no wait precedes, the previous item's), and a put reading bytes the next item's list fills.
    Raises at the first such step of the first plan that has one (plans whose ``check_hazards`` is off
    are skipped)."""
    i64 = np.int64
    found = []                 # (plan, step, what, lo, hi, in-flight name, tag) of each kind's first hit

    def first_hit(lo, hi, a, b, plan_of, at, what_of, name_of, tag_of):
        hit = np.nonzero((lo < b) & (a < hi) & checked[plan_of])[0]
        if len(hit):
            j = int(hit[0])
            found.append((int(plan_of[j]), int(at[j]), what_of(j), int(lo[j]), int(hi[j]), name_of(j), tag_of(j)))

    for p, plan in enumerate(plans):                    # in flight since before the pipeline
        if not (plan._inflight and checked[p]):
            continue
        mine = np.nonzero(c_plan == p)[0]
        for tag, a, b, o, name in plan._inflight:
            for lo, hi, reading in ((src[0], src[1], True), (dst[0], dst[1], False)):
                if reading and o not in (Op.GET, Op.GETL):
                    continue
                first_hit(lo[mine], hi[mine], a, b, c_plan[mine], c_at[mine], lambda j: cname(int(mine[j])),
                          lambda j, name=name: name, lambda j, tag=tag: tag)
    # the next item's list, in flight while item i computes and puts
    nb = (li + 1) % 2
    nl_lo = np.where(nxt, gb[pidx, nb], 0)
    nl_hi = np.where(nxt, gb[pidx, nb] + np.r_[filled[1:], 0], 0)

    def getl_name(p, i):
        return f"getl {bufs[p][(int(li[i]) + 1) % 2].name!r}"
    for lo, hi in (src, dst):
        first_hit(lo, hi, nl_lo[c_item], nl_hi[c_item], c_plan, c_at, cname,
                  lambda j: getl_name(int(c_plan[j]), int(c_item[j])), lambda j: gets + (int(li[c_item[j]]) + 1) % 2)
    first_hit(s_ls, s_ls + s_size, nl_lo[s_item], nl_hi[s_item], s_plan, put_at,
              lambda j: f"put {sc.buffers[int(s_plan[j])][int(s_buf[j])].name!r}",
              lambda j: getl_name(int(s_plan[j]), int(s_item[j])), lambda j: gets + (int(li[s_item[j]]) + 1) % 2)
    # a plan's last item computes while the one before it still puts: each such compute against each
    # such put of its plan
    last = np.nonzero((li[c_item] == counts_p[c_plan] - 1) & (counts_p[c_plan] >= 2))[0]
    prev = np.nonzero(li[s_item] == counts_p[s_plan] - 2)[0]
    if len(last) and len(prev):
        lo, hi = dst[0][last][:, None], dst[1][last][:, None]
        hit = ((c_plan[last][:, None] == s_plan[prev][None, :]) & checked[c_plan[last]][:, None]
               & (lo < (s_ls + s_size)[prev][None, :]) & (s_ls[prev][None, :] < hi))
        if hit.any():
            jl, jq = (int(x) for x in np.argwhere(hit)[0])           # the first such compute, in step order
            j, q = int(last[jl]), int(prev[jq])
            found.append((int(c_plan[j]), int(c_at[j]), cname(j), int(dst[0][j]), int(dst[1][j]),
                          f"put {sc.buffers[int(s_plan[q])][int(s_buf[q])].name!r}",
                          puts + int(counts_p[s_plan[q]] - 2) % 2))
    if found:
        p, at, what, lo, hi, name, tag = min(found, key=lambda f: (f[0], f[1]))
        raise PlanError(f"task {plans[p].task!r}: {what} (step {at}): local-store bytes {lo}..{hi} are still in "
                        f"flight in {name} (tag {tag}); wait on tag {tag} first")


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
