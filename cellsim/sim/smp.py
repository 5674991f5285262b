"""The PC (shared-memory multiprocessor) memory system: the Cell's plans, with each DMA command standing for the
loads or stores that stream the same bytes through the caches."""
from __future__ import annotations

from ..machine import Machine
from .interpreter import PlanMachine

__all__ = ["SmpModel"]


class SmpModel(PlanMachine):
    """A shared-memory multiprocessor (the Opteron PC): the same plans, with each DMA command standing for
    the loads or stores that stream the same bytes through a core's caches. A get is cache misses: at
    most ``cache.outstanding_misses`` lines in flight per core (so a core alone gets at most that many
    lines per memory latency), served by the sockets' memory controllers (pages interleaved over both:
    half of each stream crosses HyperTransport from the other socket, with its latency), arriving a
    memory latency after they start; a store stream also reads its lines when caches write-allocate, and
    its writes are posted. The plan's local-store buffers are the core's cached working set: from L1 when
    they fit it, else every compute step reads its bytes from L2 at L2's bandwidth. Tasks run on the cores
    with no dispatch cost (threads are started once); PPE steps run on a core too (there is no fifth
    unit), through the same caches (``cache_traffic``)."""

    processor = "k8"
    host_processor = "k8"
    worker_label = "core"
    host_on_worker = True

    core_class = "SmpCore"

    def __init__(self, machine: Machine, *, trace: bool = False, engine: str | None = None):
        super().__init__(machine, trace=trace, engine=engine)
        m = machine
        bw = m.memory.bandwidth_bytes_per_s_per_socket / 1e9
        self.mc = [self.Link(f"socket{s}.mem", "memory", bw, trace) for s in range(m.cores.sockets)]
        port = m.cores.load_store_bytes_per_cycle * m.clock.core_hz / 1e9
        self.port = [self.Link(f"core{c}.ls", "port", port, trace) for c in range(m.units)]
        c = m.cache
        self.line = c.line_bytes
        self.l1, self.l2 = c.l1d_bytes, c.l2_bytes
        self.l2_bw = c.l2_bytes_per_cycle * m.clock.core_hz / 1e9
        self.miss_group = c.outstanding_misses * c.line_bytes
        self.write_allocate = m.memory.write_allocate
        self.interleave = m.memory.interleave_sockets and m.cores.sockets > 1
        self.lat = m.memory.latency_ns
        self.remote = m.memory.remote_latency_ns
        # Little's law: a core's misses in flight over the latency they see (half remote when interleaved)
        avg = self.lat + (self.remote / 2 if self.interleave else 0.0)
        self.mab = [self.Link(f"core{c_}.misses", "port", self.miss_group / avg, trace) for c_ in range(m.units)]
        ht = m.hypertransport.bytes_per_s_per_direction / 1e9
        self.ht = {(a, b): self.Link(f"HT{a}->{b}", "link", ht, trace)
                   for a in range(m.cores.sockets) for b in range(m.cores.sockets) if a != b}
        self.links = [*self.mc, *self.ht.values(), *self.port, *self.mab]
        self.cps = m.cores.cores_per_socket

    @staticmethod
    def _book(link, t: float, nbytes: int) -> float:
        s = t if t > link.free else link.free
        return s + link.hold(s, nbytes, t)

    def buffer_ns_per_byte(self, ls_used: int) -> float:
        return 1.0 / self.l2_bw if ls_used > self.l1 else 0.0

    def host_step(self, t, start: float, unit: int) -> float:
        """A PPE step on core ``unit``: its instructions (out of order: L2 hits cost only L2's bandwidth),
        and its misses to memory, ``cache.outstanding_misses`` lines at a time, overlapped with them."""
        compute = self._host_cycles(t) * self.cycle_ns
        spill, l2b = self.cache_traffic(t, self.l1, self.l2)
        end = start + max(compute, l2b / self.l2_bw)
        # a put already reads its lines when the caches write-allocate (transfer)
        return max(end, self.host_memory(t, start, unit, self.miss_group, spill, rfo=False))

    def transfer(self, t: float, w: int, op: int, ea: int, size: int, peer: int) -> float:
        lines = (((ea % self.line) + size + self.line - 1) // self.line) * self.line
        port = self.port[w]
        if peer >= 0:  # cache-to-cache: the consumer's load port only
            s = max(t, port.free)
            return s + port.hold(s, lines, t)
        read_bytes = lines if op == 1 or self.write_allocate else 0
        mem_bytes = lines * (2 if (op == 2 and self.write_allocate) else 1)
        me = w // self.cps
        socks = range(len(self.mc)) if self.interleave else (me,)
        share = mem_bytes // len(socks)
        # each resource carries its part first come, first served from t; the transfer is done when the
        # last part is (the resources pipeline: a busy link does not idle the others)
        end = self._book(port, t, lines)
        if read_bytes:
            end = max(end, self._book(self.mab[w], t, read_bytes))
        remote = False
        for k in socks:
            end = max(end, self._book(self.mc[k], t, share))
            if k != me:
                remote = True
                end = max(end, self._book(self.ht[(k, me) if op == 1 else (me, k)], t, share))
        s = t
        dur = end - t
        if op == 2:                     # stores are posted: done once the memory system has them
            return s + dur
        return s + dur + self.lat + (self.remote if remote else 0.0)
