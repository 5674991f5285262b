"""Multi-scale cascade detection as SPE task graphs (``kernels/haar.cl``), OpenCV's ``detectMultiScale``
semantics, and its cost on the machine models.

The frame is scaled as OpenCV does (factor 1, f, f^2 ... while the scaled image holds a window; bilinear,
``cv2.resize`` with ``INTER_LINEAR_EXACT``; on the machines a PPE step of ``kernels/host.cl`` fn 9, which
tests/test_host.py holds bit-exact to it), window positions ``step`` apart (2 while the factor is
at most 2, else 1). Each scale's positions are cut into tiles of T x T positions; a **task** is one
detector over a band of consecutive tiles (an SPE's share, which can span scales): it gets its packed
cascade into the local store once, then for each tile gets the tile's descriptor and pixel rows by one DMA
list (double-buffered), computes the tile's integral images (fn 0) and the cascade (fn 1), and puts the
stages each window passed. T is the largest of 32, 24, 16 and 8 whose two work buffers fit the local store
beside the cascade, scale by scale, so a big cascade gets small tiles and a local store too small for the
cascade is a ``LocalStoreOverflow``. Each of the two buffers is one slot holding a tile's list, pixels,
sums and results, so a band whose tiles have different sides fits wherever each of its tiles does.

Detections are OpenCV's: windows passing every stage, grouped by ``group_rectangles`` (``minNeighbors``,
eps 0.2), so OpenCV's own cascades give what ``cv2.CascadeClassifier.detectMultiScale`` gives.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from cellsim.errors import CellsimError, LocalStoreOverflow
from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine
from cellsim.plan import parts_bytes

from .cascade import Cascade
from .config import ARBITRATION_IOU, MIN_NEIGHBORS, as_point

TILE_SIDES = (32, 24, 16, 8)
DESC = 32


@dataclass
class Scale:
    factor: float
    size: tuple[int, int]          # scaled image (w, h)
    window: tuple[int, int]        # window in original pixels
    step: int
    xs: np.ndarray                 # window positions in the scaled image
    ys: np.ndarray


def scales(img_wh, win, scale_factor=1.1, min_size=None, max_size=None, max_scales=None) -> list[Scale]:
    """OpenCV's scale list (CascadeClassifierImpl::detectMultiScaleNoGrouping)."""
    if scale_factor <= 1.0:
        raise CellsimError(f"--scale-factor {scale_factor}: must be above 1")
    W, H = img_wh
    out = []
    factor = 1.0
    while True:
        ww, wh = int(round(win[0] * factor)), int(round(win[1] * factor))
        sw, sh = int(round(W / factor)), int(round(H / factor))
        if sw < win[0] or sh < win[1]:
            break
        if max_size and (ww > max_size[0] or wh > max_size[1]):
            break
        if not (min_size and (ww < min_size[0] or wh < min_size[1])):
            step = 1 if factor > 2.0 else 2
            out.append(Scale(factor, (sw, sh), (ww, wh), step,
                             np.arange(0, max(sw - win[0], 0), step), np.arange(0, max(sh - win[1], 0), step)))
            if max_scales and len(out) == max_scales:
                break
        factor *= scale_factor
    return out


def tile_side(m: Machine, cascade_bytes: int, win, step: int, name: str = "detector") -> int:
    """The largest tile (positions per side) whose two work buffers fit beside the cascade; a
    ``LocalStoreOverflow`` naming ``name`` where even the smallest does not."""
    budget = m.ls_data_bytes - cascade_bytes - 8 * m.mfc.best_alignment
    for T in TILE_SIDES:
        span = (T - 1) * step + max(win)
        work = _work_bytes(span, span, step)
        tile_in = DESC + span * -(-(span + 15) // 16) * 16
        need = 2 * (work + tile_in + _out_bytes(T * T)) + 2 * m.mfc.list_element_bytes * (span + 1)
        if need <= budget:
            return T
    total = cascade_bytes + need + 8 * m.mfc.best_alignment
    raise LocalStoreOverflow(
        f"{name}: its cascade ({cascade_bytes} B) and two buffers of the smallest tile ({T} x {T} positions, "
        f"{need} B) need {total} B with alignment: they do not fit an SPE's {m.ls_data_bytes} B of "
        f"local-store data ({m.spe.local_store_bytes} B less {m.spe.reserved_bytes} B reserved)")


def integral_stride(cw: int, step: int) -> int:
    """uints per integral row in the kernel's layout (kernels/haar.cl: haar_stride)."""
    if step == 1:
        return (cw + 4 + 3) & ~3
    return 2 * ((((cw + 2) >> 1) + 3 + 3) & ~3)


def _work_bytes(cw, ch, step=1):
    return DESC + 2 * 4 * ((ch + 1) * integral_stride(cw, step) + 8)


def _tile_in_bytes(rw, ch):
    return DESC + ch * rw


def _stage_bytes(nwin: int) -> int:
    """fn 1's stage bytes for a tile of ``nwin`` windows (one each), padded to 16: where its margins begin."""
    return -(-nwin // 16) * 16


def _out_bytes(nwin: int) -> int:
    """fn 1's results for a tile of ``nwin`` windows: a byte each (the stages passed), padded to 16, then
    a float each (a detected window's summed stage margins), padded to 16."""
    return _stage_bytes(nwin) + _stage_bytes(4 * nwin)


@dataclass
class Tile:
    scale: int
    x0: int                 # first position (scaled-image pixels)
    y0: int
    tw: int
    th: int
    ox: int                 # x0 - floor16(x0)
    cw: int
    ch: int
    rw: int                 # bytes per fetched row


@dataclass
class Plan:
    """What a detection graph computes: for each detector its scales' tiles and where their results go."""
    cascades: list
    scales: list
    tiles: dict = field(default_factory=dict)        # detector index -> [Tile]
    out_off: dict = field(default_factory=dict)      # (detector, tile index) -> byte offset in the results
    levels: list = field(default_factory=list)       # the scaled images' regions
    strides: list = field(default_factory=list)
    steps: dict = field(default_factory=dict)        # (detector, tile index) -> (plan, step index) of fn 1
    windows: list = field(default_factory=list)      # per detector: its _Windows, made at the first detect()
    charges: list = field(default_factory=list)      # (plan, its fn 1 step indices, their keys), made once
    pyramid: str = "linear"                           # how the scales are made (``pyramid_level``)


def _tiles(sc: Scale, si: int, win, T: int) -> list[Tile]:
    out = []
    st = sc.step
    for ty in range(0, len(sc.ys), T):
        for tx in range(0, len(sc.xs), T):
            x0, y0 = int(sc.xs[tx]), int(sc.ys[ty])
            tw, th = min(T, len(sc.xs) - tx), min(T, len(sc.ys) - ty)
            cw, ch = (tw - 1) * st + win[0], (th - 1) * st + win[1]
            a = x0 // 16 * 16
            rw = -(-(x0 + cw) // 16) * 16 - a
            out.append(Tile(si, x0, y0, tw, th, x0 - a, cw, ch, rw))
    return out


def build_graph(m: Machine, cascades: list[Cascade], gray: np.ndarray | None, img_wh, *, scale_factor=1.1,
                min_size=None, max_size=None, max_scales=None, name="detect", pyramid: str = "linear"):
    """The detection graph of ``cascades`` over one frame (``gray``: its pixels, or None to fill later).
    Each tile is charged its first stage until a run measures its work (``charge``). ``pyramid``: the
    scales bilinear from the frame as OpenCV makes them ("linear"), or by area ("area", ``area_resize``)."""
    if pyramid not in ("linear", "area"):
        raise CellsimError(f"pyramid {pyramid!r}: 'linear' (OpenCV's) or 'area'")
    g = TaskGraph(m, name)
    packed = [c.pack() for c in cascades]
    win = cascades[0].window
    for c in cascades:
        if c.window != win:
            raise CellsimError(f"detectors in one graph need one window size: {cascades[0].name} is {win}, "
                               f"{c.name} is {c.window}")
    scs = scales(img_wh, win, scale_factor, min_size, max_size, max_scales)
    if not scs:
        raise CellsimError(f"image {img_wh[0]}x{img_wh[1]} is smaller than the {win[0]}x{win[1]} window")
    # the scaled images, each row padded to 16 bytes (DMA rows), made by the PPE
    levels, regions = [], []
    for si, sc in enumerate(scs):
        sw, sh = sc.size
        stride = -(-(sw + 16) // 16) * 16
        levels.append(stride)
        regions.append(g.region(f"scale{si}", nbytes=(sh + 1) * stride))
    W, H = img_wh
    frame = g.region("frame", nbytes=W * H)
    copy = HostCall("stream", 0, W * H, 2 * W * H)                      # the frame into its padded rows
    if pyramid == "area":       # the PPE pads the frame; the SPEs make the other scales, a band each
        g.ppe_step("pyramid", None, reads=[frame], writes=regions[:1], calls=[copy])
        _area_tasks(g, scs, regions, levels)
    else:                       # the PPE makes every scale from the frame, as OpenCV does
        g.ppe_step("pyramid", None, reads=[frame], writes=regions,
                   calls=[copy] + [HostCall("host", 9, s.size[0] * s.size[1], W * H + (s.size[1] + 1) * st)
                                   for s, st in zip(scs[1:], levels[1:])])
    plan = Plan(cascades, scs, levels=regions, strides=levels, pyramid=pyramid)
    if gray is not None:
        fill(g, plan, gray)
    off = 0
    casc_regions = [g.region(f"cascade{d}", p) for d, p in enumerate(packed)]
    for d, c in enumerate(cascades):
        tl = []
        for si, sc in enumerate(scs):
            T = tile_side(m, packed[d].nbytes, win, sc.step, f"detector {c.name!r}")
            tl += _tiles(sc, si, win, T)
        plan.tiles[d] = tl
        for t, tile in enumerate(tl):
            plan.out_off[(d, t)] = off
            off += _out_bytes(tile.tw * tile.th)
    results = g.region("stages", nbytes=max(off, 16))
    descs = {}
    for d in range(len(cascades)):
        arr = np.array([[t.ox, t.cw, t.ch, t.rw, t.tw, t.th, scs[t.scale].step, 0] for t in plan.tiles[d]], np.int32)
        descs[d] = g.region(f"tiles{d}", arr)
    spes = m.spe.count
    for d, c in enumerate(cascades):
        tl = plan.tiles[d]
        # bands: consecutive tiles, about an equal share of windows per SPE
        weights = np.array([t.tw * t.th for t in tl], np.float64)
        cuts = np.searchsorted(np.cumsum(weights), np.linspace(0, weights.sum(), spes + 1)[1:-1])
        bounds = [0, *[int(x) for x in cuts], len(tl)]
        for b in range(spes):
            lo, hi = bounds[b], bounds[b + 1]
            if hi <= lo:
                continue
            _detect_task(g, f"{c.name}#{d}.band{b}", d, tl[lo:hi], lo, regions, levels, casc_regions[d], descs[d],
                         results, plan)
    return g, plan, results


AREA_ROWS = (16, 8, 4, 2, 1)      # output rows an SPE makes at a time, the most whose buffers fit


def _area_bytes(W, H, sc, strides, k, ny) -> tuple[int, int, int, int]:
    """(input rows, sums, output, list entries) bytes of ``ny`` output rows of scale ``k`` by area."""
    dw, dh = sc.size
    nj = -(-ny * H // dh) + 1
    pad = lambda n: -(-n // 16) * 16       # noqa: E731
    return pad(nj * strides[0]), pad(4 * nj * dw), pad(ny * strides[k]) + 8 * dw, nj


def _area_tasks(g: TaskGraph, scs: list, regions: list, strides: list) -> None:
    """Scales 1.. by area averaging (``area_resize``) on the SPEs: each SPE makes a band of each scale's
    rows, ``AREA_ROWS`` rows at a time: it gets the frame's rows they cover (scale 0's padded rows) by one
    DMA list, runs host.cl fn 29 (the rows' column shares) and fn 30 (the band's rows, rounded to bytes)
    in its local store, and puts the rows. A chunk's parameters are rows of the task's table (``arg``)."""
    m = g.machine
    W, H = scs[0].size
    if W * H > MAX_AREA_PIXELS:
        raise CellsimError(f"area pyramid of a {W}x{H} frame: its sums need more than 32 bits (at most "
                           f"{MAX_AREA_PIXELS} pixels; pyramid='linear' has no such limit)")
    esz = m.mfc.list_element_bytes
    budget = m.ls_data_bytes - 8 * m.mfc.best_alignment

    def ls_bytes(k, ny):
        rows, sums, out, nj = _area_bytes(W, H, scs[k], strides, k, ny)
        return rows + sums + out + esz * nj
    fits = [ny for ny in AREA_ROWS if max(ls_bytes(k, ny) for k in range(1, len(scs))) <= budget]
    if not fits:
        raise LocalStoreOverflow(f"area pyramid of a {W}x{H} frame: one output row's buffers do not fit an "
                                 f"SPE's {m.ls_data_bytes} B of local store")
    ny_max = fits[0]
    spes = m.spe.count
    for b in range(spes):
        chunks = []                                   # (scale, first output row, rows)
        for k, sc in enumerate(scs):
            if not k:
                continue
            dh = sc.size[1]
            lo, hi = dh * b // spes, dh * (b + 1) // spes
            chunks += [(k, y, min(ny_max, hi - y)) for y in range(lo, hi, ny_max)]
        if not chunks:
            continue
        name = f"pyramid.spe{b}"
        p = g.plan(name)
        need = [_area_bytes(W, H, scs[k], strides, k, ny) for k, _, ny in chunks]
        # one slot for a chunk's rows, list, sums and output, sized by the largest chunk (as _detect_task's)
        sizes = [(rows, esz * nj, sums, out) for rows, sums, out, nj in need]
        align = m.mfc.best_alignment
        slot = p.ls.alloc("slot", max(parts_bytes(z, align) for z in sizes))
        table = []
        for (k, y0, ny), (_, _, out_bytes, _), z in zip(chunks, need, sizes):
            rows, lst, sums, out = slot.parts(("rows", "list", "sums", "out"), z, align)
            dw, dh = scs[k].size
            j0, j1 = y0 * H // dh, ((y0 + ny) * H - 1) // dh + 1
            nj = j1 - j0
            p.getl(rows, lst, [(regions[0], j * strides[0], strides[0]) for j in range(j0, j1)], 1)
            p.wait(1)
            table.append([W, nj, dw, strides[0], 0, 0, 0, 0])
            p.compute(29, rows, sums, nj * strides[0], dst_size=4 * nj * dw, units=nj * W, arg=len(table) - 1,
                      name="area rows")
            table.append([W, H, dw, dh, strides[k], j0, y0, ny])
            p.compute(30, sums, out, 4 * nj * dw, dst_size=out_bytes, units=nj * dw, arg=len(table) - 1,
                      name="area columns")
            p.put_span(out, regions[k], ny * strides[k], 2, dst_off=y0 * strides[k])
            p.wait(2)
        writes = [regions[k].slice(y0 * strides[k], ny * strides[k]) for k, y0, ny in chunks]
        g.spe_task(name, "host", p, reads=[regions[0]], writes=writes, params=np.array(table, np.int32).ravel())


def _detect_task(g, name, d, tiles, first, regions, strides, casc, desc, results, plan) -> None:
    p = g.plan(name)
    m = g.machine
    esz = m.mfc.list_element_bytes
    cbuf = p.ls.alloc("cascade", casc.size)
    p.get_span(cbuf, casc, casc.size, 0)
    # a band's tiles can come from scales of different tile sides, so each of the two buffers of the double
    # buffering is one slot holding a tile's list, pixels, sums and results, sized by the largest tile:
    # tile_side fits each tile, while the largest list, pixels, sums and results taken apart may not fit
    sizes = [(esz * (1 + t.ch), _tile_in_bytes(t.rw, t.ch), _work_bytes(t.cw, t.ch, plan.scales[t.scale].step),
              _out_bytes(t.tw * t.th)) for t in tiles]
    align = m.mfc.best_alignment
    slots = [p.ls.alloc(f"slot{k}", max(parts_bytes(z, align) for z in sizes)) for k in range(2)]
    p.wait(0)

    # each tile's list, pixels, sums and results in its slot
    bufs = [slots[i % 2].parts((f"list{i % 2}", f"tile{i % 2}", f"sums{i % 2}", f"out{i % 2}"), z, align)
            for i, z in enumerate(sizes)]

    def fetch(i):
        t = tiles[i]
        lst, tin, _, _ = bufs[i]
        base = t.y0 * strides[t.scale] + (t.x0 - t.ox)
        els = [(desc, (first + i) * DESC, DESC)] + \
              [(regions[t.scale], base + r * strides[t.scale], t.rw) for r in range(t.ch)]
        p.getl(tin, lst, els, 1 + i % 2)
    touched = set()

    def step(i):
        t = tiles[i]
        k = i % 2
        _, tin, work, out = bufs[i]
        _, in_b, wb, osz = sizes[i]
        npx = t.cw * t.ch
        p.compute(0, tin, work, in_b, dst_size=wb, units=npx, name="integral")
        u = -(-t.tw // 4) * t.th * sum(len(w.features) for w in plan.cascades[d].stages[0].weak)
        p.compute(1, work, out, wb, dst_size=osz, units=max(1, u), arg=cbuf.offset - work.offset, name="cascade")
        plan.steps[(d, first + i)] = (p, len(p.steps) - 1)
        p.put_span(out, results, osz, 3 + k, dst_off=plan.out_off[(d, first + i)])
        touched.add(t.scale)
    p.double_buffered(len(tiles), fetch, step)
    p.wait_all()
    lo = plan.out_off[(d, first)]
    last = tiles[-1]
    hi = plan.out_off[(d, first + len(tiles) - 1)] + _out_bytes(last.tw * last.th)
    g.spe_task(name, "haar", p, reads=[casc, desc, *(regions[s] for s in sorted(touched))],
               writes=[results.slice(lo, hi - lo)])


def _area_pass(a: np.ndarray, n_out: int) -> np.ndarray:
    """``area_resize``'s pass along the last axis: each of ``n_out`` outputs' exact integer share of the
    inputs (an input pixel i covers [i n_out, (i+1) n_out) and an output x covers [x n, (x+1) n)): its
    first and last inputs' overlaps, and n_out times the inputs between (running sums)."""
    n = a.shape[-1]
    x = np.arange(n_out, dtype=np.int64)
    ia, ib = x * n // n_out, ((x + 1) * n - 1) // n_out
    one = ia == ib
    wa = np.where(one, n, (ia + 1) * n_out - x * n).astype(np.uint32)
    wb = np.where(one, 0, (x + 1) * n - ib * n_out).astype(np.uint32)
    a = a.astype(np.uint32, copy=False)           # the kernel's uints (area_resize bounds the sums)
    c = np.zeros(a.shape[:-1] + (n + 1,), np.uint32)
    np.cumsum(a, axis=-1, out=c[..., 1:])
    mid = c[..., ib] - c[..., np.minimum(ia + 1, ib)]
    return wa * a[..., ia] + wb * a[..., ib] + np.uint32(n_out) * mid


MAX_AREA_PIXELS = (1 << 32) // 256      # 255 w h below 2^32: the kernel's uint sums


def area_resize(img: np.ndarray, dw: int, dh: int) -> np.ndarray:
    """An area-averaging downscale of a byte image to dw x dh, in integers: the mean of the input pixels
    each output pixel covers, each weighted by its exact overlap, rounded as ``kernels/host.cl`` fn 29 and
    30 do it (the sum times round(2^32 / (w h)), plus 2^31, over 2^32). A window scanned at a coarse scale
    then sees the frame as a training window sees its render (``data``: INTER_AREA), not the aliasing of
    bilinear taps 6 pixels apart. tests/test_host.py holds the kernel to it."""
    sh, sw = img.shape
    if not (1 <= dw <= sw and 1 <= dh <= sh):
        raise CellsimError(f"area_resize: {sw}x{sh} to {dw}x{dh}: a downscale only")
    if sw * sh > MAX_AREA_PIXELS:
        raise CellsimError(f"area_resize: a {sw}x{sh} image: its sums need more than 32 bits (at most "
                           f"{MAX_AREA_PIXELS} pixels)")
    h = _area_pass(img, dw)
    v = _area_pass(np.ascontiguousarray(h.T), dh).T
    den = sw * sh
    M = ((1 << 33) + den) // (2 * den)
    return np.minimum(255, (v.astype(np.uint64) * np.uint64(M) + np.uint64(1 << 31)) >> np.uint64(32)).astype(np.uint8)


def pyramid_level(gray: np.ndarray, size, pyramid: str = "linear") -> np.ndarray:
    """One scale of the scan: the frame itself, or resized from it to ``size`` (w, h), bilinear as OpenCV's
    ``detectMultiScale`` (``INTER_LINEAR_EXACT``, host.cl fn 9) or by area (``area_resize``, fn 29 and 30)."""
    if tuple(size) == (gray.shape[1], gray.shape[0]):
        return gray
    if pyramid == "area":
        return area_resize(gray, *size)
    return cv2.resize(gray, tuple(size), interpolation=cv2.INTER_LINEAR_EXACT)


def fill(g: TaskGraph, plan: Plan, gray: np.ndarray) -> None:
    """Write a frame's scaled images (``pyramid_level``, the plan's pyramid) into the graph; by area only
    the frame itself: the SPEs make the other scales (``_area_tasks``)."""
    for si, (sc, reg, stride) in enumerate(zip(plan.scales, plan.levels, plan.strides)):
        if si and plan.pyramid == "area":
            break
        sw, sh = sc.size
        img = pyramid_level(gray, sc.size, plan.pyramid)
        data = np.zeros((sh + 1, stride), np.uint8)
        data[:sh, :sw] = img
        g.set_data(reg, data)


def charge(plan: Plan, units: dict) -> None:
    """Set each tile's cascade step to the feature evaluations measured for it."""
    if not plan.charges:
        by_plan: dict = {}
        for key, (p, idx) in plan.steps.items():
            _, idxs, keys = by_plan.setdefault(id(p), (p, [], []))
            idxs.append(idx)
            keys.append(key)
        plan.charges = list(by_plan.values())
    for p, idxs, keys in plan.charges:
        p.set_units_many(idxs, [max(1, units[k]) for k in keys])


_GRAPHS: dict = {}


def _shape(c: Cascade) -> tuple:
    """What a cascade changed in place changes (training appends a stage to the cascade it mines with):
    its feature count and its stages' thresholds and sizes. Packing it to compare would cost up to 0.1 s a
    frame (OpenCV's face cascade); this is O(stages)."""
    return (len(c.features), tuple((s.threshold, len(s.weak)) for s in c.stages))


def cached_graph(m: Machine, cascades: list[Cascade], wh, **scan):
    """The detection graph for this machine, detectors, frame size and scan, built once and reused: a
    frame only refills its scaled images and recharges the cascade steps. A cascade changed since its graph
    was built (a stage added) gets a new graph: the packed cascade is in the graph's arena."""
    scan = {"pyramid": "linear", **scan}
    key = (id(m), tuple((id(c), _shape(c)) for c in cascades), tuple(wh), tuple(sorted(scan.items())))
    hit = _GRAPHS.get(key)
    if hit is None or hit[0] is not m or any(a is not b for a, b in zip(hit[1], cascades)):
        if len(_GRAPHS) > 16:
            _GRAPHS.clear()
        hit = (m, list(cascades), build_graph(m, cascades, None, wh, **scan))
        _GRAPHS[key] = hit
    return hit[2]


def timed_graph(m: Machine, cascades: list[Cascade], wh, units: dict, **scan):
    """The detection graph on ``m`` charged with measured ``units`` (from a run on any machine whose local
    store is the same size: the tiles depend on it, not on the SPE count)."""
    g, plan, _ = cached_graph(m, cascades, wh, **scan)
    charge(plan, units)
    return g


def _cum_features(cascade: Cascade) -> np.ndarray:
    per_stage = np.array([sum(len(w.features) for w in s.weak) for s in cascade.stages], np.int64)
    return np.concatenate([[0], np.cumsum(per_stage)])


def feature_evals(cascade: Cascade, passed: np.ndarray) -> int:
    """Feature evaluations of windows that passed ``passed`` stages each (a window evaluates the stages it
    passed and the one that rejected it)."""
    evaluated = np.minimum(passed.astype(np.int64) + 1, len(cascade.stages))
    return int(_cum_features(cascade)[evaluated].sum())


def group_evals(cascade: Cascade, passed: np.ndarray, tw: int) -> int:
    """The kernel's work unit: feature evaluations of groups of four horizontally adjacent windows (one
    vector), a group evaluating each stage while any of its windows is alive."""
    rows = passed.reshape(-1, tw).astype(np.int64)
    pad = -tw % 4
    if pad:
        rows = np.concatenate([rows, np.full((len(rows), pad), -1, np.int64)], axis=1)
    best = rows.reshape(len(rows), -1, 4).max(axis=2)
    evaluated = np.minimum(best + 1, len(cascade.stages))
    return int(_cum_features(cascade)[evaluated].sum())


@dataclass
class Detections:
    boxes: dict            # detector name -> [(x, y, w, h)] after grouping
    raw: dict              # detector name -> [(x, y, w, h)] every window passing
    hits: dict             # detector name -> [(scale index, x, y)] the same, in scaled-image positions
    windows: int
    feature_evaluations: int
    graph: object          # the graph, charged with this run's work (shared: valid until the next detect())
    plan: Plan
    units: dict            # (detector, tile) -> group feature evaluations, to time the same work elsewhere
    scores: dict           # detector name -> each box's score at its operating point (``group``)
    variant: str = "spu"   # the build of kernels/haar.cl that ran (cellsim/runtime/ocl.py VARIANTS)
    margins: dict = field(default_factory=dict)   # detector name -> each raw window's summed stage margins


@dataclass
class _Windows:
    """One detector's windows in a plan, in the order of its tiles' results: where each window's byte is in
    the results, its tile, its position in the scaled and in the original image, and its four-lane group."""
    at: np.ndarray          # byte offsets into the results region
    scale: np.ndarray
    sx: np.ndarray          # scaled-image position
    sy: np.ndarray
    box: np.ndarray         # (n, 4) the window in original pixels (OpenCV's rounding)
    lanes: np.ndarray       # (4, groups) indices into the windows, n for a lane past a tile's last column
    tile_groups: np.ndarray  # each tile's first group (the groups are in tile order)
    cum: np.ndarray         # feature evaluations of a window that evaluated k stages, k = 0..stages
    mat: np.ndarray         # each window's summed margins: float32 index into the results


def _windows(plan: Plan, d: int) -> _Windows:
    at, scale, sx, sy, box, lanes, gtile, mat = [], [], [], [], [], [], [], []
    n = ng = 0
    for t, tl in enumerate(plan.tiles[d]):
        sc = plan.scales[tl.scale]
        k = np.arange(tl.tw * tl.th)
        x = tl.x0 + (k % tl.tw) * sc.step
        y = tl.y0 + (k // tl.tw) * sc.step
        at.append(plan.out_off[(d, t)] + k)
        mat.append((plan.out_off[(d, t)] + _stage_bytes(k.size)) // 4 + k)
        scale.append(np.full(k.size, tl.scale))
        sx.append(x)
        sy.append(y)
        box.append(np.stack([np.rint(x * sc.factor), np.rint(y * sc.factor),
                             np.full(k.size, sc.window[0]), np.full(k.size, sc.window[1])], 1).astype(np.int64))
        gw = -(-tl.tw // 4) * 4
        col = np.arange(gw)
        idx = np.where(col[None, :] < tl.tw, n + np.arange(tl.th)[:, None] * tl.tw + col[None, :], -1)
        lanes.append(idx.reshape(-1, 4))
        gtile.append(ng)
        ng += idx.size // 4
        n += k.size
    lanes_a = np.ascontiguousarray(np.concatenate(lanes).T)
    lanes_a[lanes_a < 0] = n
    return _Windows(np.concatenate(at), np.concatenate(scale), np.concatenate(sx),
                    np.concatenate(sy), np.concatenate(box), lanes_a, np.array(gtile, np.intp),
                    _cum_features(plan.cascades[d]), np.concatenate(mat))


def detect(m: Machine, cascades: list[Cascade], gray: np.ndarray, *, scale_factor=1.1, min_neighbors=3,
           min_size=None, max_size=None, max_scales=None, device=None, variant: str = "host",
           pyramid: str = "linear") -> Detections:
    """Run the detectors for real (PoCL) and return the grouped detections and the timed graph.
    ``min_neighbors``: the operating point (an int: OpenCV's minNeighbors; a ``Point``), one for all
    detectors or a dict by detector name. ``variant``: the build of ``kernels/haar.cl`` to run, ``"host"``
    (the same results, by a route faster on a CPU: see the kernel's header) or ``"spu"``, the program the
    machine models count. ``pyramid``: how the scales are made (``build_graph``; "linear" gives OpenCV's
    detections exactly)."""
    from cellsim.runtime import run_functional
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise CellsimError(f"detect: expected a 2-D uint8 grey image, got {gray.dtype} {gray.shape}")
    wh = (gray.shape[1], gray.shape[0])
    scan = dict(scale_factor=scale_factor, min_size=min_size, max_size=max_size, max_scales=max_scales,
                pyramid=pyramid)
    g, plan, res = cached_graph(m, cascades, wh, **scan)
    fill(g, plan, gray)
    out = run_functional(g, device, variant=variant).read(res)
    fl = out.view(np.float32)
    if not plan.windows:
        plan.windows = [_windows(plan, d) for d in range(len(cascades))]
    boxes, raw, units, hits, scores, margins = {}, {}, {}, {}, {}, {}
    windows = evals = 0
    for d, c in enumerate(cascades):
        w = plan.windows[d]
        n = len(c.stages)
        passed = out[w.at]
        # a window evaluates the stages it passed and the one that rejected it
        evals += int(np.bincount(passed, minlength=n + 1) @ w.cum[np.minimum(np.arange(n + 1) + 1, n)])
        windows += passed.size
        # the kernel's work unit: a group of four lanes evaluates each stage while any lane is alive
        ext = np.append(passed.astype(np.int16), np.int16(-1))
        best = np.maximum(np.maximum(ext[w.lanes[0]], ext[w.lanes[1]]), np.maximum(ext[w.lanes[2]], ext[w.lanes[3]]))
        per_tile = np.add.reduceat(w.cum[np.minimum(best + 1, n)], w.tile_groups)
        units.update(zip(((d, t) for t in range(len(per_tile))), per_tile.tolist()))
        k = np.nonzero(passed == n)[0]
        found = [tuple(b) for b in w.box[k].tolist()]
        raw[c.name] = found
        margins[c.name] = fl[w.mat[k]].tolist()
        hits[c.name] = list(zip(w.scale[k].tolist(), w.sx[k].tolist(), w.sy[k].tolist()))
        pt = min_neighbors.get(c.name, MIN_NEIGHBORS) if isinstance(min_neighbors, dict) else min_neighbors
        boxes[c.name], scores[c.name] = group(found, margins[c.name], pt)
    charge(plan, units)
    return Detections(boxes, raw, hits, windows, evals, g, plan, units, scores, variant, margins)


# ---------------------------------------------------------------------- OpenCV's grouping
def group_rectangles(rects, min_neighbors: int, eps: float = 0.2, with_counts: bool = False):
    """cv::groupRectangles: classes of similar rectangles (transitive), averaged; classes with more than
    ``min_neighbors`` members kept, except those inside a bigger, better-supported one. ``with_counts``:
    also each kept rectangle's member count (OpenCV's weights)."""
    if min_neighbors <= 0 or not rects:
        return (list(rects), [1] * len(rects)) if with_counts else list(rects)
    out, counts = select_groups(*rect_classes(rects, eps), min_neighbors, eps)
    return (out, counts) if with_counts else out


def group(rects, margins, point) -> tuple[list, list]:
    """A detector's windows grouped at its operating point (``config.Point``, or an int minNeighbors):
    (boxes, each box's score). By count, OpenCV's ``groupRectangles`` and the member counts; by margin,
    the same classes of similar rectangles scored by their windows' summed margins (``select_scored``)."""
    pt = as_point(point)
    if pt.by == "count":        # (at minNeighbors 0 no classes: every window is a box, as OpenCV's)
        return group_rectangles(rects, int(pt.at), with_counts=True)
    return select_at(*rect_classes(rects, weights=margins), rects, pt)


def select_at(avg: list, cnt: list, score: list, rects, point) -> tuple[list, list]:
    """``rect_classes``' classes (``avg``, ``cnt``, summed margins ``score``) of the windows ``rects``
    selected at ``point``: (boxes, scores). By count, ``groupRectangles``' answer (at minNeighbors 0 every
    window, a count of 1 each); by margin, ``select_scored``'s."""
    pt = as_point(point)
    if pt.by == "margin":
        return select_scored(avg, score, pt.at)
    if pt.at <= 0:
        return list(rects), [1] * len(rects)
    return select_groups(avg, cnt, int(pt.at))


def rect_classes(rects, eps: float = 0.2, weights=None) -> tuple:
    """groupRectangles' first half: the classes of similar rectangles (OpenCV's SimilarRects: every edge
    within eps times the mean of the smaller sides; the transitive closure), numbered in order of their
    first member, as (averaged rectangles, member counts), and with ``weights`` (one a rectangle) each
    class's summed weights third. It does not depend on the operating point, so an ROC computes it once a
    frame."""
    n = len(rects)
    if not n:
        return ([], [], []) if weights is not None else ([], [])
    r = np.asarray(rects, np.int64)
    x, y, w, h = r[:, 0], r[:, 1], r[:, 2], r[:, 3]
    delta = eps * (np.minimum(w[:, None], w[None, :]) + np.minimum(h[:, None], h[None, :])) * 0.5
    sim = ((np.abs(x[:, None] - x[None, :]) <= delta) & (np.abs(y[:, None] - y[None, :]) <= delta) &
           (np.abs((x + w)[:, None] - (x + w)[None, :]) <= delta) & (np.abs((y + h)[:, None] - (y + h)[None, :]) <= delta))
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for i, j in zip(*np.nonzero(np.triu(sim, 1))):
        ri, rj = root(int(i)), root(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    labels = {}
    cls = np.array([labels.setdefault(root(i), len(labels)) for i in range(n)])
    k = len(labels)
    sums = np.zeros((k, 4))
    np.add.at(sums, cls, r)
    cnt = np.bincount(cls, minlength=k)
    avg = [tuple(int(np.rint(v / cnt[c])) for v in sums[c]) for c in range(k)]
    if weights is None:
        return avg, [int(c) for c in cnt]
    wsum = np.bincount(cls, weights=np.asarray(weights, np.float64), minlength=k)
    return avg, [int(c) for c in cnt], [float(v) for v in wsum]


def _inside(r1, r2, eps: float) -> bool:
    """groupRectangles' containment test: r1 within r2 grown by eps times r2's size."""
    dx, dy = int(np.rint(r2[2] * eps)), int(np.rint(r2[3] * eps))
    return (r1[0] >= r2[0] - dx and r1[1] >= r2[1] - dy and r1[0] + r1[2] <= r2[0] + r2[2] + dx and
            r1[1] + r1[3] <= r2[1] + r2[3] + dy)


def select_scored(avg: list, score: list, at: float, eps: float = 0.2) -> tuple[list, list]:
    """The classes whose score is above ``at`` and that are not inside a class of higher score (OpenCV's
    containment test, its margin of eps times the bigger box); (rectangles, scores)."""
    keep = [i for i in range(len(avg)) if score[i] > at]
    out, scores = [], []
    for i in keep:
        if not any(j != i and score[j] > score[i] and _inside(avg[i], avg[j], eps) for j in keep):
            out.append(avg[i])
            scores.append(score[i])
    return out, scores


def select_groups(avg: list, cnt: list, min_neighbors: int, eps: float = 0.2) -> tuple[list, list]:
    """groupRectangles' second half: the classes with more than ``min_neighbors`` members that are not
    inside a bigger, better-supported class; (rectangles, counts)."""
    out, counts = [], []
    k = len(avg)
    for i in range(k):
        r1, n1 = avg[i], cnt[i]
        if n1 <= min_neighbors:
            continue
        inside = False
        for j in range(k):
            n2 = cnt[j]
            if j == i or n2 <= min_neighbors:
                continue
            if _inside(r1, avg[j], eps) and (n2 > max(3, n1) or n1 < 3):
                inside = True
                break
        if not inside:
            out.append(r1)
            counts.append(int(n1))
    return out, counts


def support(score: float, point) -> float:
    """A grouped box's support: its score over its detector's operating point (``config.Point``, or an int
    minNeighbors; a count over at least 1, a summed margin over the point's if that is above 0), so that
    detectors run at different points compare on one scale."""
    pt = as_point(point)
    if pt.by == "count":
        return score / max(1, int(pt.at))
    return score / pt.at if pt.at > 0 else score


def dropped(boxes: dict, counts: dict, min_neighbors: dict, among, thr: float = ARBITRATION_IOU) -> set:
    """``arbitrate``'s answer as the (detector, box index) pairs it drops (``counts``: the boxes' scores,
    ``min_neighbors``: the detectors' points)."""
    allb = [(n, i, b, support(c, min_neighbors.get(n, MIN_NEIGHBORS)))
            for n in among for i, (b, c) in enumerate(zip(boxes.get(n, []), counts.get(n, [])))]
    drop = set()
    for k, (n, i, b, s) in enumerate(allb):
        for j, (n2, _, b2, s2) in enumerate(allb):
            if n2 != n and (s2 > s or (s2 == s and j < k)) and iou(b, b2) >= thr:
                drop.add((n, i))
                break
    return drop


def arbitrate(boxes: dict, counts: dict, min_neighbors: dict, among,
              thr: float = ARBITRATION_IOU) -> tuple[dict, dict]:
    """Between the detectors ``among`` (the hand shapes, which fire on each other's hands): a box is dropped
    where another of them has a box overlapping it (IoU >= ``thr``) with more ``support``; on a tie the
    earlier detector's box (in ``among``'s order) stays. The other detectors' boxes are untouched.
    Returns (boxes, counts) by detector, in the same order."""
    drop = dropped(boxes, counts, min_neighbors, among, thr)
    out_b = {n: [b for i, b in enumerate(bs) if (n, i) not in drop] for n, bs in boxes.items()}
    out_c = {n: [c for i, c in enumerate(cs) if (n, i) not in drop] for n, cs in counts.items()}
    return out_b, out_c


def iou(a, b) -> float:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    inter = max(0, x1 - x0) * max(0, y1 - y0)
    return inter / float(a[2] * a[3] + b[2] * b[3] - inter) if inter else 0.0


def agreement(mine, theirs, thr: float = 0.5) -> float:
    """Matched detections over all (both sides' count, a match counted once per side) at IoU >= thr."""
    if not mine and not theirs:
        return 1.0
    used = set()
    matched = 0
    for a in mine:
        best = max(((iou(a, b), j) for j, b in enumerate(theirs) if j not in used), default=(0.0, -1))
        if best[0] >= thr:
            used.add(best[1])
            matched += 1
    return 2 * matched / (len(mine) + len(theirs))


# ---------------------------------------------------------------------- cost harness inputs (cellsim calibrate)
COST_COLS = 56          # integral: a 56-pixel-wide tile, units / 56 rows
COST_WIN = 8            # cascade: 8 x 8 windows of 24 x 24, step 1 (16 groups of 4), all through N stumps


def _cost_tile(rows: int, cols: int) -> np.ndarray:
    from skimage import data
    g = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(g[100:100 + rows, 150:150 + cols])


def integral_cost_layout(n: int):
    ch = n // COST_COLS
    rw = -(-COST_COLS // 16) * 16
    src = _tile_in_bytes(rw, ch)
    return src + _work_bytes(COST_COLS, ch, 1), 0, src, src, 0


def integral_cost_input(n: int):
    ch = n // COST_COLS
    rw = -(-COST_COLS // 16) * 16
    px = np.zeros((ch, rw), np.uint8)
    px[:, :COST_COLS] = _cost_tile(ch, COST_COLS)
    desc = np.array([0, COST_COLS, ch, rw, 1, 1, 1, 0], np.int32)
    body = np.concatenate([desc.view(np.uint8), px.ravel()])
    return np.concatenate([body, np.zeros(_work_bytes(COST_COLS, ch, 1), np.uint8)]), bytes(16)


def _cost_cascade(k: int) -> Cascade:
    """The first ``k`` stumps of OpenCV's frontal-face cascade as one stage that never rejects."""
    from .cascade import Stage, Weak, load_cascade
    c = load_cascade("haarcascade_frontalface_default")
    weak = [w for s in c.stages for w in s.weak][:k]
    used = sorted({f for w in weak for f in w.features})
    remap = {f: i for i, f in enumerate(used)}
    return Cascade("cost", c.window, [c.features[f] for f in used],
                   [Stage(-1e30, [Weak([remap[f] for f in w.features], w.thresholds, w.table) for w in weak])])


def cascade_cost_layout(n: int):
    k = n // (COST_WIN * COST_WIN // 4)
    cw = COST_WIN - 1 + 24
    work = _work_bytes(cw, cw, 1)
    cas = _cost_cascade(k).pack().nbytes
    return work + cas + _out_bytes(COST_WIN * COST_WIN), 0, work + cas, work, work


def cascade_cost_input(n: int):
    k = n // (COST_WIN * COST_WIN // 4)
    cw = COST_WIN - 1 + 24
    img = _cost_tile(cw, cw).astype(np.uint64)
    S = integral_stride(cw, 1)
    planes = []
    for v in (img, img * img):
        P = np.zeros((cw + 1) * S + 8, np.uint32)
        P[:(cw + 1) * S].reshape(cw + 1, S)[1:, 1:cw + 1] = v.cumsum(0).cumsum(1)
        planes.append(P)
    desc = np.array([0, cw, cw, 32, COST_WIN, COST_WIN, 1, 0], np.int32)
    cas = _cost_cascade(k).pack()
    ls = np.concatenate([desc.view(np.uint8), planes[0].view(np.uint8), planes[1].view(np.uint8),
                         cas.view(np.uint8), np.zeros(_out_bytes(COST_WIN * COST_WIN), np.uint8)])
    return ls, bytes(16)
