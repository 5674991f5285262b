"""Bandwidth resources of the machine models.

``Link`` is an exclusive server: a transfer holds it for ``bytes / bandwidth`` from its start, and the next
transfer starts no earlier than that (first come, first served in issue order). ``Lanes`` bounds how many
transfers a ring carries at once. Both can record their busy intervals so tests can check the invariants
(no link ever carries two transfers at once, no ring more than its lane count).
"""
from __future__ import annotations


class Link:
    __slots__ = ("name", "kind", "bw", "free", "bytes", "intervals")

    def __init__(self, name: str, kind: str, bytes_per_ns: float, record: bool = False):
        self.name, self.kind, self.bw = name, kind, bytes_per_ns
        self.free = 0.0
        self.bytes = 0
        self.intervals: list | None = [] if record else None

    @property
    def busy(self) -> float:
        """Nanoseconds this link was held: exclusive, so exactly its bytes over its bandwidth."""
        return self.bytes / self.bw

    def hold(self, start: float, nbytes: int) -> float:
        dur = nbytes / self.bw
        self.free = start + dur
        self.bytes += nbytes
        if self.intervals is not None:
            self.intervals.append((start, start + dur, nbytes))
        return dur


class Lanes:
    """A ring's transfer slots (at most ``n`` at once) and its packet start budget (one every ``interval``)."""
    __slots__ = ("name", "free", "start_free", "interval", "packets", "intervals")

    def __init__(self, name: str, n: int, packet_interval_ns: float, record: bool = False):
        self.name = name
        self.free = [0.0] * n
        self.start_free = 0.0
        self.interval = packet_interval_ns
        self.packets = 0
        self.intervals: list | None = [] if record else None

    def earliest(self) -> float:
        f = min(self.free)
        return f if f > self.start_free else self.start_free

    def hold(self, start: float, end: float, packets: int) -> None:
        i = self.free.index(min(self.free))
        self.free[i] = end
        self.start_free = start + packets * self.interval
        self.packets += packets
        if self.intervals is not None:
            self.intervals.append((start, end, i))
