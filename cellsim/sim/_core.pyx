# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
# distutils: language = c++
"""The compiled engine: the event loop, the plan interpreter's inner loop and the bus and memory models of
both machines, in C++ through Cython.

It is a transcription of the reference engine (``engine.py``, ``resources.py``, ``interpreter.PlanMachine._step``,
``cell.CellModel.transfer`` and ``smp.SmpModel.transfer``), operation for operation and in the same order, so
it gives bit-identical times (the tests hold the two to identical makespans, task records and traces). What
it changes is only where the state lives: C++ vectors of doubles instead of Python lists of floats, a heap of
plain structs instead of tuples, and plans flattened once per task into arrays of C structs. The scheduler
(which task goes where), the PPE steps and the tracing stay in Python: they run once per task, not per command.

Where a Python float operation has no exact C twin (``%`` and ``//`` on floats) it is written out the way
CPython computes it (``_pymod``, ``_pyfloordiv``).
"""
from libc.math cimport fmod, fma, floor, copysign, INFINITY
cimport cython
from libcpp.vector cimport vector
from cpython.list cimport PyList_GET_ITEM
from cpython.ref cimport PyObject

ctypedef long long i64

import heapq as _heapq

# step kinds (interpreter._DMA ... _NOP)
DEF K_DMA = 0
DEF K_LIST = 1
DEF K_WAIT = 2
DEF K_COMPUTE = 3
DEF K_NOP = 4


# ---------------------------------------------------------------- small C helpers
cdef inline double _pymod(double a, double b) noexcept:
    """Python's ``a % b`` on floats."""
    cdef double mod = fmod(a, b)
    if mod:
        if (b < 0) != (mod < 0):
            mod += b
    else:
        mod = copysign(0.0, b)
    return mod


cdef inline double _posmod(double a, double b) noexcept:
    """``a % b`` for a >= 0 and b > 0, bit-identical to ``fmod`` (and so to Python's ``%``) but without fmod's
    bit-by-bit long division: the remainder a - q*b with the right integer q is exactly representable, so a
    fused multiply-add, which rounds only once, gives it exactly; q from the rounded quotient is off by at most
    one below 2**52 and is corrected (tests/test_engine.py holds it to Python's ``%``)."""
    cdef double q = floor(a / b)
    if q >= 4503599627370496.0:         # 2**52: q might be off by more than one; fmod's long division
        return fmod(a, b)
    cdef double r = fma(-q, b, a)
    if r < 0:
        r = fma(-(q - 1.0), b, a)
    elif r >= b:
        r = fma(-(q + 1.0), b, a)
    return r


cdef inline double _pyfloordiv(double a, double b) noexcept:
    """Python's ``a // b`` on floats (CPython's float_floor_div)."""
    cdef double mod = fmod(a, b)
    cdef double div = (a - mod) / b
    cdef double fd
    if mod:
        if (b < 0) != (mod < 0):
            div -= 1.0
    if div:
        fd = floor(div)
        if div - fd > 0.5:
            fd += 1.0
    else:
        fd = copysign(0.0, a / b)
    return fd


cdef inline long long _ipymod(long long a, long long b) noexcept:
    cdef long long r = a % b
    if r != 0 and ((r < 0) != (b < 0)):
        r += b
    return r


cdef inline long long _ipyfloordiv(long long a, long long b) noexcept:
    cdef long long q = a / b
    if (a % b != 0) and ((a < 0) != (b < 0)):
        q -= 1
    return q


cdef inline int _log2_exact(long long x) noexcept:
    """log2(x) when x is a power of two, else -1."""
    if x <= 0 or (x & (x - 1)):
        return -1
    cdef int k = 0
    while (1 << k) < x:
        k += 1
    return k


cdef inline long long _udiv(long long a, long long b, int shift) noexcept:
    """a // b for a >= 0: a shift when b is a power of two (a 64-bit divide costs tens of cycles)."""
    if shift >= 0:
        return a >> shift
    return a / b


cdef inline long long _umod(long long a, long long b, int shift) noexcept:
    if shift >= 0:
        return a & (b - 1)
    return a % b


cdef inline Py_ssize_t _bisect_right(vector[double]& v, double x) noexcept:
    cdef Py_ssize_t lo = 0, hi = <Py_ssize_t>v.size(), mid
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < v[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


# a binary min-heap of doubles in a vector (heapq's order; only the minimum is ever read)
cdef inline void _hpush(vector[double]& h, double x) noexcept:
    h.push_back(x)
    cdef Py_ssize_t i = <Py_ssize_t>h.size() - 1, p
    while i > 0:
        p = (i - 1) >> 1
        if x < h[p]:
            h[i] = h[p]
            i = p
        else:
            break
    h[i] = x


cdef inline double _hpop(vector[double]& h) noexcept:
    cdef double top = h[0]
    cdef double last = h.back()
    h.pop_back()
    cdef Py_ssize_t n = <Py_ssize_t>h.size(), i = 0, c
    if n == 0:
        return top
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and h[c + 1] < h[c]:
            c += 1
        if h[c] < last:
            h[i] = h[c]
            i = c
        else:
            break
    h[i] = last
    return top


# ---------------------------------------------------------------- resources (resources.py)
cdef class Calendar:
    """resources.Calendar: non-overlapping booked intervals [start, end), sorted; ``free`` the last end."""
    cdef vector[double] _starts
    cdef vector[double] _ends
    cdef public double free

    @property
    def starts(self):
        return list(self._starts)

    @property
    def ends(self):
        return list(self._ends)

    cpdef double earliest(self, double s, double dur) noexcept:
        return _cal_earliest(self, s, dur)

    cpdef void book(self, double s, double dur, double now) noexcept:
        _cal_book(self, s, dur, now)

    cpdef void prune(self, double now) noexcept:
        _cal_prune(self, now)


# The calendar's operations as plain functions: the engine calls them directly (no virtual call, and the
# common cases, a calendar idle from s on and a booking at its end, inline); the methods above are the same
# code for Python callers.
cdef inline double _cal_earliest(Calendar c, double s, double dur) noexcept:
    if c.free <= s:
        return s
    return _cal_earliest_gap(c, s, dur)


cdef double _cal_earliest_gap(Calendar c, double s, double dur) noexcept:
    cdef Py_ssize_t i = _bisect_right(c._ends, s), n = <Py_ssize_t>c._ends.size()
    while i < n:
        if c._starts[i] >= s + dur:
            return s
        if c._ends[i] > s:
            s = c._ends[i]
        i += 1
    return s


cdef inline void _cal_book(Calendar c, double s, double dur, double now) noexcept:
    if dur <= 0:
        return
    cdef double e = s + dur
    if s >= c.free:
        if c._ends.size() and s == c._ends.back():
            c._ends[c._ends.size() - 1] = e
        else:
            c._starts.push_back(s)
            c._ends.push_back(e)
        c.free = e
    else:
        _cal_insert(c, s, e)
    if c._ends.size() > 32 and c._ends[0] <= now:
        _cal_prune(c, now)


cdef void _cal_insert(Calendar c, double s, double e) noexcept:
    """Book [s, e) before the calendar's end, merging with the neighbours it touches."""
    cdef Py_ssize_t i = _bisect_right(c._starts, s), n = <Py_ssize_t>c._starts.size()
    if i and c._ends[i - 1] == s:
        c._ends[i - 1] = e
        if i < n and c._starts[i] == e:
            c._ends[i - 1] = c._ends[i]
            c._starts.erase(c._starts.begin() + i)
            c._ends.erase(c._ends.begin() + i)
    elif i < n and c._starts[i] == e:
        c._starts[i] = s
    else:
        c._starts.insert(c._starts.begin() + i, s)
        c._ends.insert(c._ends.begin() + i, e)


cdef void _cal_prune(Calendar c, double now) noexcept:
    cdef Py_ssize_t k = _bisect_right(c._ends, now)
    if k:
        c._starts.erase(c._starts.begin(), c._starts.begin() + k)
        c._ends.erase(c._ends.begin(), c._ends.begin() + k)


@cython.final
cdef class Link(Calendar):
    """resources.Link: one transfer at a time for bytes / bandwidth."""
    cdef public str name
    cdef public str kind
    cdef public double bw
    cdef long long _ibytes
    cdef double _fbytes
    cdef bint _floats
    cdef public object intervals

    def __init__(self, str name, str kind, double bytes_per_ns, bint record=False):
        self.name, self.kind, self.bw = name, kind, bytes_per_ns
        self.intervals = [] if record else None

    @property
    def bytes(self):
        return (self._ibytes + self._fbytes) if self._floats else self._ibytes

    @property
    def busy(self):
        return self.bytes / self.bw

    cdef inline double chold(self, double start, long long nbytes, double now, double dur) except? -1:
        """hold() from C: integer bytes; ``dur`` < 0 means the bytes at the link's bandwidth."""
        if dur < 0:
            dur = nbytes / self.bw
        _cal_book(self, start, dur, now)
        self._ibytes += nbytes
        if self.intervals is not None:
            self.intervals.append((start, start + dur, nbytes))
        return dur

    def hold(self, double start, nbytes, double now=0.0, dur=None):
        cdef double d
        if dur is None:
            d = nbytes / self.bw
        else:
            d = dur
        self.book(start, d, now)
        if isinstance(nbytes, int):
            self._ibytes += nbytes
        else:
            self._fbytes += nbytes
            self._floats = True
        if self.intervals is not None:
            self.intervals.append((start, start + d, nbytes))
        return d


@cython.final
cdef class Lanes:
    """resources.Lanes: a ring's transfer slots (at most n at once) and its packet start budget."""
    cdef public str name
    cdef public int n
    cdef vector[double] _ends
    cdef vector[double] _begins
    cdef vector[double] _live          # earliest()'s scratch
    cdef public Calendar starts
    cdef public double interval
    cdef public long long packets
    cdef public object intervals
    cdef public double busy_until

    def __init__(self, str name, int n, double packet_interval_ns, bint record=False):
        self.name, self.n = name, n
        self.starts = Calendar()
        self.interval = packet_interval_ns
        self.intervals = [] if record else None

    cpdef double earliest(self, double s, double dur, long long packets) noexcept:
        cdef Py_ssize_t i, k, m, nends
        cdef vector[double]* live = &self._live
        while True:
            s = _cal_earliest(self.starts, s, packets * self.interval)
            i = _bisect_right(self._ends, s)
            nends = <Py_ssize_t>self._ends.size()
            if nends - i < self.n:
                return s
            live.clear()
            for k in range(i, nends):
                if self._begins[k] < s + dur:
                    live.push_back(self._ends[k])
            m = <Py_ssize_t>live.size()
            if m < self.n:
                return s
            s = live[0][m - self.n]

    cpdef int hold(self, double start, double end, long long packets, double now) except -1:
        cdef Py_ssize_t k, i
        if self._ends.size() > 16 and self._ends[0] <= now:
            k = _bisect_right(self._ends, now)
            self._ends.erase(self._ends.begin(), self._ends.begin() + k)
            self._begins.erase(self._begins.begin(), self._begins.begin() + k)
        i = _bisect_right(self._ends, end)
        self._ends.insert(self._ends.begin() + i, end)
        self._begins.insert(self._begins.begin() + i, start)
        if end > self.busy_until:
            self.busy_until = end
        _cal_book(self.starts, start, packets * self.interval, now)
        self.packets += packets
        if self.intervals is not None:
            self.intervals.append((start, end, <Py_ssize_t>self._ends.size()))
        return 0


# ---------------------------------------------------------------- the event engine (engine.py)
cdef struct Ev:
    double t
    long long seq
    int w          # >= 0: step worker w (in C); -1: a Python callback kept in ``py``


cdef inline bint _ev_less(Ev& a, Ev& b) noexcept:
    return a.t < b.t or (a.t == b.t and a.seq < b.seq)


cdef class Engine:
    """engine.Engine with a heap of C structs: (time, sequence) order, the same sequence numbers."""
    cdef public double now
    cdef vector[Ev] heap
    cdef long long _seq
    cdef public long long events
    cdef dict py
    cdef Core core

    def __init__(self):
        self.py = {}

    cdef inline void push(self, double t, int w) noexcept:
        cdef Ev e
        self._seq += 1
        e.t = t if t > self.now else self.now
        e.seq = self._seq
        e.w = w
        self.heap.push_back(e)
        cdef Py_ssize_t i = <Py_ssize_t>self.heap.size() - 1, p
        while i > 0:
            p = (i - 1) >> 1
            if _ev_less(e, self.heap[p]):
                self.heap[i] = self.heap[p]
                i = p
            else:
                break
        self.heap[i] = e

    cdef inline Ev pop(self) noexcept:
        cdef Ev top = self.heap[0]
        cdef Ev last = self.heap.back()
        self.heap.pop_back()
        cdef Py_ssize_t n = <Py_ssize_t>self.heap.size(), i = 0, c
        if n == 0:
            return top
        while True:
            c = 2 * i + 1
            if c >= n:
                break
            if c + 1 < n and _ev_less(self.heap[c + 1], self.heap[c]):
                c += 1
            if _ev_less(self.heap[c], last):
                self.heap[i] = self.heap[c]
                i = c
            else:
                break
        self.heap[i] = last
        return top

    cpdef void at(self, double t, object fn, object arg=None):
        self.py[self._seq + 1] = (fn, arg)
        self.push(t, -1)

    def run(self):
        cdef Ev e
        while self.heap.size():
            e = self.pop()
            self.now = e.t
            self.events += 1
            if e.w >= 0:
                self.core.step(<Worker>self.core.workers[e.w])
            else:
                fn, arg = self.py.pop(e.seq)
                fn(arg)
        return self.now


# ---------------------------------------------------------------- plans and workers
cdef struct COp:
    int kind
    int tag          # DMA/LIST: the tag; WAIT: first index into ``tags``
    int ntags        # WAIT: how many tags
    int op           # 1 get, 2 put
    long long ea
    long long size
    int peer
    int el0          # LIST: first element in ``els``
    int nel
    int slot         # COMPUTE: its (function, units) pair's index: the duration is looked up once a task


@cython.final
cdef class CPlan:
    """A task's compiled plan (interpreter._compile's tuples) flattened into C structs."""
    cdef vector[COp] ops
    cdef vector[int] tags
    cdef vector[i64] els       # (ea, size) pairs of the DMA lists
    cdef public list py              # the tuples, for names, compute functions and the trace
    cdef public list slot_keys       # the distinct (function, units) pairs of the compute steps

    def __init__(self, list compiled):
        cdef COp c
        cdef dict slots = {}
        cdef const i64[:, ::1] mv
        cdef Py_ssize_t k
        self.py = compiled
        self.slot_keys = []
        for t in compiled:
            c.kind = t[0]
            c.tag = c.ntags = c.op = c.peer = c.el0 = c.nel = c.slot = 0
            c.ea = c.size = 0
            if c.kind == K_DMA or c.kind == K_LIST:
                c.tag, c.op, c.size, c.peer = t[1], t[2], t[4], t[5]
                if c.kind == K_DMA:
                    c.ea = t[3]
                else:
                    c.el0 = <int>(self.els.size() // 2)
                    arr = getattr(t[3], "array", None)      # a plan.Pairs: its [n, 2] int64 array, read in C
                    try:
                        mv = arr
                    except (TypeError, ValueError):          # not one (a list of pairs, another dtype)
                        arr = None
                    if arr is not None:
                        for k in range(mv.shape[0]):
                            self.els.push_back(mv[k, 0])
                            self.els.push_back(mv[k, 1])
                        c.nel = <int>mv.shape[0]
                    else:
                        for ea, size in t[3]:
                            self.els.push_back(ea)
                            self.els.push_back(size)
                            c.nel += 1
            elif c.kind == K_WAIT:
                c.tag = <int>self.tags.size()
                for tag in t[1]:
                    self.tags.push_back(tag)
                    c.ntags += 1
            elif c.kind == K_COMPUTE:
                key = (t[3], t[1])
                if key not in slots:
                    slots[key] = len(self.slot_keys)
                    self.slot_keys.append(key)
                c.slot = slots[key]
                c.size = t[4]
            self.ops.push_back(c)


@cython.final
cdef class Worker:
    """interpreter._Worker: a worker's plan position, MFC queue, tag groups and counters."""
    cdef public int idx
    cdef public object task
    cdef public object ops
    cdef public CPlan plan
    cdef public Py_ssize_t pc
    cdef vector[double] queue
    cdef double tagdone[64]
    cdef public double t, tstart
    cdef public list slots
    cdef public long long ls_used
    cdef public object costs
    cdef public double spill_ns_per_byte
    cdef public double compute_ns, dma_wait_ns, queue_stall_ns, issue_ns, busy_ns
    cdef public long long tasks, commands
    cdef vector[double] sdur         # this task's compute durations by slot (< 0: not looked up yet)

    def __init__(self, int idx):
        self.idx = idx
        self.slots = []
        for i in range(64):
            self.tagdone[i] = 0.0


cdef class Core:
    """The interpreter's inner loop (PlanMachine._step). Subclasses supply the machine's transfers; this
    base calls the Python model's ``transfer`` and ``transfer_list``."""
    cdef public Engine engine
    cdef public object model
    cdef public list workers
    cdef public long long queue_depth, chip_limit
    cdef public double issue_ns, wait_ns, cycle_ns
    cdef public bint trace
    cdef public long long commands, bytes_moved
    cdef vector[double] chip_inflight

    def __init__(self, model, Engine engine, list workers):
        self.model, self.engine, self.workers = model, engine, workers
        engine.core = self
        self.queue_depth, self.chip_limit = model.queue_depth, model.chip_limit
        self.issue_ns, self.wait_ns, self.cycle_ns = model.issue_ns, model.wait_ns, model.cycle_ns
        self.trace = model.trace_on

    cdef double transfer_c(self, double t, int w, int op, long long ea, long long size, int peer, double proc_ns) except? -1:
        return self.model.transfer(t, w, op, ea, size, peer)

    cdef double transfer_list_c(self, double t, int w, int op, CPlan plan, COp* c, object pyop) except? -1:
        return self.model.transfer_list(t, w, op, pyop[3])

    cpdef int step(self, Worker w) except -1:
        """Run ``w``'s plan from its pc until it blocks (PlanMachine._step)."""
        cdef Engine eng = self.engine
        cdef double now = eng.now
        cdef double t = now if now > w.t else w.t
        cdef CPlan plan = w.plan
        cdef Py_ssize_t pc = w.pc, n = <Py_ssize_t>plan.ops.size()
        cdef long long depth = self.queue_depth
        cdef double issue_ns = self.issue_ns, wait_ns = self.wait_ns
        cdef bint chip_binds = self.chip_limit < depth * len(self.workers)
        cdef bint trace = self.trace
        cdef long long commands = 0, nbytes = 0
        cdef bint blocked = False
        cdef double block = 0.0, t_ready, done, tmax, dur
        cdef COp* c
        cdef int k
        cdef tuple pyop
        cdef dict memo
        cdef object d, units
        while pc < n:
            c = &plan.ops[pc]
            if t > now:
                if eng.heap.size() and eng.heap[0].t <= t:
                    block = t
                    blocked = True
                    break
                now = t
                eng.now = t
            if c.kind <= K_LIST:
                while w.queue.size() and w.queue[0] <= t:
                    _hpop(w.queue)
                if <long long>w.queue.size() >= depth:
                    w.queue_stall_ns += w.queue[0] - t
                    block = w.queue[0]
                    blocked = True
                    break
                if chip_binds:
                    while self.chip_inflight.size() and self.chip_inflight[0] <= t:
                        _hpop(self.chip_inflight)
                    if <long long>self.chip_inflight.size() >= self.chip_limit:
                        w.queue_stall_ns += self.chip_inflight[0] - t
                        block = self.chip_inflight[0]
                        blocked = True
                        break
                t_ready = t + issue_ns
                if c.kind == K_DMA:
                    done = self.transfer_c(t_ready, w.idx, c.op, c.ea, c.size, c.peer, -1.0)
                else:
                    done = self.transfer_list_c(t_ready, w.idx, c.op, plan, c, plan.py[pc])
                commands += 1
                nbytes += c.size
                _hpush(w.queue, done)
                if chip_binds:
                    _hpush(self.chip_inflight, done)
                if done > w.tagdone[c.tag]:
                    w.tagdone[c.tag] = done
                if trace:
                    self.model._trace_dma(w, plan.py[pc], t, done)
                t = t_ready
                pc += 1
            elif c.kind == K_WAIT:
                t += wait_ns
                tmax = t
                for k in range(c.tag, c.tag + c.ntags):
                    if w.tagdone[plan.tags[k]] > tmax:
                        tmax = w.tagdone[plan.tags[k]]
                pc += 1
                if tmax > t:
                    w.dma_wait_ns += tmax - t
                    t = tmax
            elif c.kind == K_COMPUTE:
                dur = w.sdur[c.slot]
                if dur < 0:                    # first use in this task: the model's memo (fn -> units -> ns)
                    pyop = <tuple>PyList_GET_ITEM(plan.py, pc)
                    memo = <dict>(<dict>w.costs)[pyop[3]]
                    units = pyop[1]
                    d = memo.get(units)
                    if d is None:
                        d = memo[units] = memo["cost"].cycles(units) * self.cycle_ns
                    dur = w.sdur[c.slot] = d
                if w.spill_ns_per_byte and dur < c.size * w.spill_ns_per_byte:
                    dur = c.size * w.spill_ns_per_byte
                w.compute_ns += dur
                if trace:
                    pyop = <tuple>PyList_GET_ITEM(plan.py, pc)
                    self.model.ev_compute.append((w.idx, w.task.name, pyop[2], t, dur, w.ls_used))
                pc += 1
                t += dur
            else:
                pc += 1
        w.pc = pc
        w.commands += commands
        w.issue_ns += commands * issue_ns
        self.commands += commands
        self.bytes_moved += nbytes
        if blocked:
            w.t = block
            eng.push(block, w.idx)
            return 0
        w.t = t
        if t > now:
            eng.push(t, w.idx)
            return 0
        self.model._task_end(w)
        return 0

    cpdef int start(self, Worker w) except -1:
        """A task's first step: its compute durations not looked up yet, then run."""
        w.sdur.assign(len(w.plan.slot_keys), -1.0)
        return self.step(w)


# ---------------------------------------------------------------- the Cell (cell.py)
@cython.final
cdef class Route:
    """A ring candidate of a transfer kind: its lanes, hops, and links (ports, then ring segments), the
    links also as borrowed pointers (``path`` keeps them alive) so the inner loop does no list iteration,
    type test or reference counting."""
    cdef Lanes lanes
    cdef int hops
    cdef list path
    cdef vector[PyObject*] links
    cdef double inv_bw

    def __init__(self, Lanes lanes, int hops, tuple path, double inv_bw):
        self.lanes, self.hops, self.path, self.inv_bw = lanes, hops, list(path), inv_bw
        for link in self.path:
            if not isinstance(link, Link):
                raise TypeError(f"a route's path holds {type(link).__name__}, not Link")
            self.links.push_back(<PyObject*>link)


@cython.final
cdef class CellCore(Core):
    """cell.CellModel.transfer and its phases."""
    cdef long long packet, ppe_unit, nch, banks, interleave, mic_depth, span
    cdef int sh_il, sh_nch, sh_banks, sh_span, sh_packet
    cdef double cmd_ns, elem_ns, cmd_latency_ns, arb_ns, hop_ns, dram_ns, bank_ns, turn_ns, refi, rfc
    cdef double write_ahead_ns
    cdef vector[double] mfc_free
    cdef vector[double] mic_q
    cdef vector[int] xdr_dir
    cdef vector[vector[double]] bank_free
    cdef Link cmdbus
    cdef list xdr
    cdef list routes
    cdef long long nroute
    cdef vector[i64] _per, _bank
    cdef vector[char] _seen

    def __init__(self, model, Engine engine, list workers):
        super().__init__(model, engine, workers)
        m = model
        self.packet, self.ppe_unit = m.packet, m.ppe_unit
        self.nch, self.banks, self.interleave, self.mic_depth = m.nch, m.banks, m.interleave, m.mic_depth
        self.cmd_ns, self.elem_ns = m.cmd_ns, m.elem_ns
        self.cmd_latency_ns, self.arb_ns, self.hop_ns = m.cmd_latency_ns, m.arb_ns, m.hop_ns
        self.dram_ns, self.bank_ns, self.turn_ns, self.refi, self.rfc = m.dram_ns, m.bank_ns, m.turn_ns, m.refi, m.rfc
        self.write_ahead_ns = m.write_ahead_ns
        self.mfc_free = list(m.mfc_free)
        self.xdr_dir = list(m.xdr_dir)
        self.bank_free = [list(b) for b in m.bank_free]
        self.cmdbus = m.cmdbus
        self.xdr = list(m.xdr)
        self.span = self.nch * self.banks
        self.sh_il, self.sh_nch, self.sh_banks = _log2_exact(self.interleave), _log2_exact(self.nch), _log2_exact(self.banks)
        self.sh_span, self.sh_packet = _log2_exact(self.span), _log2_exact(self.packet)
        self.nroute = len(workers) + 2          # route table: (unit, peer + 1, op) -> its ring candidates
        self.routes = [None] * ((self.nroute * self.nroute) * 3)
        self._per.resize(self.nch)
        self._bank.resize(self.nch)
        self._seen.resize(self.nch)
        if self.refi <= 0:
            raise ValueError("memory.refresh_interval_ns must be positive")

    cdef inline double command(self, double t, int w, double proc_ns, long long packets, double now) except? -1:
        cdef double p = self.mfc_free[w]
        if t > p:
            p = t
        p += proc_ns
        self.mfc_free[w] = p
        cdef Link cb = self.cmdbus
        cdef double dur = (packets * self.packet) / cb.bw
        cdef double c = _cal_earliest(cb, p, dur)
        cb.chold(c, packets * self.packet, now, -1.0)
        return c + self.packet / cb.bw + self.cmd_latency_ns

    cdef double data(self, double s, double end_after, int w, int op, int peer, long long wire, long long packets,
                     double now) except? -1:
        cdef Py_ssize_t key = ((<Py_ssize_t>w * self.nroute) + peer + 1) * 3 + op
        cands = self.routes[key]
        if cands is None:
            cands = self.routes[key] = [Route(*spec) for spec in self.model._route(w, op, peer)]
        cdef Route r, best = None
        cdef Link link
        cdef Lanes lanes
        cdef PyObject* lp
        cdef Py_ssize_t i, nc = len(<list>cands), k, nl
        cdef double dur, x, x0, best_x = 0.0, best_dur = 0.0
        for i in range(nc):
            r = <Route>PyList_GET_ITEM(<list>cands, i)
            dur = wire * r.inv_bw
            x = s if s + dur >= end_after else end_after - dur
            # x only moves forward below, so a ring that cannot start before the best one so far cannot win
            # (a win must be strictly earlier): skipping it gives the reference engine's choice exactly
            if best is not None and x >= best_x:
                continue
            lanes = r.lanes
            nl = <Py_ssize_t>r.links.size()
            while True:
                x0 = x
                for k in range(nl):
                    lp = r.links[k]
                    if (<Link>lp).free > x:
                        x = _cal_earliest(<Link>lp, x, wire / (<Link>lp).bw)
                if lanes.busy_until > x or lanes.starts.free > x:
                    x = lanes.earliest(x, dur, packets)
                if x == x0:
                    break
            if best is None or x < best_x:
                best, best_x, best_dur = r, x, dur
        nl = <Py_ssize_t>best.links.size()
        for k in range(nl):
            (<Link>best.links[k]).chold(best_x, wire, now, -1.0)
        best.lanes.hold(best_x, best_x + best_dur, packets, now)
        return best_x + best_dur + best.hops * self.hop_ns

    cdef inline long long fold(self, long long k) noexcept:
        cdef long long span = self.span
        cdef int sh = self.sh_span
        cdef long long h = k
        k = _udiv(k, span, sh)
        while k:
            h ^= k
            k = _udiv(k, span, sh)
        return h

    cdef inline double mic_admit(self, double t) noexcept:
        while self.mic_q.size() and self.mic_q[0] <= t:
            _hpop(self.mic_q)
        if <long long>self.mic_q.size() >= self.mic_depth:
            t = _hpop(self.mic_q)
        return t

    cdef int dram(self, double t, long long ea, long long size, bint read, double now, double* d0, double* d1) except -1:
        cdef long long il = self.interleave, nch = self.nch, banks = self.banks
        cdef int sil = self.sh_il, snch = self.sh_nch, sbk = self.sh_banks
        cdef long long first = _udiv(ea, il, sil), last = _udiv(ea + size - 1, il, sil)
        cdef long long h, k, lo, hi, ch, left, nbytes, accesses, q
        cdef double s, e
        if first == last:
            h = self.fold(first)
            self.channel(_umod(h, nch, snch), _umod(_udiv(h, nch, snch), banks, sbk), size, 1, t, read, now, d0, d1)
            return 0
        cdef i64* per = self._per.data()
        cdef i64* bank_of = self._bank.data()
        cdef char* seen = self._seen.data()
        for k in range(nch):
            per[k] = 0
            bank_of[k] = 0
            seen[k] = 0
        if last - first < 2 * nch:
            for k in range(first, last + 1):
                lo = ea if ea > k * il else k * il
                hi = (ea + size) if (ea + size) < (k + 1) * il else (k + 1) * il
                h = self.fold(k)
                ch = _umod(h, nch, snch)
                per[ch] += hi - lo
                if not seen[ch]:
                    seen[ch] = 1
                    bank_of[ch] = _umod(_udiv(h, nch, snch), banks, sbk)
        else:
            q = _udiv(size, nch, snch)
            for k in range(nch):
                per[k] = q
            left = nch
            for k in range(first, first + 2 * nch):
                h = self.fold(k)
                ch = _umod(h, nch, snch)
                if k == first:
                    per[ch] += size - q * nch
                if not seen[ch]:
                    seen[ch] = 1
                    bank_of[ch] = _umod(_udiv(h, nch, snch), banks, sbk)
                    left -= 1
                    if not left:
                        break
        d0[0] = INFINITY
        d1[0] = 0.0
        for ch in range(nch):
            nbytes = per[ch]
            if nbytes:
                accesses = _udiv(nbytes + il - 1, il, sil)
                if accesses < 1:
                    accesses = 1
                accesses = _udiv(accesses + banks - 1, banks, sbk)
                self.channel(ch, bank_of[ch], nbytes, accesses, t, read, now, &s, &e)
                if s < d0[0]:
                    d0[0] = s
                if e > d1[0]:
                    d1[0] = e
        return 0

    cdef int channel(self, long long ch, long long bank, long long nbytes, long long accesses, double t, bint read,
                     double now, double* out_s, double* out_e) except -1:
        cdef vector[double]* bf = &self.bank_free[ch]
        cdef double a = t if t > bf[0][bank] else bf[0][bank]
        bf[0][bank] = a + accesses * self.bank_ns
        cdef Link link = <Link>PyList_GET_ITEM(self.xdr, ch)
        cdef double dur = nbytes / link.bw
        cdef int direction = 1 if read else 2
        if self.xdr_dir[ch] != direction:
            dur += self.turn_ns
            self.xdr_dir[ch] = direction
        cdef double base = dur
        cdef double s = (a + self.dram_ns) if read else a
        cdef double refi = self.refi, rfc = self.rfc, off, d, q
        cdef bint moved
        while True:
            if link.free > s:
                s = _cal_earliest(link, s, dur)
            off = _posmod(s, refi)
            moved = off < rfc
            if moved:
                s += rfc - off
                off = rfc
            q = off + base
            # the refreshes inside the transfer: Python's (off + base) // refi, which is 0 (exactly, as CPython
            # computes it) whenever the transfer ends before the next refresh, the common case
            d = base if q < refi else base + <double>(<long long>_pyfloordiv(q, refi)) * rfc
            if not moved and d == dur:
                break
            dur = d
            if link.free <= s or _cal_earliest(link, s, dur) == s:
                break
        link.chold(s, nbytes, now, dur)
        out_s[0] = s
        out_e[0] = s + dur
        return 0

    cdef double transfer_c(self, double t, int w, int op, long long ea, long long size, int peer, double proc_ns) except? -1:
        cdef double now = self.engine.now
        cdef long long packet = self.packet
        cdef long long packets = _udiv(_umod(ea, packet, self.sh_packet) + size + packet - 1, packet, self.sh_packet)
        cdef long long wire = (((ea & 15) + size + 15) >> 4) << 4
        cdef double ready, d0, d1, s
        if proc_ns < 0:
            proc_ns = self.cmd_ns if w != self.ppe_unit else 0.0
        ready = self.command(t, w, proc_ns, packets, now)
        if peer >= 0:
            return self.data(ready + self.arb_ns, 0.0, w, op, peer, wire, packets, now)
        t = self.mic_admit(ready)
        if op == 1:
            self.dram(t, ea, size, True, now, &d0, &d1)
            _hpush(self.mic_q, d1)
            return self.data(d0 + self.arb_ns, d1, w, op, peer, wire, packets, now)
        s = t + self.arb_ns
        self.dram(s, ea, size, False, now, &d0, &d1)
        _hpush(self.mic_q, d1)
        return self.data(s, d1 - self.write_ahead_ns, w, op, peer, wire, packets, now)

    cdef double transfer_list_c(self, double t, int w, int op, CPlan plan, COp* c, object pyop) except? -1:
        cdef double done = t, d
        cdef double proc = self.cmd_ns
        cdef int k
        for k in range(c.el0, c.el0 + c.nel):
            d = self.transfer_c(t, w, op, plan.els[2 * k], plan.els[2 * k + 1], -1, proc)
            proc = self.elem_ns
            if d > done:
                done = d
        return done

    def transfer(self, double t, int w, int op, long long ea, long long size, int peer, proc_ns=None):
        return self.transfer_c(t, w, op, ea, size, peer, -1.0 if proc_ns is None else <double>proc_ns)

    def transfer_list(self, double t, int w, int op, elements):
        cdef double done = t, d
        cdef double proc = self.cmd_ns
        for ea, size in elements:
            d = self.transfer_c(t, w, op, ea, size, -1, proc)
            proc = self.elem_ns
            if d > done:
                done = d
        return done


# ---------------------------------------------------------------- the PC (smp.py)
@cython.final
cdef class SmpCore(Core):
    """smp.SmpModel.transfer."""
    cdef long long line, cps, nmc
    cdef bint write_allocate, interleave
    cdef double lat, remote
    cdef list mc, port, mab, ht

    def __init__(self, model, Engine engine, list workers):
        super().__init__(model, engine, workers)
        m = model
        self.line, self.cps = m.line, m.cps
        self.write_allocate, self.interleave = m.write_allocate, m.interleave
        self.lat, self.remote = m.lat, m.remote
        self.mc, self.port, self.mab = list(m.mc), list(m.port), list(m.mab)
        self.nmc = len(self.mc)
        self.ht = [[m.ht.get((a, b)) for b in range(self.nmc)] for a in range(self.nmc)]

    cdef inline double _book(self, Link link, double t, long long nbytes) except? -1:
        cdef double s = t if t > link.free else link.free
        return s + link.chold(s, nbytes, t, -1.0)

    cdef double transfer_c(self, double t, int w, int op, long long ea, long long size, int peer, double proc_ns) except? -1:
        cdef long long line = self.line
        cdef long long lines = _ipyfloordiv(_ipymod(ea, line) + size + line - 1, line) * line
        cdef Link port = <Link>self.port[w]
        cdef double s, end, e
        if peer >= 0:
            s = t if t > port.free else port.free
            return s + port.chold(s, lines, t, -1.0)
        cdef long long read_bytes = lines if (op == 1 or self.write_allocate) else 0
        cdef long long mem_bytes = lines * (2 if (op == 2 and self.write_allocate) else 1)
        cdef long long me = _ipyfloordiv(w, self.cps)
        cdef long long nsock = self.nmc if self.interleave else 1
        cdef long long share = _ipyfloordiv(mem_bytes, nsock)
        cdef long long k, k0, k1
        cdef bint remote = False
        end = self._book(port, t, lines)
        if read_bytes:
            e = self._book(<Link>self.mab[w], t, read_bytes)
            if e > end:
                end = e
        if self.interleave:
            k0, k1 = 0, self.nmc
        else:
            k0, k1 = me, me + 1
        for k in range(k0, k1):
            e = self._book(<Link>self.mc[k], t, share)
            if e > end:
                end = e
            if k != me:
                remote = True
                e = self._book(<Link>(self.ht[k][me] if op == 1 else self.ht[me][k]), t, share)
                if e > end:
                    end = e
        s = t
        cdef double dur = end - t
        if op == 2:
            return s + dur
        return s + dur + self.lat + (self.remote if remote else 0.0)

    cdef double transfer_list_c(self, double t, int w, int op, CPlan plan, COp* c, object pyop) except? -1:
        cdef double done = t, d
        cdef int k
        for k in range(c.el0, c.el0 + c.nel):
            d = self.transfer_c(t, w, op, plan.els[2 * k], plan.els[2 * k + 1], -1, -1.0)
            if d > done:
                done = d
        return done

    def transfer(self, double t, int w, int op, long long ea, long long size, int peer):
        return self.transfer_c(t, w, op, ea, size, peer, -1.0)

    def transfer_list(self, double t, int w, int op, elements):
        cdef double done = t, d
        for ea, size in elements:
            d = self.transfer_c(t, w, op, ea, size, -1, -1.0)
            if d > done:
                done = d
        return done


def posmod(double a, double b):
    """The engine's ``a % b`` for a >= 0, b > 0 (``_posmod``), for the tests that hold it to Python's."""
    return _posmod(a, b)
