"""Point tracking's template matching on the SPEs (``kernels/match.cl``): each point's 8 x 8 template
against the 169 positions of its 20 x 20 search window, sums of squared differences (``TM_SQDIFF``).

Points are spread over the SPEs in equal shares; a task gets its points' templates (64 bytes each, from a
template region) and search windows (20 rows gathered from the frame by one DMA list per point, each
row the aligned 32 or 48 bytes around the window) into its local store, double-buffered in batches of
points with the same in-row offset, and puts 169 scores per point.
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


def match_graph(m: Machine, frame: np.ndarray, templates: np.ndarray, corners: np.ndarray, name: str = "match",
                fn: int = 0):
    """The matching graph: ``templates`` [N, 8, 8] uint8, ``corners`` [N, 2] (x, y) of each search window's
    top-left in ``frame`` (uint8, H x W, W a multiple of 16). ``fn`` 1 runs the scalar kernel (the SIMD
    baseline). Returns (graph, scores region)."""
    H, W = frame.shape
    if W % 16:
        raise CellsimError(f"match: frame width {W} must be a multiple of 16 (DMA rows)")
    n = len(templates)
    if templates.shape[1:] != (TPL, TPL) or corners.shape != (n, 2):
        raise CellsimError(f"match: templates {templates.shape} and corners {corners.shape}: expected [N, 8, 8] "
                           "and [N, 2]")
    xs, ys = corners[:, 0].astype(int), corners[:, 1].astype(int)
    bad = np.nonzero((xs < 0) | (ys < 0) | (xs + WIN > W) | (ys + WIN > H))[0]
    if len(bad):
        raise CellsimError(f"match: search window of point {int(bad[0])} at {tuple(corners[bad[0]])} leaves the "
                           f"{W}x{H} frame")
    g = TaskGraph(m, name)
    fr = g.region("frame", np.ascontiguousarray(frame))
    tp = g.region("templates", np.ascontiguousarray(templates, np.uint8))
    scores = g.region("scores", nbytes=4 * OUT * n)
    spes = m.spe.count
    per = -(-n // spes)
    esz = m.mfc.list_element_bytes
    a = xs // 16 * 16                          # each window row's aligned span: from a, rw bytes
    rw = -(-(xs + WIN) // 16) * 16 - a
    ox = xs - a
    # batches of points with the same row span (one compute per batch needs one layout), for every SPE's
    # share at once: the points sorted by (share, rw, ox), stably, each run of equal spans in a share cut
    # into batches of at most BATCH
    share = np.arange(n) // per
    order_all = np.lexsort((ox, rw, share))
    key = (share[order_all] * 64 + rw[order_all]) * 64 + ox[order_all]
    run = np.r_[0, np.cumsum(key[1:] != key[:-1])]
    place = np.arange(n) - np.searchsorted(run, run)                   # within its run
    head = np.r_[True, (run[1:] != run[:-1]) | (place[1:] % BATCH == 0)]
    ends = np.searchsorted(share[order_all], np.arange(spes + 1))      # each share's points in the order
    rec_max = TPL * TPL + WIN * 48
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
    k = int(ends[len(plans)])                  # the points of the tasks made, in batch order
    order = order_all[:k]
    item = np.cumsum(head[:k]) - 1             # each point's batch, numbered over every task's
    nb = int(item[-1]) + 1
    slot = place[:k] % BATCH                   # the point's place in its batch
    # per point, in batch order: its template, then its window's 20 rows
    offs = np.empty((k, 1 + WIN), np.int64)
    offs[:, 0] = order * (TPL * TPL)
    offs[:, 1:] = (ys[order, None] + np.arange(WIN)) * W + a[order, None]
    sizes = np.empty((k, 1 + WIN), np.int64)
    sizes[:, 0] = TPL * TPL
    sizes[:, 1:] = rw[order, None]
    which = np.ones((k, 1 + WIN), np.int64)
    which[:, 0] = 0
    gather = Gather((tp, fr), np.repeat(item, 1 + WIN), which.ravel(), offs.ravel(), sizes.ravel())
    # each batch's number in its task, which picks its buffers
    heads = np.r_[0, np.nonzero(np.diff(item))[0] + 1]
    task_first = item[ends[:len(plans)]]       # each task's first batch
    counts = np.diff(np.r_[task_first, nb])
    local = item_numbers(counts)
    # each point's scores back to its slot
    scatter = Scatter(scores, outs, item, local[item] % 2, 4 * OUT * slot, 4 * OUT * order,
                      np.full(k, 4 * OUT, np.int64))
    per_batch = np.diff(np.r_[heads, k])
    first = order[heads]
    b = np.arange(nb)
    computes = Computes(nb, tuple((*i_, *o_) for i_, o_ in zip(bufs, outs)), b, fn, local % 2, 2 + local % 2,
                        (TPL * TPL + WIN * rw[first]) * per_batch, dst_size=4 * OUT * per_batch, units=per_batch,
                        arg=rw[first] | ox[first] << 8, names=(nm,))
    pipelines(plans, counts, bufs, lists, gather, computes, scatter)
    for p in plans:
        p.wait_all()
    g.spe_tasks([dict(name=f"{name}{s}", kernel="match", plan=p, reads=[fr, tp],
                      writes=[scores.slice(4 * OUT * lo, 4 * OUT * (hi - lo))])
                 for s, (p, (lo, hi)) in enumerate(zip(plans, spans))])
    return g, scores


def match(m: Machine, frame, templates, corners, device=None, fn: int = 0, variant: str = "spu") -> np.ndarray:
    """[N, 13, 13] float32 TM_SQDIFF scores, run on the SPEs (PoCL); ``variant`` the kernel's build."""
    from cellsim.runtime import run_functional
    g, sc = match_graph(m, frame, templates, corners, fn=fn)
    out = run_functional(g, device, variant=variant).read(sc, np.uint32).reshape(len(templates), OUT)[:, :POS * POS]
    return out.reshape(-1, POS, POS).astype(np.float32)


# ---------------------------------------------------------------------- cost harness input
def cost_layout(k: int):
    rw = 32
    rec = TPL * TPL + WIN * rw
    return rec * k + 4 * OUT * k, 0, rec * k, rec * k, rw | 5 << 8


def cost_input(k: int):
    from skimage import data
    import cv2
    g = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY)
    rng = np.random.default_rng(7)
    rw, ox = 32, 5
    recs = []
    for _ in range(k):
        y, x = int(rng.integers(0, 400)), int(rng.integers(0, 25)) * 16
        win = g[y:y + WIN, x:x + rw]
        t = g[y + 6:y + 6 + TPL, x + ox + 6:x + ox + 6 + TPL]
        recs.append(np.concatenate([t.ravel(), win.ravel()]))
    return np.concatenate(recs + [np.zeros(4 * OUT * k, np.uint8)]), bytes(16)
