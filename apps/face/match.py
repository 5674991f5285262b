"""Point tracking's template matching on the SPEs (``kernels/match.cl``): each point's 8 x 8 template
against the 169 positions of its 20 x 20 search window, sums of squared differences (``TM_SQDIFF``).

Points are spread over the SPEs in equal shares; a task gets its points' records (a 16-byte header with
the window's offset in its rows, then the 64-byte template, from a template region) and search windows
(20 rows gathered from the frame by one DMA list per point, each row the aligned 48 bytes that hold the
window's 20) into its local store, double-buffered in batches of consecutive points, and puts 169 scores
per point.

Every point's record has the same layout wherever its window lies, so the plans depend only on the
number of points and the frame's size: they are built and checked once (``_shape``), and each frame's
graph takes copies of them re-addressed to its windows (``DmaPlan.readdressed``, the new addresses
checked as any list's are, the regions by the graph).
"""
from __future__ import annotations

import numpy as np

from cellsim.errors import CellsimError
from cellsim.graph import TaskGraph
from cellsim.machine import Machine
from cellsim.plan import Computes, Gather, Scatter, item_numbers, pipelines

TPL, WIN = 8, 20
POS = WIN - TPL + 1          # 13 positions a side: 169 per point
OUT = 176                    # uints per point's scores (169, padded to 16 bytes)
BATCH = 16
HDR = 16                     # a point's record: its header (int ox), then the template
REC = HDR + TPL * TPL
RW = 48                      # bytes of each window row fetched: the 20 from any offset within a quadword
PAD = RW - 16                # the frame region's bytes past the frame (a last row's fetch may reach them)


def records(templates: np.ndarray, ox: np.ndarray) -> np.ndarray:
    """[N, REC] uint8: each point's header (``ox``, its window's first byte in the rows fetched, as an int)
    and its template."""
    n = len(templates)
    rec = np.zeros((n, REC), np.uint8)
    rec[:, :4] = np.asarray(ox, np.int32).reshape(n, 1).view(np.uint8)
    rec[:, HDR:] = np.asarray(templates, np.uint8).reshape(n, TPL * TPL)
    return rec


_SHAPES: list = []           # the last few shapes built: (machine, key, shape)


def _shape(m: Machine, n: int, W: int, H: int, fn: int, name: str) -> dict:
    """The matcher's plans for ``n`` points on a W x H frame, built and checked once (``pipelines``), at
    stand-in windows; kept unrun (a graph's run or timing caches on the plans it holds, so each frame
    takes copies, ``DmaPlan.readdressed``). With the regions' addresses and each task's points."""
    for mm, key, shape in _SHAPES:
        if mm is m and key == (n, W, H, fn, name):
            return shape
    g = TaskGraph(m, name)
    fr = g.region("frame", nbytes=W * H + PAD)
    tp = g.region("templates", nbytes=REC * n)
    scores = g.region("scores", nbytes=4 * OUT * n)
    spes = m.spe.count
    per = -(-n // spes)
    esz = m.mfc.list_element_bytes
    rec_max = REC + WIN * RW
    nm = "sqdiff" if fn == 0 else "sqdiff scalar"
    plans, bufs, lists, outs, spans = [], [], [], [], []
    for s in range(spes):
        lo, hi = s * per, min(n, (s + 1) * per)
        if lo >= hi:
            break
        spans.append((lo, hi))
        p = g.plan(f"{name}{s}")
        bufs.append(tuple(p.ls.alloc(f"in{k}", BATCH * rec_max) for k in range(2)))
        lists.append(tuple(p.ls.alloc(f"list{k}", esz * BATCH * (1 + WIN), align=8) for k in range(2)))
        outs.append(tuple(p.ls.alloc(f"out{k}", 4 * OUT * BATCH) for k in range(2)))
        plans.append(p)
    pt = np.arange(n)
    first = np.array([lo for lo, _ in spans])
    counts = np.array([-(-(hi - lo) // BATCH) for lo, hi in spans])
    share = pt // per
    item = (np.cumsum(counts) - counts)[share] + (pt - first[share]) // BATCH      # each point's batch
    nb = int(counts.sum())
    slot = (pt - first[share]) % BATCH
    offs = np.empty((n, 1 + WIN), np.int64)         # per point: its record, then its window's 20 rows
    offs[:, 0] = REC * pt
    offs[:, 1:] = np.arange(WIN) * W                # (stand-in windows at the frame's corner)
    sizes = np.full((n, 1 + WIN), RW, np.int64)
    sizes[:, 0] = REC
    which = np.ones((n, 1 + WIN), np.int64)
    which[:, 0] = 0
    gather = Gather((tp, fr), np.repeat(item, 1 + WIN), which.ravel(), offs.ravel(), sizes.ravel())
    local = item_numbers(counts)
    scatter = Scatter(scores, outs, item, local[item] % 2, 4 * OUT * slot, 4 * OUT * pt, np.full(n, 4 * OUT, np.int64))
    per_batch = np.bincount(item, minlength=nb)
    computes = Computes(nb, tuple((*i_, *o_) for i_, o_ in zip(bufs, outs)), np.arange(nb), fn, local % 2,
                        2 + local % 2, (REC + WIN * RW) * per_batch, dst_size=4 * OUT * per_batch, units=per_batch,
                        arg=RW, names=(nm,))
    pipelines(plans, counts, bufs, lists, gather, computes, scatter)
    for p in plans:
        p.wait_all()
    shape = {"plans": plans, "spans": spans, "eas": (fr.ea, tp.ea, scores.ea)}
    _SHAPES.append((m, (n, W, H, fn, name), shape))
    del _SHAPES[:-4]
    return shape


def match_graph(m: Machine, frame: np.ndarray, templates: np.ndarray, corners: np.ndarray, name: str = "match",
                fn: int = 0):
    """The matching graph: ``templates`` [N, 8, 8] uint8, ``corners`` [N, 2] (x, y) of each search window's
    top-left in ``frame`` (uint8, H x W, W a multiple of 16). ``fn`` 1 runs the scalar kernel (the SIMD
    baseline). Returns (graph, scores region)."""
    H, W = frame.shape
    if W % 16:
        raise CellsimError(f"match: frame width {W} must be a multiple of 16 (DMA rows)")
    n = len(templates)
    if not n:
        raise CellsimError("match: no points to match")
    if templates.shape[1:] != (TPL, TPL) or corners.shape != (n, 2):
        raise CellsimError(f"match: templates {templates.shape} and corners {corners.shape}: expected [N, 8, 8] "
                           "and [N, 2]")
    xs, ys = corners[:, 0].astype(int), corners[:, 1].astype(int)
    bad = np.nonzero((xs < 0) | (ys < 0) | (xs + WIN > W) | (ys + WIN > H))[0]
    if len(bad):
        raise CellsimError(f"match: search window of point {int(bad[0])} at {tuple(corners[bad[0]])} leaves the "
                           f"{W}x{H} frame")
    shape = _shape(m, n, W, H, fn, name)
    a = xs // 16 * 16                          # each window row's aligned 48 bytes, from a
    g = TaskGraph(m, name)
    fr = g.region("frame", np.concatenate([np.ascontiguousarray(frame, np.uint8).reshape(-1),
                                           np.zeros(PAD, np.uint8)]))
    tp = g.region("templates", records(templates, xs - a))
    scores = g.region("scores", nbytes=4 * OUT * n)
    if (fr.ea, tp.ea, scores.ea) != shape["eas"]:
        raise AssertionError("match: the regions moved from where the plans were built")
    ea = np.empty((n, 1 + WIN), np.int64)
    ea[:, 0] = tp.ea + REC * np.arange(n)
    ea[:, 1:] = fr.ea + (ys[:, None] + np.arange(WIN)) * W + a[:, None]
    g.spe_tasks([dict(name=f"{name}{s}", kernel="match", plan=p.readdressed(ea[lo:hi].ravel()), reads=[fr, tp],
                      writes=[scores.slice(4 * OUT * lo, 4 * OUT * (hi - lo))])
                 for s, (p, (lo, hi)) in enumerate(zip(shape["plans"], shape["spans"]))])
    return g, scores


def match(m: Machine, frame, templates, corners, device=None, fn: int = 0, variant: str = "spu") -> np.ndarray:
    """[N, 13, 13] float32 TM_SQDIFF scores, run on the SPEs (PoCL); ``variant`` the kernel's build."""
    from cellsim.runtime import run_functional
    g, sc = match_graph(m, frame, templates, corners, fn=fn)
    out = run_functional(g, device, variant=variant).read(sc, np.uint32).reshape(len(templates), OUT)[:, :POS * POS]
    return out.reshape(-1, POS, POS).astype(np.float32)


# ---------------------------------------------------------------------- cost harness input
def cost_layout(k: int):
    rec = REC + WIN * RW
    return rec * k + 4 * OUT * k, 0, rec * k, rec * k, RW


def cost_input(k: int):
    from skimage import data
    import cv2
    g = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY)
    rng = np.random.default_rng(7)
    ox = 5
    recs = []
    for _ in range(k):
        y, x = int(rng.integers(0, 400)), int(rng.integers(0, 25)) * 16
        win = g[y:y + WIN, x:x + RW]
        t = g[y + 6:y + 6 + TPL, x + ox + 6:x + ox + 6 + TPL]
        recs.append(np.concatenate([records(t[None], [ox])[0], win.ravel()]))
    return np.concatenate(recs + [np.zeros(4 * OUT * k, np.uint8)]), bytes(16)
