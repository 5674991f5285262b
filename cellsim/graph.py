"""Task graphs: main-memory regions, SPE tasks (a kernel plus its DMA plan) and PPE steps, with dependencies.

Dependencies come from the regions each task reads and writes, in the order tasks are added (read after
write, write after read, write after write), plus any explicit ``after=``. The same graph is executed for
real by :mod:`cellsim.runtime` and timed by :mod:`cellsim.sim`.
"""
from __future__ import annotations

import bisect
from itertools import chain
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import GraphError
from .machine import Machine
from .memory import MainMemory, Region, aligned_empty  # noqa: F401  (part of the graph API)
from .plan import DMA_OPS, DmaPlan, LocalStore, Op

_DMA = frozenset(DMA_OPS)


class _Accesses:
    """The live accesses (region, task) to one buffer, sorted by address, so that finding those that
    overlap a region costs a bisection plus the few nearby, not a pass over every earlier task."""

    __slots__ = ("eas", "items", "longest")

    def __init__(self):
        self.eas: list[int] = []
        self.items: list[tuple[Region, int]] = []
        self.longest = 0

    def add(self, r: Region, idx: int) -> None:
        k = bisect.bisect_right(self.eas, r.ea)
        self.eas.insert(k, r.ea)
        self.items.insert(k, (r, idx))
        self.longest = max(self.longest, r.size)

    def overlapping(self, r: Region):
        lo = bisect.bisect_left(self.eas, r.ea - self.longest + 1)
        hi = bisect.bisect_left(self.eas, r.ea + r.size)
        return [i for q, i in self.items[lo:hi] if q.overlaps(r)]

    def drop_covered(self, r: Region) -> None:
        lo = bisect.bisect_left(self.eas, r.ea)
        hi = bisect.bisect_left(self.eas, r.ea + r.size)
        keep = [(q, i) for q, i in self.items[lo:hi] if q.ea + q.size > r.ea + r.size]
        if len(keep) != hi - lo:
            self.items[lo:hi] = keep
            self.eas[lo:hi] = [q.ea for q, _ in keep]


@dataclass(frozen=True)
class Cost:
    """Declared compute cost of one COMPUTE step: ``per_call + per_unit * units`` cycles."""
    per_call: float = 0.0
    per_unit: float = 0.0

    def cycles(self, units: float) -> float:
        return self.per_call + self.per_unit * units


@dataclass(frozen=True)
class HostCall:
    """One kernel function a PPE step runs (``kernels/host.cl`` or any counted kernel): ``units`` of
    function ``fn`` of ``kernel``, touching ``nbytes`` of working data (its source and destination), which
    the machine's cache model places in L1, L2 or memory."""
    kernel: str
    fn: int
    units: float
    nbytes: int = 0


@dataclass
class Task:
    """One unit of work: an SPE program (``kernel`` + ``plan``) or, with ``kernel=None``, a PPE step."""
    name: str
    kernel: str | None
    plan: DmaPlan | None
    reads: tuple[Region, ...]
    writes: tuple[Region, ...]
    cost: Mapping[str, Cost]   # declared cycles per processor; SPE tasks default to their kernel's profile
    spe: int | None = None
    params: np.ndarray | None = None
    ppe_fn: Callable | None = None
    after: tuple[str, ...] = ()
    calls: tuple[HostCall, ...] = ()
    index: int = -1
    deps: tuple[int, ...] = ()

    @property
    def is_spe(self) -> bool:
        return self.kernel is not None

    def cost_for(self, processor: str) -> Cost:
        try:
            return self.cost[processor]
        except KeyError:
            raise GraphError(f"task {self.name!r} declares no compute cost for processor {processor!r} "
                             f"(it has {sorted(self.cost)})") from None


_TASK_SHIFT = 44             # a transfer's key: task number << 44 | ea (main memory is below 2^44 bytes)


def _check_declared(items: Sequence[tuple[str, DmaPlan, Sequence[Region], Sequence[Region]]]) -> None:
    """Every main-memory byte a plan moves must lie in a region its task declares (dependencies rely on it),
    for the tasks (name, plan, reads, writes) given, in one pass over arrays. A refusal names the first
    task, in order, that moves a byte outside its regions, its gets before its puts, as checking the tasks
    one at a time would.

    With the declared regions sorted by start, a span [ea, ea + size) lies in one of them exactly when the
    furthest end among the regions starting at or before ``ea`` reaches ``ea + size``. Every task's regions
    and transfers are keyed by the task's number above the address, so one sorted search serves them all
    (a frame's plans move tens of thousands of list elements, in eight tasks a graph)."""
    # per reading/writing: (task number, its transfers' ea, end) for the batch
    batch: dict[bool, list[tuple[int, np.ndarray, np.ndarray]]] = {True: [], False: []}
    failed: dict[bool, int] = {}             # the first task failing its gets, its puts
    for j, (name, plan, reads, writes) in enumerate(items):
        got = _transfers(plan, reads, writes)
        for reading in (True, False):
            if isinstance(got[reading], bool):
                if not got[reading]:
                    failed.setdefault(reading, j)
            elif len(got[reading][0]):
                batch[reading].append((j, *got[reading]))
    for reading in (True, False):
        parts = batch[reading]
        if not parts:
            continue
        js = [j for j, _, _ in parts]
        tid = np.repeat(np.array(js, np.int64), [len(e) for _, e, _ in parts])
        base = tid << _TASK_SHIFT
        ea = base + np.concatenate([e for _, e, _ in parts])
        end = base + np.concatenate([x for _, _, x in parts])
        # every task's declared regions at once, keyed by the task's number above the address: sorted by
        # key, a running maximum of the ends is each task's own (an earlier task's ends lie below its base)
        owner, starts, ends = [], [], []
        for j in sorted(set(js)):
            declared = items[j][2] if reading else items[j][3]
            owner += [j] * len(declared)
            starts += [r.ea for r in declared]
            ends += [r.ea + r.size for r in declared]
        if owner:
            ob = np.array(owner, np.int64) << _TASK_SHIFT
            keys_a = ob + np.array(starts, np.int64)
            o = np.argsort(keys_a, kind="stable")
            keys_a = keys_a[o]
            reach_a = np.maximum.accumulate((ob + np.array(ends, np.int64))[o])
            k = np.searchsorted(keys_a, ea, side="right") - 1
            kk = np.maximum(k, 0)
            # (a region found of an earlier task reaches below this task's base, so it fails the reach test)
            ok = (k >= 0) & (reach_a[kk] >= end)
        else:
            ok = np.zeros(len(ea), bool)
        if not ok.all():                      # the first failing transfer's task (tasks in order)
            failed[reading] = min(failed.get(reading, len(items)), int(tid[np.argmin(ok)]))
    if failed:
        j = min(failed.values())
        name, plan, reads, writes = items[j]
        _refuse_first(name, plan, reads, writes, reading=failed.get(True) == j)


def _spans(step) -> tuple:
    """A transfer step's main-memory (ea, size) spans: its list's elements, or its one span."""
    return step.elements or ((step.ea, step.size),)


def _piped(plan: DmaPlan, reading: bool) -> list[tuple]:
    """The plan's pipelines' gets (``reading``) or puts, each (ea, size, step of each) arrays."""
    return [t[2] if reading else t[3] for t in plan.piped]


def _single(plan: DmaPlan) -> dict[bool, list[int]]:
    """The plan's main-memory transfer steps laid out one by one (outside the ranges ``pipeline`` built,
    whose transfers it kept as arrays), gets and puts apart."""
    steps_all = plan._steps                  # (None within the pipelines' ranges)
    single: dict[bool, list[int]] = {True: [], False: []}
    bounds = [0, *chain.from_iterable((lo, hi) for lo, hi, _, _ in plan.piped), len(steps_all)]
    for a, b in zip(bounds[::2], bounds[1::2]):
        for i in range(a, b):
            s = steps_all[i]
            if s.op in _DMA and s.peer < 0:
                single[s.op in (Op.GET, Op.GETL)].append(i)
    return single


def _transfers(plan: DmaPlan, reads, writes) -> dict:
    """A plan's main-memory transfers as arrays, {reading: (ea, end)}. A short plan of commands (a pose
    iteration's, a blend's chunk list) is checked here one by one in Python, cheaper than setting up the
    arrays: {reading: whether all its transfers lie in the declared regions}."""
    steps_all = plan._steps
    single = _single(plan)
    out: dict = {}
    if not plan.piped and len(single[True]) + len(single[False]) <= 32:
        for reading in (True, False):
            declared = reads if reading else writes
            out[reading] = all(any(r.ea <= ea and ea + size <= r.ea + r.size for r in declared)
                               for i in single[reading] for ea, size in _spans(steps_all[i]))
        return out
    for reading in (True, False):
        rest_flat = np.fromiter(chain.from_iterable(chain.from_iterable(
            _spans(steps_all[i]) for i in single[reading])), np.int64).reshape(-1, 2)
        piped = _piped(plan, reading)
        ea = np.concatenate([rest_flat[:, 0], *(q[0] for q in piped)])
        out[reading] = (ea, ea + np.concatenate([rest_flat[:, 1], *(q[1] for q in piped)]))
    return out


def _refuse_first(name: str, plan: DmaPlan, reads, writes, reading: bool) -> None:
    """Refuse the task's first transfer (gets before puts when ``reading``) outside its declared regions."""
    steps_all = plan._steps
    declared = reads if reading else writes
    pairs = [(int(ea), int(size), i) for i in _single(plan)[reading] for ea, size in _spans(steps_all[i])]
    pairs += [(int(a), int(b), int(c)) for q in _piped(plan, reading) for a, b, c in zip(q[0], q[1], q[2])]
    for ea, size, i in pairs:
        if not any(r.ea <= ea and ea + size <= r.ea + r.size for r in declared):
            _refuse(name, plan.steps[i], ea, size, reading, declared)
    raise AssertionError(f"task {name!r}: a transfer outside its regions was flagged but not found")


def _refuse(name: str, step, ea: int, size: int, reading: bool, declared) -> None:
    kind = "reads" if reading else "writes"
    raise GraphError(f"task {name!r}: {step.name} moves ea {int(ea):#x}+{int(size)}, outside every region in "
                     f"its {kind}= ({[r.name for r in declared]})")


class TaskGraph:
    """An application's work for one run (or one frame): memory regions plus tasks in program order."""

    def __init__(self, machine: Machine, name: str = "graph"):
        self.machine = machine
        self.name = name
        self.memory = MainMemory(machine.memory.bytes if machine.kind == "cell" else 1 << 31)
        self.tasks: list[Task] = []
        self._by_name: dict[str, Task] = {}
        self._writers: dict[str, _Accesses] = {}
        self._readers: dict[str, _Accesses] = {}

    # -------------------------------------------------------------- building
    def region(self, name: str, data: np.ndarray | None = None, nbytes: int | None = None) -> Region:
        if data is not None:
            nbytes = np.asarray(data).nbytes
        if nbytes is None:
            raise GraphError(f"region {name!r}: give data or nbytes")
        return self.memory.alloc(name, nbytes, data)

    def set_data(self, region: Region, data: np.ndarray) -> None:
        """Replace a region's initial contents (the next frame of a graph that is run again)."""
        a = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
        if a.size != region.size:
            raise GraphError(f"region {region.name!r}: new data has {a.size} B, region has {region.size} B")
        self.memory._init[region.name] = a

    def local_store(self, task: str, reserved: int | None = None) -> LocalStore:
        return LocalStore(self.machine, task, reserved)

    def plan(self, task: str, reserved: int | None = None, *, check_hazards: bool = True) -> DmaPlan:
        return DmaPlan(self.machine, task, self.local_store(task, reserved), check_hazards=check_hazards)

    def spe_task(self, name: str, kernel: str, plan: DmaPlan, *, reads: Sequence[Region] = (),
                 writes: Sequence[Region] = (), cost: Mapping[str, Cost] | None = None,
                 spe: int | None = None, params: np.ndarray | None = None, after: Sequence[str] = ()) -> Task:
        """An SPE task. Its compute steps cost what the kernel's profile and the machine's issue model say,
        unless ``cost`` declares cycles for a processor (``spu``, ``ppu``, ``k8``)."""
        return self.spe_tasks([dict(name=name, kernel=kernel, plan=plan, reads=reads, writes=writes, cost=cost,
                                    spe=spe, params=params, after=after)])[0]

    def spe_tasks(self, specs: Sequence[Mapping]) -> list[Task]:
        """Several SPE tasks, in order, each given as ``spe_task``'s arguments by name (a mapping): the same
        checks and tasks as ``spe_task`` one at a time, their plans' declared regions checked in one pass
        (a graph's eight tasks of thousands of transfers each). None is added if one is refused."""
        tasks = []
        for sp in specs:
            name, plan, spe = sp["name"], sp["plan"], sp.get("spe")
            if plan.task != name:
                raise GraphError(f"task {name!r} was given the plan of task {plan.task!r}")
            if plan._inflight:
                plan.finish()
            if (plan.peers or plan.uses_image) and spe is None:
                raise GraphError(f"task {name!r} addresses local stores directly (peers {sorted(plan.peers)}, "
                                 f"image={plan.uses_image}): pin it with spe=N")
            if spe is not None and not 0 <= spe < self.machine.units:
                raise GraphError(f"task {name!r}: spe={spe} outside 0..{self.machine.units - 1}")
            tasks.append(Task(name, sp["kernel"], plan, tuple(sp.get("reads", ())), tuple(sp.get("writes", ())),
                              dict(sp.get("cost") or {}), spe, sp.get("params"), None, tuple(sp.get("after", ()))))
        _check_declared([(t.name, t.plan, t.reads, t.writes) for t in tasks])
        return [self._add(t) for t in tasks]

    def ppe_step(self, name: str, fn: Callable | None, *, reads: Sequence[Region] = (),
                 writes: Sequence[Region] = (), calls: Sequence[HostCall] = (),
                 cost: Mapping[str, Cost] | None = None, after: Sequence[str] = ()) -> Task:
        """A PPE step (a core's on the PC): ``fn(memory)`` runs on the host. Its time is its ``calls``, each
        kernel function's profile costed by the processor's issue model, with the step's regions and the
        calls' working data through the machine's caches. ``cost`` (cycles declared per processor, no
        kernel) is for synthetic graphs: the apps use kernels only (tests/test_graph_deps.py)."""
        if cost is None and not calls:
            raise GraphError(f"PPE step {name!r} needs calls= (its kernels) or cost=")
        return self._add(Task(name, None, None, tuple(reads), tuple(writes), dict(cost or {}), None, None,
                              fn, tuple(after), tuple(calls)))

    def _add(self, task: Task) -> Task:
        if task.name in self._by_name:
            raise GraphError(f"task {task.name!r} added twice")
        idx = len(self.tasks)
        deps: set[int] = set()
        for a in task.after:
            if a not in self._by_name:
                raise GraphError(f"task {task.name!r}: after={a!r} names no earlier task")
            deps.add(self._by_name[a].index)
        for r in task.reads:      # read after write
            if r.key in self._writers:
                deps.update(self._writers[r.key].overlapping(r))
        for r in task.writes:     # write after write, write after read
            for table in (self._writers, self._readers):
                if r.key in table:
                    deps.update(table[r.key].overlapping(r))
        for r in task.reads:
            self._readers.setdefault(r.key, _Accesses()).add(r, idx)
        for r in task.writes:
            # a later write fully covering an earlier access supersedes it (keeps the lists short)
            for table in (self._writers, self._readers):
                if r.key in table:
                    table[r.key].drop_covered(r)
            self._writers.setdefault(r.key, _Accesses()).add(r, idx)
        deps.discard(idx)
        task.index = idx
        task.deps = tuple(sorted(deps))
        self.tasks.append(task)
        self._by_name[task.name] = task
        return task

    def __getitem__(self, name: str) -> Task:
        return self._by_name[name]

    def __len__(self) -> int:
        return len(self.tasks)

    def dependents(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in self.tasks]
        for t in self.tasks:
            for d in t.deps:
                out[d].append(t.index)
        return out

    def check(self) -> None:
        """Refuse a graph whose declarations cannot give it its dependencies: a task that declares neither
        reads nor writes, or a PPE step that writes nothing (its work would overlap the tasks that consume
        it, as a step with no declared output did in the face's make-up)."""
        problems = []
        for t in self.tasks:
            if not t.reads and not t.writes:
                problems.append(f"task {t.name!r} declares no reads and no writes")
            elif not t.is_spe and not t.writes:
                problems.append(f"PPE step {t.name!r} writes nothing")
        if problems:
            raise GraphError(f"graph {self.name!r}: " + "; ".join(problems[:6])
                             + (f" (and {len(problems) - 6} more)" if len(problems) > 6 else ""))

    def ancestors(self, index: int) -> set[int]:
        """Every task ``index`` waits for, directly or through others."""
        seen: set[int] = set()
        todo = list(self.tasks[index].deps)
        while todo:
            d = todo.pop()
            if d not in seen:
                seen.add(d)
                todo.extend(self.tasks[d].deps)
        return seen

    def summary(self) -> dict:
        plans = [t.plan for t in self.tasks if t.plan is not None]
        return {
            "tasks": len(self.tasks),
            "spe_tasks": sum(t.is_spe for t in self.tasks),
            "ppe_steps": sum(not t.is_spe for t in self.tasks),
            "dma_commands": sum(p.stats.commands for p in plans),
            "list_elements": sum(p.stats.list_elements for p in plans),
            "bytes_in": sum(p.stats.bytes_in for p in plans),
            "bytes_out": sum(p.stats.bytes_out for p in plans),
            "misaligned128": sum(p.stats.misaligned128 for p in plans),
            "max_local_store_bytes": max((p.ls.used for p in plans), default=0),
        }
