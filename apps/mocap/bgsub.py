"""The first phase of a tracked frame: background subtraction as SPE tasks (``kernels/bgsub.cl``).

Its own module because both the video front end (a user's video, frame by frame) and the frame's timing
build this graph.
"""
from __future__ import annotations

from cellsim.graph import TaskGraph
from cellsim.machine import Machine


def _split(n: int, parts: int) -> list[tuple[int, int]]:
    per = -(-n // parts)
    return [(a, min(n, a + per)) for a in range(0, n, per)]


def bgsub_graph(m: Machine, width: int = 320, height: int = 240, frame=None, background=None):
    g = TaskGraph(m, "bgsub")
    n = width * height
    fr = g.region("frame", frame.reshape(-1) if frame is not None else None, nbytes=3 * n)
    bg = g.region("background", background.reshape(-1) if background is not None else None, nbytes=3 * n)
    mask = g.region("mask", nbytes=n)
    rows_per = _band_rows(m, width, height)
    band = rows_per * width              # 16 rows: 15 KB of frame + 15 KB of background a chunk
    spes = m.spe.count
    rows = _split(height // rows_per, spes)
    for s, (a, b) in enumerate(rows):
        name = f"bgsub{s}"
        p = g.plan(name)
        bufs = [(p.ls.alloc(f"in{i}", 6 * band), p.ls.alloc(f"out{i}", band)) for i in range(2)]
        for i, r in enumerate(range(a, b)):
            inb, outb = bufs[i % 2]
            if i >= 2:
                p.wait(2 + i % 2)
            p.get_span(inb, fr, 3 * band, i % 2, src_off=3 * band * r)
            p.get_span(inb, bg, 3 * band, i % 2, buf_off=3 * band, src_off=3 * band * r)
            p.wait(i % 2)
            p.compute(0, inb, outb, 3 * band, dst_size=band, units=band, arg=40, name="bgsub")
            p.put_span(outb, mask, band, 2 + i % 2, dst_off=band * r)
        p.wait_all()
        g.spe_task(name, "bgsub", p, reads=[fr.slice(3 * band * a, 3 * band * (b - a)),
                                            bg.slice(3 * band * a, 3 * band * (b - a))],
                   writes=[mask.slice(band * a, band * (b - a))])
    return g, mask


def _band_rows(m: Machine, width: int, height: int) -> int:
    """Rows per bgsub chunk: 16, halved until two (6 + 1)-byte-per-pixel buffers fit the local store."""
    budget = m.ls_data_bytes - 2 * m.mfc.best_alignment
    rows = 16
    while rows > 1 and (2 * 7 * rows * width > budget or height % rows):
        rows //= 2
    return rows
