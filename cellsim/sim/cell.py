"""The Cell BE's bus and memory side: the MFC, the EIB's command bus and data rings, the MIC and XDR.

One DMA command (or one element of a DMA list) issued by an SPU goes through, in order:

1. **the MFC's DMA controller**, which takes the SPE's commands one at a time (``mfc.command_bus_cycles``
   for a command, ``mfc.list_element_bus_cycles`` for each further element of a list: elements are
   processed in order) and unrolls each into bus requests of at most one 128-byte packet;
2. **the command bus**: the address concentrator accepts one request per bus cycle for the whole chip
   (Kistler et al. 2006; this is the 204.8 GB/s sustained figure of R), so each packet books one bus cycle;
3. **the command phase** (reflection to every unit, snoop, combined response): ``eib.command_latency_bus_cycles``
   of latency, which holds nothing;
4. **data arbitration** (``eib.data_arbitration_bus_cycles``), then **the data phase**: the source port, the
   ring segments on the shorter way round and the destination port carry the packets at 16 bytes a bus
   cycle, within a ring's limits of three transfers at once and a packet start every three bus cycles;
   ``eib.hop_latency_bus_cycles`` per ring stop passed is time of flight;
5. **for memory, the MIC and XDR**: the address picks a channel (``memory.interleave_bytes``) and a bank;
   a bank is busy ``memory.bank_busy_ns`` per access, the first data leaves the device
   ``memory.latency_cycles`` after the access starts, the channel carries it at its 12.8 GB/s, a change of
   direction costs ``memory.turnaround_ns``, every ``memory.refresh_interval_ns`` the channel refreshes for
   ``memory.refresh_ns``, and at most ``memory.queue_depth`` requests wait in the controller. A get's data
   crosses the EIB as the DRAM delivers it; a put completes when the MIC has its data (the write is posted)
   but the MIC's buffers (``queue_depth`` packets) let puts run no further ahead of the DRAM writes.

Every booking is made in a resource's calendar (``resources.py``): a transfer holds a link only while its
data moves there, so a latency never blocks unrelated traffic.
"""
from __future__ import annotations

import heapq
from ..machine import Machine
from .interpreter import PlanMachine

__all__ = ["CellModel"]


class CellModel(PlanMachine):
    """Cell BE: SPEs with MFC queues, per-SPE EIB ports, the command bus, four rings, the MIC and XDR."""

    processor = "spu"
    host_processor = "ppu"
    worker_label = "SPE"

    core_class = "CellCore"

    def __init__(self, machine: Machine, *, trace: bool = False, engine: str | None = None):
        super().__init__(machine, trace=trace, engine=engine)
        m = machine
        core_ns = 1e9 / m.clock.core_hz
        bus_ns = self.bus_ns = 1e9 / m.clock.bus_hz
        self.queue_depth = m.mfc.queue_depth
        self.chip_limit = m.mfc.chip_max_in_flight
        self.issue_ns = m.spe.mfc_issue_cycles * core_ns
        self.wait_ns = m.spe.tag_wait_cycles * core_ns
        self.ppe_free = [0.0] * m.ppe.threads
        self._dispatch = m.ppe.mailbox_write_cycles * core_ns
        self._complete = m.ppe.mailbox_read_cycles * core_ns
        # MFC
        self.cmd_ns = m.mfc.command_bus_cycles * bus_ns
        self.elem_ns = m.mfc.list_element_bus_cycles * bus_ns
        self.mfc_free = [0.0] * (m.spe.count + 1)      # the last: the PPE's L2 miss requests (no MFC)
        self.ppe_unit = m.spe.count
        # EIB
        self.cmd_latency_ns = m.eib.command_latency_bus_cycles * bus_ns
        self.arb_ns = m.eib.data_arbitration_bus_cycles * bus_ns
        self.hop_ns = m.eib.hop_latency_bus_cycles * bus_ns
        port = m.eib.port_bytes_per_bus_cycle / bus_ns
        seg = m.eib.ring_bytes_per_bus_cycle / bus_ns
        self.packet = m.eib.packet_bytes
        rec = trace
        self.cmdbus = self.Link("EIB.command", "eib", self.packet / (m.eib.command_bus_cycles_per_request * bus_ns), rec)
        self.mic_out = self.Link("MIC.out", "port", port, rec)
        self.mic_in = self.Link("MIC.in", "port", port, rec)
        self.spe_in = [self.Link(f"SPE{i}.in", "port", port, rec) for i in range(m.spe.count)]
        self.spe_out = [self.Link(f"SPE{i}.out", "port", port, rec) for i in range(m.spe.count)]
        self.spe_in.append(self.Link("PPE.in", "port", port, rec))      # the PPE's ring stop (its L2's misses)
        self.spe_out.append(self.Link("PPE.out", "port", port, rec))
        # the PPU's one pipeline, shared by its threads: each PPE step holds it for its issue cycles
        self.pipeline = self.Link("PPE.pipeline", "core", 1.0, rec)
        ppe = m.ppe
        self.l1, self.l2, self.line = ppe.l1d_bytes, ppe.l2_bytes, ppe.line_bytes
        self.miss_group = ppe.outstanding_loads * ppe.line_bytes
        self.l2_line_ns = ppe.l2_latency_cycles * core_ns / ppe.outstanding_loads
        stops = list(m.eib.ring_stops)
        self.nstops = len(stops)
        self.stop = {name: k for k, name in enumerate(stops)}
        self.rings = m.eib.rings
        self.segs = [[self.Link(f"ring{r}.seg{k}", "eib", seg, rec) for k in range(self.nstops)]
                     for r in range(self.rings)]
        start_ns = m.eib.ring_start_interval_bus_cycles * bus_ns
        self.lanes = [self.Lanes(f"ring{r}", m.eib.ring_max_concurrent, start_ns, rec) for r in range(self.rings)]
        # MIC and XDR
        mem = m.memory
        self.nch = mem.channels
        self.xdr = [self.Link(f"XDR{c}", "memory", mem.bandwidth_bytes_per_s / mem.channels / 1e9, rec)
                    for c in range(mem.channels)]
        self.xdr_dir = [1] * mem.channels          # idle channels face the read direction
        self.banks = mem.banks
        self.bank_free = [[0.0] * mem.banks for _ in range(mem.channels)]
        self.interleave = mem.interleave_bytes
        self.dram_ns = mem.latency_cycles * core_ns
        self.bank_ns = mem.bank_busy_ns
        self.turn_ns = mem.turnaround_ns
        self.refi = mem.refresh_interval_ns
        self.rfc = mem.refresh_ns
        self.mic_depth = mem.queue_depth
        self.mic_q: list[float] = []
        # the MIC's buffering lets a stream of puts run ahead of the DRAM writes by this much
        self.write_ahead_ns = mem.queue_depth * self.packet / (mem.bandwidth_bytes_per_s / 1e9)
        self.links = [self.cmdbus, *self.xdr, self.mic_out, self.mic_in, *self.spe_in, *self.spe_out, self.pipeline,
                      *[s for ring in self.segs for s in ring]]
        self._paths: dict[tuple[int, int], list] = {}
        self._routes: dict[int, tuple] = {}

    def dispatch_ns(self) -> float:
        return self._dispatch

    def complete_ns(self) -> float:
        return self._complete

    # ------------------------------------------------------------ routes
    def _candidates(self, a: int, b: int) -> list:
        """Rings (and their segments) that can carry a transfer from stop a to stop b: the shorter
        direction, both when the stops are exactly opposite (a transfer never goes more than halfway)."""
        key = (a, b)
        c = self._paths.get(key)
        if c is None:
            n, half = self.nstops, self.nstops // 2
            cw, ccw = (b - a) % n, (a - b) % n
            c = []
            for r in range(self.rings):
                clockwise = r < self.rings // 2
                hops = cw if clockwise else ccw
                if hops == 0 or hops > half:
                    continue
                segs = [self.segs[r][(a + k) % n if clockwise else (a - k - 1) % n] for k in range(hops)]
                c.append((self.lanes[r], hops, segs))
            self._paths[key] = c
        return c

    def _route(self, w: int, op: int, peer: int) -> tuple:
        """The ports and ring candidates of a transfer kind (cached per SPE, op, peer)."""
        get = op == 1
        me = self.stop["PPE" if w == self.ppe_unit else f"SPE{w}"]
        if peer >= 0:
            other = self.stop[f"SPE{peer}"]
            src, dst = (other, me) if get else (me, other)
            ports = (self.spe_out[peer], self.spe_in[w]) if get else (self.spe_out[w], self.spe_in[peer])
        elif get:
            src, dst = self.stop["MIC"], me
            ports = (self.mic_out, self.spe_in[w])
        else:
            src, dst = me, self.stop["MIC"]
            ports = (self.spe_out[w], self.mic_in)
        out = []
        for lanes, hops, segs in self._candidates(src, dst):
            path = (*ports, *segs)
            out.append((lanes, hops, path, 1.0 / min(link.bw for link in path)))
        return out

    # ------------------------------------------------------------ the PPE's steps
    def host_step(self, t, start: float, unit: int) -> float:
        """A PPE step on thread ``unit`` from ``start``: its instructions on the in-order PPU, which it
        shares with the other thread (it holds the pipeline for the cycles in which it issues; the other
        thread fills the stalls), the L1 misses its calls' working data makes in L2, and its memory
        traffic: L2 misses of 128-byte lines, ``ppe.outstanding_loads`` at a time, from the PPE's ring
        stop over the EIB to the MIC and XDR, beside the SPEs' DMA (``cache_traffic``). The loads run
        ahead of the instructions that use them, so the step ends when the slower of the two does."""
        now = self.engine.now
        cyc = self.cycle_ns
        compute = self._host_cycles(t) * cyc
        issue = self._host_cycles(t, "ppu.issue") * cyc if t.calls else compute
        b = self.pipeline.earliest(start, issue)
        self.pipeline.hold(b, issue, now)
        spill, l2b = self.cache_traffic(t, self.l1, self.l2)
        end = max(start + compute, b + issue) + (l2b / self.line) * self.l2_line_ns
        return max(end, self.host_memory(t, start, self.ppe_unit, self.miss_group, spill, rfo=True))

    # ------------------------------------------------------------ the phases
    def _command(self, t: float, w: int, proc_ns: float, packets: int, now: float) -> float:
        """MFC processing (in order per SPE), then one command-bus cycle per packet; returns when the
        first packet's combined response is known (the data may move from then on)."""
        p = self.mfc_free[w]
        if t > p:
            p = t
        p += proc_ns
        self.mfc_free[w] = p
        cb = self.cmdbus
        dur = packets * self.packet / cb.bw
        c = cb.earliest(p, dur)
        cb.hold(c, packets * self.packet, now)
        return c + self.packet / cb.bw + self.cmd_latency_ns

    def _data(self, s: float, end_after: float, w: int, op: int, peer: int, wire: int, packets: int,
              now: float) -> float:
        """Book the data phase at the earliest time >= ``s`` on the best ring; it may not end before
        ``end_after`` (a get from memory cannot outrun the DRAM). Returns the arrival time."""
        key = ((w << 8) + peer + 1) * 4 + op
        cands = self._routes.get(key)
        if cands is None:
            cands = self._routes[key] = self._route(w, op, peer)
        best = None
        for lanes, hops, path, inv_bw in cands:
            dur = wire * inv_bw             # the slowest link on the way sets the pace
            x = s if s + dur >= end_after else end_after - dur
            while True:
                x0 = x
                for link in path:
                    if link.free > x:           # (the common case, a link idle from x on, costs no call)
                        x = link.earliest(x, wire / link.bw)
                if lanes.busy_until > x or lanes.starts.free > x:
                    x = lanes.earliest(x, dur, packets)
                if x == x0:
                    break
            if best is None or x < best[0]:
                best = (x, lanes, hops, path, dur)
        x, lanes, hops, path, dur = best
        for link in path:
            link.hold(x, wire, now)
        lanes.hold(x, x + dur, packets, now)
        return x + dur + hops * self.hop_ns

    def _fold(self, k: int) -> int:
        """Channel and bank index of interleave unit ``k``: the address bits above the channel and bank bits
        are XOR-folded into them, as memory controllers do, so that a power-of-two stride (a matrix's rows)
        spreads over the channels and banks instead of hitting one bank (a modelling choice: the MIC's own
        mapping is not public)."""
        span = self.nch * self.banks
        h = k
        k //= span
        while k:
            h ^= k
            k //= span
        return h

    def _mic_admit(self, t: float) -> float:
        """When the MIC can take one more request: it holds ``memory.queue_depth`` requests, each from its
        arrival until its DRAM access is done. (A request here is one command; the hardware queues its
        128-byte bus requests, which this fluid model does not follow one by one.)"""
        q = self.mic_q
        while q and q[0] <= t:
            heapq.heappop(q)
        if len(q) >= self.mic_depth:
            t = heapq.heappop(q)
        return t

    def _dram(self, t: float, ea: int, size: int, read: bool, now: float) -> tuple[float, float]:
        """The DRAM part of a request the MIC admitted at ``t``: bank, device latency, channel time.
        Returns (first data, last data) on the channels."""
        il, nch, banks = self.interleave, self.nch, self.banks
        first, last = ea // il, (ea + size - 1) // il
        fold = self._fold
        if first == last:                                # one interleave unit: one channel, one bank
            h = fold(first)
            return self._channel(h % nch, (h // nch) % banks, size, 1, t, read, now)
        per = [0] * nch
        bank_of = [0] * nch
        seen = [False] * nch
        if last - first < 2 * nch:
            for k in range(first, last + 1):
                lo, hi = max(ea, k * il), min(ea + size, (k + 1) * il)
                h = fold(k)
                ch = h % nch
                per[ch] += hi - lo
                if not seen[ch]:
                    seen[ch] = True
                    bank_of[ch] = (h // nch) % banks
        else:
            for k in range(nch):
                per[k] = size // nch
            left = nch
            for k in range(first, first + 2 * nch):      # each channel's first unit names its bank
                h = fold(k)
                ch = h % nch
                if k == first:
                    per[ch] += size - (size // nch) * nch
                if not seen[ch]:
                    seen[ch] = True
                    bank_of[ch] = (h // nch) % banks
                    left -= 1
                    if not left:
                        break
        d0, d1 = float("inf"), 0.0
        for ch in range(nch):
            nbytes = per[ch]
            if nbytes:
                accesses = -(-max(1, -(-nbytes // il)) // banks)
                s, e = self._channel(ch, bank_of[ch], nbytes, accesses, t, read, now)
                if s < d0:
                    d0 = s
                if e > d1:
                    d1 = e
        return d0, d1

    def _channel(self, ch: int, bank: int, nbytes: int, accesses: int, t: float, read: bool,
                 now: float) -> tuple[float, float]:
        """``nbytes`` on channel ``ch`` from ``bank`` (``accesses`` row cycles of it), the request at the
        MIC at ``t``: the bank, the device latency (reads), turnaround, refresh. Returns (start, end)."""
        bf = self.bank_free[ch]
        a = t if t > bf[bank] else bf[bank]
        bf[bank] = a + accesses * self.bank_ns
        link = self.xdr[ch]
        dur = nbytes / link.bw
        direction = 1 if read else 2
        if self.xdr_dir[ch] != direction:
            dur += self.turn_ns
            self.xdr_dir[ch] = direction
        base = dur
        s = a + self.dram_ns if read else a
        refi, rfc = self.refi, self.rfc
        while True:                       # refresh: the channel is unavailable rfc ns every refi ns
            if link.free > s:
                s = link.earliest(s, dur)
            off = s % refi
            moved = off < rfc
            if moved:
                s += rfc - off
                off = rfc
            d = base + int((off + base) // refi) * rfc      # the refreshes it runs into
            if not moved and d == dur:    # the gap found still holds
                break
            dur = d
            if link.free <= s or link.earliest(s, dur) == s:
                break
        link.hold(s, nbytes, now, dur)
        return s, s + dur

    def transfer(self, t: float, w: int, op: int, ea: int, size: int, peer: int,
                 proc_ns: float | None = None) -> float:
        """One transfer whose MFC command is issued (written to the queue) at ``t``; its completion time."""
        now = self.engine.now
        packet = self.packet
        packets = ((ea % packet) + size + packet - 1) // packet
        wire = (((ea & 15) + size + 15) >> 4) << 4
        if proc_ns is None:
            proc_ns = self.cmd_ns if w != self.ppe_unit else 0.0    # the L2 sends its misses itself
        ready = self._command(t, w, proc_ns, packets, now)
        if peer >= 0:                           # local store to local store
            return self._data(ready + self.arb_ns, 0.0, w, op, peer, wire, packets, now)
        t = self._mic_admit(ready)
        if op == 1:                             # get from memory: DRAM, then the EIB as the data comes
            d0, d1 = self._dram(t, ea, size, True, now)
            heapq.heappush(self.mic_q, d1)
            return self._data(d0 + self.arb_ns, d1, w, op, peer, wire, packets, now)
        s = t + self.arb_ns                     # put: posted once the MIC has the data, but no further
        d0, d1 = self._dram(s, ea, size, False, now)     # ahead of the DRAM writes than its buffers allow
        heapq.heappush(self.mic_q, d1)
        return self._data(s, d1 - self.write_ahead_ns, w, op, peer, wire, packets, now)

    def transfer_list(self, t: float, w: int, op: int, elements) -> float:
        """A DMA list: the MFC processes its elements in order, each a transfer of its own."""
        done = t
        proc = self.cmd_ns
        for ea, size in elements:
            d = self.transfer(t, w, op, ea, size, -1, proc)
            proc = self.elem_ns
            if d > done:
                done = d
        return done
