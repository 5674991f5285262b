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

TPL, WIN = 8, 20
POS = WIN - TPL + 1          # 13 positions a side: 169 per point
OUT = 176                    # uints per point's scores (169, padded to 16 bytes)
BATCH = 16


def _row_span(x: int) -> tuple[int, int, int]:
    a = x // 16 * 16
    rw = -(-(x + WIN) // 16) * 16 - a
    return a, rw, x - a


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
    for s in range(spes):
        lo, hi = s * per, min(n, (s + 1) * per)
        if lo >= hi:
            break
        # batches of points with the same row span (one compute per batch needs one layout)
        order = sorted(range(lo, hi), key=lambda i: _row_span(xs[i])[1:])
        batches, cur = [], []
        for i in order:
            if cur and (_row_span(xs[i])[1:] != _row_span(xs[cur[0]])[1:] or len(cur) == BATCH):
                batches.append(cur)
                cur = []
            cur.append(i)
        if cur:
            batches.append(cur)
        p = g.plan(f"{name}{s}")
        rec_max = TPL * TPL + WIN * 48
        ins = [p.ls.alloc(f"in{k}", BATCH * rec_max) for k in range(2)]
        lists = [p.ls.alloc(f"list{k}", esz * BATCH * (1 + WIN), align=8) for k in range(2)]
        outs = [p.ls.alloc(f"out{k}", 4 * OUT * BATCH) for k in range(2)]

        def fetch(b):
            els = []
            for i in batches[b]:
                a, rw, _ = _row_span(xs[i])
                els.append((tp, i * TPL * TPL, TPL * TPL))
                els += [(fr, (ys[i] + r) * W + a, rw) for r in range(WIN)]
            p.getl(ins[b % 2], lists[b % 2], els, 1 + b % 2)

        def step(b):
            k, pts = b % 2, batches[b]
            _, rw, ox = _row_span(xs[pts[0]])
            rec = TPL * TPL + WIN * rw
            p.compute(fn, ins[k], outs[k], rec * len(pts), dst_size=4 * OUT * len(pts), units=len(pts),
                      arg=rw | ox << 8, name="sqdiff" if fn == 0 else "sqdiff scalar")
            for j, i in enumerate(pts):          # scores back to each point's slot
                p.put(outs[k], scores, 4 * OUT, 3 + k, buf_off=4 * OUT * j, dst_off=4 * OUT * i)
        p.double_buffered(len(batches), fetch, step)
        p.wait_all()
        g.spe_task(f"{name}{s}", "match", p, reads=[fr, tp], writes=[scores.slice(4 * OUT * lo, 4 * OUT * (hi - lo))])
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
