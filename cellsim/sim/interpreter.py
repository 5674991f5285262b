"""The plan interpreter both timed machines share: the same task graph and DMA plans, executed step by step.

``PlanMachine`` holds the PPE (or OS) scheduler that dispatches ready tasks onto workers, and the
interpreter that runs each task's plan on its worker (MFC queue slots, tag groups, compute). The memory
systems live in their own modules: ``cell.py`` (MFC, EIB, MIC and XDR) and ``smp.py`` (the PC); each
supplies ``transfer()`` (and, for DMA lists, ``transfer_list()``) and the dispatch costs.

Time is in nanoseconds. Bandwidths are bytes per nanosecond (= GB/s).
"""
from __future__ import annotations

import heapq
import os
from dataclasses import dataclass, field

from ..graph import Task, TaskGraph
from ..machine import Machine
from ..plan import Op
from . import resources
from .engine import Engine

try:  # the compiled engine (``_core.pyx``, built at install); the reference engine below needs nothing
    from . import _core
except ImportError:  # pragma: no cover -- a source tree whose extension was not built
    _core = None

__all__ = ["ENGINES", "PlanMachine", "SimResult", "WorkerStats", "default_engine"]

ENGINES = ("compiled", "python")


def default_engine() -> str:
    """The engine a model uses unless told: ``$CELLSIM_ENGINE`` if set, else the compiled one when it was
    built, else the reference (pure Python) one. Both give bit-identical results (tests/test_engine.py)."""
    want = os.environ.get("CELLSIM_ENGINE", "").strip().lower()
    if want:
        if want not in ENGINES:
            raise ValueError(f"CELLSIM_ENGINE={want!r}: must be one of {', '.join(ENGINES)}")
        if want == "compiled" and _core is None:
            raise ImportError("CELLSIM_ENGINE=compiled, but cellsim.sim._core was not built (pip install -e .)")
        return want
    return "compiled" if _core is not None else "python"

# compiled step kinds
_DMA, _LIST, _WAIT, _COMPUTE, _NOP = range(5)


_MASKS: dict[int, tuple[int, ...]] = {}


def _mask_tags(mask: int) -> tuple[int, ...]:
    tags = _MASKS.get(mask)
    if tags is None:
        tags = _MASKS[mask] = tuple(i for i in range(mask.bit_length()) if (mask >> i) & 1)
    return tags


@dataclass
class WorkerStats:
    compute_ns: float = 0.0
    dma_wait_ns: float = 0.0
    queue_stall_ns: float = 0.0
    issue_ns: float = 0.0
    busy_ns: float = 0.0
    tasks: int = 0
    commands: int = 0


@dataclass
class SimResult:
    machine: Machine
    makespan_ns: float
    tasks: list[dict]
    workers: list[WorkerStats]
    links: list[Link]
    lanes: list[Lanes]
    ppe_busy_ns: float
    commands: int
    bytes_moved: int
    events: int
    trace: dict = field(default_factory=dict)
    ppe_threads: int = 1

    def link_utilisation(self) -> dict[str, float]:
        span = self.makespan_ns or 1.0
        return {l.name: l.busy / span for l in self.links}


class _Worker:
    """A worker's plan position, MFC queue, tag groups and counters (the compiled engine's ``_core.Worker``
    has the same fields)."""
    __slots__ = ("idx", "task", "ops", "plan", "pc", "queue", "tagdone", "t", "tstart", "slots", "ls_used",
                 "costs", "spill_ns_per_byte", "compute_ns", "dma_wait_ns", "queue_stall_ns", "issue_ns",
                 "busy_ns", "tasks", "commands")

    def __init__(self, idx: int):
        self.idx = idx
        self.task: Task | None = None
        self.ops: list = []
        self.plan = None
        self.pc = 0
        self.queue: list[float] = []
        self.tagdone = [0.0] * 64
        self.t = 0.0
        self.tstart = 0.0
        self.slots: list[float] = []
        self.ls_used = 0
        self.spill_ns_per_byte = 0.0
        self.compute_ns = self.dma_wait_ns = self.queue_stall_ns = self.issue_ns = self.busy_ns = 0.0
        self.tasks = self.commands = 0


def _stats(w) -> WorkerStats:
    return WorkerStats(w.compute_ns, w.dma_wait_ns, w.queue_stall_ns, w.issue_ns, w.busy_ns, w.tasks, w.commands)


class PlanMachine:
    """Shared scheduler and plan interpreter. Subclasses set ``processor``, ``worker_processor`` and
    implement ``transfer()``."""

    processor = "spu"        # cost key for worker tasks
    host_processor = "ppu"   # cost key for PPE steps
    worker_label = "SPE"
    host_on_worker = False   # PPE steps run on a worker (the PC's cores), not on PPE threads

    core_class = "Core"       # the compiled engine's class for this model's transfers (``_core``)

    def __init__(self, machine: Machine, *, trace: bool = False, engine: str | None = None):
        self.m = machine
        self.trace_on = trace
        self.engine_name = engine or default_engine()
        if self.engine_name not in ENGINES:
            raise ValueError(f"engine {engine!r}: must be one of {', '.join(ENGINES)}")
        if self.engine_name == "compiled" and _core is None:
            raise ImportError("the compiled engine (cellsim.sim._core) was not built: pip install -e .")
        fast = self.engine_name == "compiled"
        lib = _core if fast else resources
        self.Link, self.Lanes = lib.Link, lib.Lanes      # the subclasses build their resources from these
        self.engine = _core.Engine() if fast else Engine()
        self.workers = [(_core.Worker if fast else _Worker)(i) for i in range(machine.units)]
        self.core = None
        self.links: list[Link] = []
        self.lanes: list[Lanes] = []
        self.commands = 0
        self.bytes_moved = 0
        self.ppe_free: list[float] = [0.0]
        self.ppe_busy = 0.0
        self.ev_compute: list = []
        self.ev_dma: list = []
        self.ev_ppe: list = []
        self.chip_inflight: list[float] = []
        self.queue_depth = 1 << 30
        self.chip_limit = 1 << 30
        self.issue_ns = 0.0
        self.wait_ns = 0.0
        self.cycle_ns = 1e9 / machine.clock.core_hz
        self._cost_cache: dict[int, dict] = {}

    # ------------------------------------------------------------ to implement
    def transfer(self, t: float, w: int, op: int, ea: int, size: int, peer: int) -> float:
        raise NotImplementedError

    def transfer_list(self, t: float, w: int, op: int, elements) -> float:
        """A DMA list issued at ``t``: by default every element is an independent transfer."""
        done = t
        for ea, size in elements:
            d = self.transfer(t, w, op, ea, size, -1)
            if d > done:
                done = d
        return done

    def dispatch_ns(self) -> float:
        return 0.0

    def buffer_ns_per_byte(self, ls_used: int) -> float:
        """Least time per byte a compute step takes over its buffers when they are ``ls_used`` bytes
        (0: as fast as its instructions, the local store's case)."""
        return 0.0

    def complete_ns(self) -> float:
        return 0.0

    # ------------------------------------------------------------ compile plans
    @staticmethod
    def _compile(task: Task) -> list:
        """The plan as flat tuples for the interpreter; machine-independent, so cached on the plan."""
        cached = getattr(task.plan, "_compiled", None)
        if cached is not None and cached[0] == (2, len(task.plan.steps)):
            return cached[1]
        out = []
        for s in task.plan.steps:
            if s.op in (Op.GET, Op.PUT):
                out.append((_DMA, s.tag, int(s.op), s.ea, s.size, s.peer, s.name))
            elif s.op in (Op.GETL, Op.PUTL):
                out.append((_LIST, s.tag, int(s.op) - 2, s.elements, s.size, -1, s.name))
            elif s.op == Op.WAIT:
                out.append((_WAIT, _mask_tags(s.tag)))
            elif s.op == Op.COMPUTE:
                out.append((_COMPUTE, s.units, s.name, s.fn, s.size))
        task.plan._compiled = ((2, len(task.plan.steps)), out)
        return out

    @classmethod
    def _derived(cls, task: Task, name: str, make):
        """``make(compiled tuples)``, cached on the plan beside the tuples it is made from (so it is made
        again exactly when they are): the compiled engine's ``CPlan``, the compute steps' functions."""
        ops = cls._compile(task)
        cached = task.plan.__dict__.get(name)
        if cached is None or cached[0] is not ops:
            cached = (ops, make(ops))
            setattr(task.plan, name, cached)
        return cached[1]

    # ------------------------------------------------------------ scheduling
    def run(self, graph: TaskGraph) -> SimResult:
        self.graph = graph
        n = len(graph.tasks)
        self.remaining = [len(t.deps) for t in graph.tasks]
        self.dependents = graph.dependents()
        # Ready tasks by what they wait for, so an event costs O(log n) per task it can start and nothing
        # per task that must keep waiting: PPE steps on the Cell (always startable), tasks any free worker
        # may take, and tasks pinned to one worker. Free workers in a heap (lowest index first, stale
        # entries dropped when seen).
        self.rq_host: list[int] = []
        self.rq_any: list[int] = []
        self.rq_pin: dict[int, list[int]] = {}
        self.free: list[int] = [w.idx for w in self.workers]
        self.records: list[dict | None] = [None] * n
        self.compiled = [self._compile(t) if t.is_spe else None for t in graph.tasks]
        self.done = 0
        for t in graph.tasks:
            if not t.deps:
                self._make_ready(t.index)
        if self.engine_name == "compiled":
            self.core = getattr(_core, self.core_class)(self, self.engine, self.workers)
            if hasattr(self.core, "transfer"):      # a compiled machine: the PPE's and host steps' traffic too
                self.transfer = self.core.transfer
                self.transfer_list = self.core.transfer_list
            self.plans = [self._derived(t, "_cplan", _core.CPlan) if t.is_spe else None for t in graph.tasks]
        self.engine.at(0.0, self._schedule)
        end = self.engine.run()
        if self.core is not None:
            self.commands, self.bytes_moved = self.core.commands, self.core.bytes_moved
        if self.done != n:
            stuck = [graph.tasks[i].name for i in range(n) if self.records[i] is None][:5]
            raise RuntimeError(f"simulation of {graph.name!r} ended with {n - self.done} tasks unfinished: {stuck}")
        return SimResult(self.m, end, self.records, [_stats(w) for w in self.workers], self.links, self.lanes,
                         self.ppe_busy, self.commands, self.bytes_moved, self.engine.events,
                         self._trace_data() if self.trace_on else {}, len(self.ppe_free))

    def _host_cycles(self, t: Task, processor: str | None = None) -> float:
        """A PPE step's cycles on ``processor`` (the host processor by default): its calls' kernel
        profiles under that issue model, or the cycles it declares."""
        proc = processor or self.host_processor
        if not t.calls:
            return (t.cost.get(proc) or t.cost_for(self.host_processor)).cycles(1.0)
        from ..cost.profile import profiled_cost
        return sum(profiled_cost(c.kernel, c.fn, proc).cycles(c.units) for c in t.calls)

    def host_step(self, t: Task, start: float, unit: int) -> float:
        """Run PPE step ``t`` from ``start`` on ``unit`` (a PPE thread, or a core on the PC): its end.
        The machine models add the caches, the pipeline sharing and the memory traffic."""
        return start + self._host_cycles(t) * self.cycle_ns

    # ------------------------------------------------------------ the analytic cache model of host steps
    @staticmethod
    def cache_traffic(t: Task, l1: int, l2: int) -> tuple[int, int]:
        """The analytic cache model of a host step's calls (docs/MODEL.md): a call whose working data fits
        L1 misses nothing, one that fits L2 misses L1 once per line of it (served by L2), one larger than
        L2 streams it from memory and back. Returns (bytes spilled past L2, bytes served by L2)."""
        spill = l2b = 0
        for c in t.calls:
            if c.nbytes > l2:
                spill += c.nbytes
            elif c.nbytes > l1:
                l2b += c.nbytes
        return spill, l2b

    def host_memory(self, t: Task, start: float, unit: int, group: int, spill: int, rfo: bool) -> float:
        """A host step's memory traffic as grouped misses from ``unit``, when the last arrives: the regions
        it reads come from memory (an SPE phase or the input wrote them there), the regions it writes are
        read for ownership (``rfo``: explicitly; a model whose puts already read their lines says False)
        and written back, and scratch spilled past L2 goes out and back."""
        done = start
        for r in t.reads:
            done = self.stream(done, unit, 1, r.ea, r.size, group)
        for r in t.writes:
            if rfo:
                done = self.stream(done, unit, 1, r.ea, r.size, group)
            done = max(done, self.stream(done, unit, 2, r.ea, r.size, group))
        if spill:
            ea = -(-self.graph.memory.top // 4096) * 4096
            done = self.stream(done, unit, 1, ea, spill, group)
            done = max(done, self.stream(done, unit, 2, ea, spill, group))
        return done

    def stream(self, t: float, unit: int, op: int, ea: int, nbytes: int, group: int) -> float:
        """``nbytes`` from ``ea`` moved by cache misses, ``group`` bytes (the misses a core keeps
        outstanding, a line each) at a time, each group issued when the one before has arrived: the end."""
        off = 0
        while off < nbytes:
            size = min(group, nbytes - off)
            t = self.transfer(t, unit, op, ea + off, size, -1)
            off += size
        return t

    def _task_costs(self, task: Task) -> dict:
        """fn -> cost (``.cycles(units)``) of every compute step of ``task`` on this model's workers: the
        task's declared cost for this processor if it has one, else the kernel's cost profile."""
        costs = self._cost_cache.get(task.index)
        if costs is None:
            from ..cost.profile import profiled_cost
            declared = task.cost.get(self.processor)
            fns = self._derived(task, "_fns", lambda ops: {op[3] for op in ops if op[0] == _COMPUTE})
            costs = {fn: {"cost": declared if declared is not None else profiled_cost(task.kernel, fn, self.processor)}
                     for fn in fns}
            self._cost_cache[task.index] = costs
        return costs

    def _ppe_thread(self, t: float, dur: float, name: str) -> float:
        """Run ``dur`` ns of PPE work on the earliest-free PPE thread from ``t``; return its end."""
        i = min(range(len(self.ppe_free)), key=self.ppe_free.__getitem__)
        start = max(t, self.ppe_free[i])
        self.ppe_free[i] = start + dur
        self.ppe_busy += dur
        if self.trace_on and dur > 0:
            self.ev_ppe.append((i, name, start, dur))
        return start + dur

    def _make_ready(self, i: int) -> None:
        t = self.graph.tasks[i]
        if not t.is_spe and not self.host_on_worker:
            heapq.heappush(self.rq_host, i)
        elif t.spe is not None:
            heapq.heappush(self.rq_pin.setdefault(t.spe % len(self.workers), []), i)
        else:
            heapq.heappush(self.rq_any, i)

    def _first_free(self) -> int | None:
        free, workers = self.free, self.workers
        while free and workers[free[0]].task is not None:
            heapq.heappop(free)
        return free[0] if free else None

    def _schedule(self, _=None) -> None:
        """Start every ready task that can start now, in task order (lowest index first): a PPE step on the
        earliest-free PPE thread, an SPE task (or on the PC any task) on its pinned worker or the
        lowest-numbered free one. The sources' heads are merged in a small heap of candidates, so the
        tasks that must keep waiting cost nothing."""
        now = self.engine.now
        tasks, workers = self.graph.tasks, self.workers
        cands: list[tuple[int, int]] = []            # (task index, source: -2 PPE, -1 any worker, w pinned)
        if self.rq_host:
            cands.append((self.rq_host[0], -2))
        if self.rq_any and self._first_free() is not None:
            cands.append((self.rq_any[0], -1))
        for w, q in self.rq_pin.items():
            if q and workers[w].task is None:
                cands.append((q[0], w))
        heapq.heapify(cands)
        while cands:
            i, src = heapq.heappop(cands)
            if src == -2:
                heapq.heappop(self.rq_host)
                self._start_host(tasks[i], i, now)
                if self.rq_host:
                    heapq.heappush(cands, (self.rq_host[0], -2))
                continue
            if src == -1:
                k = self._first_free()
                if k is None:
                    continue
                q = self.rq_any
            else:
                k, q = src, self.rq_pin[src]
                if workers[k].task is not None:
                    continue
            heapq.heappop(q)
            w = workers[k]
            t = tasks[i]
            if t.is_spe:
                start = self._ppe_thread(now, self.dispatch_ns(), f"dispatch {t.name}")
                w.task = t
                self.engine.at(start, self._start, (w, i))
            else:                                    # the PC: a PPE step runs on one of the cores
                w.task = t
                end = self.host_step(t, now, w.idx)
                w.tasks += 1
                w.busy_ns += end - now
                w.compute_ns += end - now
                self.records[i] = {"task": t.name, "unit": f"{self.worker_label}{w.idx}", "start": now, "end": end}
                if self.trace_on:
                    self.ev_compute.append((w.idx, t.name, t.name, now, end - now, 0))
                self.engine.at(end, self._host_done, (w, i))
            if src == -1:
                if q and self._first_free() is not None:
                    heapq.heappush(cands, (q[0], -1))
            # a pinned worker just taken has nothing more to start now

    def _start_host(self, t: Task, i: int, now: float) -> None:
        """A PPE step on the earliest-free PPE thread."""
        k = min(range(len(self.ppe_free)), key=self.ppe_free.__getitem__)
        start = max(now, self.ppe_free[k])
        end = self.host_step(t, start, k)
        self.ppe_free[k] = end
        self.ppe_busy += end - start
        if self.trace_on:
            self.ev_ppe.append((k, t.name, start, end - start))
        self.records[i] = {"task": t.name, "unit": "PPE", "start": start, "end": end}
        self.engine.at(end, self._finish, i)

    def _release(self, w: _Worker) -> None:
        w.task = None
        heapq.heappush(self.free, w.idx)

    def _host_done(self, arg) -> None:
        w, i = arg
        self._release(w)
        self._finish(i)

    def _start(self, arg) -> None:
        w, i = arg
        w.ops = self.compiled[i]
        w.pc = 0
        w.t = w.tstart = self.engine.now
        task = self.graph.tasks[i]
        w.ls_used = task.plan.ls.used
        w.spill_ns_per_byte = self.buffer_ns_per_byte(w.ls_used)
        w.costs = self._task_costs(task)
        w.tasks += 1
        if self.core is not None:
            w.plan = self.plans[i]
            self.core.start(w)
        else:
            self._step(w)

    def _finish(self, i: int) -> None:
        self.done += 1
        for d in self.dependents[i]:
            self.remaining[d] -= 1
            if self.remaining[d] == 0:
                self._make_ready(d)
        self._schedule()

    def _task_end(self, w: _Worker) -> None:
        t = w.task
        now = self.engine.now
        w.busy_ns += now - w.tstart
        self.records[t.index] = {"task": t.name, "unit": f"{self.worker_label}{w.idx}", "start": w.tstart,
                                 "end": now, "ls_bytes": w.ls_used}
        self._release(w)
        end = self._ppe_thread(now, self.complete_ns(), f"complete {t.name}")
        self.engine.at(end, self._finish, t.index)
        # a freed worker may take a waiting task right away
        self.engine.at(now, self._schedule)

    # ------------------------------------------------------------ plan interpreter
    def _step(self, w: _Worker) -> None:
        """The reference engine's inner loop (``_core.Core.step`` is its compiled twin). Run ``w``'s plan
        from its pc until it blocks. Between blocking points the worker runs ahead of the event heap only
        while no other event is due first, so every command is issued in global time order (first come,
        first served at every link)."""
        eng = self.engine
        now = eng.now
        t = now if now > w.t else w.t
        ops, st, pc, n = w.ops, w, w.pc, len(w.ops)
        heap = eng._heap
        q, tagdone = w.queue, w.tagdone
        depth, issue_ns, wait_ns = self.queue_depth, self.issue_ns, self.wait_ns
        chip_binds = self.chip_limit < depth * len(self.workers)
        ci = self.chip_inflight
        transfer = self.transfer
        trace = self.trace_on
        commands = nbytes = 0
        block = None
        while pc < n:
            op = ops[pc]
            kind = op[0]
            if t > now:
                if heap and heap[0][0] <= t:
                    block = t
                    break
                now = eng.now = t
            if kind <= _LIST:
                while q and q[0] <= t:
                    heapq.heappop(q)
                if len(q) >= depth:               # the 17th command waits for a free slot
                    st.queue_stall_ns += q[0] - t
                    block = q[0]
                    break
                if chip_binds:
                    while ci and ci[0] <= t:
                        heapq.heappop(ci)
                    if len(ci) >= self.chip_limit:
                        st.queue_stall_ns += ci[0] - t
                        block = ci[0]
                        break
                t_ready = t + issue_ns
                if kind == _DMA:
                    done = transfer(t_ready, w.idx, op[2], op[3], op[4], op[5])
                else:
                    done = self.transfer_list(t_ready, w.idx, op[2], op[3])
                commands += 1
                nbytes += op[4]
                heapq.heappush(q, done)
                if chip_binds:
                    heapq.heappush(ci, done)
                if done > tagdone[op[1]]:
                    tagdone[op[1]] = done
                if trace:
                    self._trace_dma(w, op, t, done)
                t = t_ready
                pc += 1
            elif kind == _WAIT:
                t += wait_ns
                tmax = t
                for tag in op[1]:
                    if tagdone[tag] > tmax:
                        tmax = tagdone[tag]
                pc += 1
                if tmax > t:
                    st.dma_wait_ns += tmax - t
                    t = tmax
            elif kind == _COMPUTE:
                memo = w.costs[op[3]]          # per (task, fn): units -> ns, computed once per distinct size
                dur = memo.get(op[1])
                if dur is None:
                    dur = memo[op[1]] = memo["cost"].cycles(op[1]) * self.cycle_ns
                if w.spill_ns_per_byte and dur < op[4] * w.spill_ns_per_byte:
                    dur = op[4] * w.spill_ns_per_byte      # its buffers from L2, not L1 (the PC)
                st.compute_ns += dur
                if trace:
                    self.ev_compute.append((w.idx, w.task.name, op[2], t, dur, w.ls_used))
                pc += 1
                t += dur
            else:
                pc += 1
        w.pc = pc
        st.commands += commands
        st.issue_ns += commands * issue_ns
        self.commands += commands
        self.bytes_moved += nbytes
        if block is not None:
            w.t = block
            eng.at(block, self._step, w)
            return
        w.t = t
        if t > now:
            eng.at(t, self._step, w)
            return
        self._task_end(w)

    # ------------------------------------------------------------ tracing
    def _trace_dma(self, w: _Worker, op, issue: float, done: float) -> None:
        slots = w.slots
        for k, free in enumerate(slots):
            if free <= issue:
                slots[k] = done
                break
        else:
            k = len(slots)
            slots.append(done)
        self.ev_dma.append((w.idx, k, op[6], issue, done - issue, op[4], op[2]))

    def _trace_data(self) -> dict:
        return {"compute": self.ev_compute, "dma": self.ev_dma, "ppe": self.ev_ppe,
                "links": {l.name: l.intervals for l in self.links if l.intervals},
                "lanes": {l.name: l.intervals for l in self.lanes if l.intervals}}


