"""Main memory as the task graphs see it: named, aligned effective-address regions carved from one arena.

Its own module so that DMA plans (:mod:`cellsim.plan`) and task graphs (:mod:`cellsim.graph`) both use
regions without importing each other.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import GraphError


@dataclass(frozen=True)
class Region:
    """A named, aligned range of main memory (an effective-address range).

    ``slice()`` gives a sub-range that keeps the root's name, so tasks touching disjoint slices of one
    buffer do not depend on each other, while overlapping ones do.
    """
    name: str
    ea: int
    size: int
    root: str = ""

    def slice(self, off: int, size: int) -> "Region":
        if off < 0 or size <= 0 or off + size > self.size:
            raise GraphError(f"region {self.name!r}: slice {off}+{size} outside its {self.size} B")
        return Region(f"{self.key}[{off}:{off + size}]", self.ea + off, size, self.key)

    @property
    def key(self) -> str:
        return self.root or self.name

    def overlaps(self, other: "Region") -> bool:
        return self.ea < other.ea + other.size and other.ea < self.ea + self.size


class MainMemory:
    """The effective-address space: one page-aligned byte arena that regions are carved from."""

    def __init__(self, nbytes: int, align: int = 128):
        self.capacity = nbytes
        self.align = align
        self.top = 0
        self.regions: dict[str, Region] = {}
        self._init: dict[str, np.ndarray] = {}

    def alloc(self, name: str, nbytes: int, init: np.ndarray | None = None) -> Region:
        if name in self.regions:
            raise GraphError(f"main memory: region {name!r} allocated twice")
        base = -(-self.top // self.align) * self.align
        if base + nbytes > self.capacity:
            raise GraphError(f"main memory: region {name!r} ({nbytes} B) does not fit: {base} B used of "
                             f"{self.capacity} B")
        r = Region(name, base, int(nbytes))
        self.regions[name] = r
        self.top = base + nbytes
        if init is not None:
            data = np.ascontiguousarray(init).view(np.uint8).reshape(-1)
            if data.size != nbytes:
                raise GraphError(f"region {name!r}: initial data has {data.size} B, region has {nbytes} B")
            self._init[name] = data
        return r

    def write(self, name: str, data: np.ndarray) -> None:
        """Replace region ``name``'s initial data (the same size), so a graph built once runs again on new
        input: the plans, and so every DMA command, stay as they were checked."""
        r = self.regions.get(name)
        d = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
        if r is None or d.size != r.size:
            raise GraphError(f"main memory: cannot write {d.size} B to region {name!r}"
                             + ("" if r is None else f" of {r.size} B"))
        self._init[name] = d

    def forget_data(self) -> None:
        """Drop the regions' initial data, for a graph kept (or sent) only to be timed: the models read its
        plans and regions, never the bytes. A functional run of it then starts from zeros."""
        self._init.clear()

    def initial_image(self, into: np.ndarray | None = None, holding: frozenset = frozenset()) -> np.ndarray:
        """The arena as it is before any task runs: zeros plus each region's initial data. ``into``: an
        arena of this size to fill instead of a new one, whose regions named in ``holding`` already hold
        their data (``runtime.Arena`` keeps them from the run before)."""
        img = aligned_empty(max(self.top, 16)) if into is None else into
        at = 0                                  # regions are carved in address order: zero only the gaps
        for name, r in self.regions.items():
            data = self._init.get(name)
            if data is not None:
                img[at:r.ea] = 0
                if name not in holding:
                    img[r.ea:r.ea + r.size] = data
                at = r.ea + r.size
        img[at:] = 0
        return img


def aligned_empty(nbytes: int, align: int = 4096) -> np.ndarray:
    """A uint8 array whose data pointer is ``align``-byte aligned (PoCL needs this for host pointers)."""
    raw = np.empty(nbytes + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + nbytes]
