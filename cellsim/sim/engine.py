"""A small deterministic discrete-event engine: a heap of (time, sequence, callback, argument).

Callbacks instead of generators keep it fast (the simulator must sustain 200,000 MFC commands per second of
host time); the sequence number makes equal-time events run in the order they were scheduled, so the same
inputs always give the same trace.
"""
from __future__ import annotations

import heapq
from typing import Any, Callable


class Engine:
    __slots__ = ("now", "_heap", "_seq", "events")

    def __init__(self):
        self.now = 0.0
        self._heap: list = []
        self._seq = 0
        self.events = 0

    def at(self, t: float, fn: Callable[[Any], None], arg: Any = None) -> None:
        """Run ``fn(arg)`` at time ``t`` (never earlier than now)."""
        self._seq += 1
        heapq.heappush(self._heap, (t if t > self.now else self.now, self._seq, fn, arg))

    def run(self) -> float:
        heap, pop = self._heap, heapq.heappop
        while heap:
            t, _, fn, arg = pop(heap)
            self.now = t
            self.events += 1
            fn(arg)
        return self.now
