"""Head pose and expression by Gauss-Newton on the SPEs (``kernels/pose.cl``).

The unknowns are a rotation increment w (3), the translation t (3) and the expression weights e (3: jaw,
blink, smile). A point i of the model, X_i = X0_i + sum_k e_k B_ki, is seen at y_i = R X_i + t and
projected to p_i = (f y_x / y_z + cx, f y_y / y_z + cy); its residual is r_i = obs_i - p_i. Its Jacobian
(2 x 9) is D_i [ -[R X_i]x  I  R B_0i  R B_1i  R B_2i ] with D_i = d p / d y. Each SPE task takes a share
of the points and accumulates its part of the Huber-weighted normal equations (J^T W J, upper triangle, and
J^T W r) and the weighted cost; the PPE adds the parts, solves the 9 x 9 system (Levenberg-Marquardt
damping, a ridge on the expression weights), applies R <- exp([w]x) R, t <- t + dt, e <- clip(e + de, 0,
1), and iterates.

Records (64 bytes a point, 16 floats): X0 (3), B0 (3), B1 (3), B2 (3), obs (2), pad (2). The header (96
bytes, 24 floats): R (9, row-major), t (3), e (3), f, cx, cy, Huber threshold, pad. A part (256 bytes,
64 floats): A upper triangle (45), b (9), cost, weight sum, pad.
"""
from __future__ import annotations

import numpy as np

from cellsim.errors import CellsimError
from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine

from .render import MIN_GAP, Camera, gap_bytes, seeding_bytes, surface_bytes

HEADER = 24
REC = 16
PART = 64
USED = 56                    # of a part's floats: A (45), b (9), cost, weight sum
NPAR = 9
HUBER_PX = 2.0
# The PPE's part (kernels/host.cl): per iteration, the parts summed, the damped 9 x 9 solve and the update
# (fn 11); per round, each point's residual to pick the inliers (fn 12); per re-seeded point its Shi-Tomasi
# score (fn 13), and each new template cut from the frame (a copy, kernels/stream.cl fn 0).
IU = np.triu_indices(NPAR)
IL = IU[::-1]
DIAG = np.diag_indices(NPAR)
RIDGE = np.r_[np.zeros(6), np.ones(3)]   # the ridge's share of each unknown's diagonal


def records(model, idx: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """[N, 16] float32 point records."""
    R = np.zeros((len(idx), REC), np.float32)
    R[:, 0:3] = model.vertices[idx]
    for k, name in enumerate(("jaw", "blink", "smile")):
        R[:, 3 + 3 * k:6 + 3 * k] = model.blend[name][idx]
    R[:, 12:14] = obs
    return R


def header(Rm: np.ndarray, t: np.ndarray, e: np.ndarray, cam: Camera, huber: float = HUBER_PX) -> np.ndarray:
    h = np.zeros(HEADER, np.float32)
    h[0:9] = Rm.ravel()
    h[9:12] = t
    h[12:15] = e
    h[15:19] = (cam.focal, cam.width / 2, cam.height / 2, huber)
    return h


def normals_reference(h: np.ndarray, recs: np.ndarray) -> np.ndarray:
    """One part (its 56 used floats) for these records, in numpy (float64: the kernel agrees to float32
    rounding)."""
    R = h[0:9].astype(np.float64).reshape(3, 3)
    t, e = h[9:12].astype(np.float64), h[12:15].astype(np.float64)
    f, cx, cy, k = (float(v) for v in h[15:19])
    X0 = recs[:, 0:3].astype(np.float64)
    B = [recs[:, 3 + 3 * j:6 + 3 * j].astype(np.float64) for j in range(3)]
    X = X0 + e[0] * B[0] + e[1] * B[1] + e[2] * B[2]
    Y = X @ R.T
    Z = Y + t
    iz = 1 / Z[:, 2]
    p = np.stack([f * Z[:, 0] * iz + cx, f * Z[:, 1] * iz + cy], 1)
    r = recs[:, 12:14].astype(np.float64) - p
    n = len(recs)
    D = np.zeros((n, 2, 3))
    D[:, 0, 0] = f * iz
    D[:, 0, 2] = -f * Z[:, 0] * iz * iz
    D[:, 1, 1] = f * iz
    D[:, 1, 2] = -f * Z[:, 1] * iz * iz
    G = np.zeros((n, 3, NPAR))
    G[:, 0, 1], G[:, 0, 2] = Y[:, 2], -Y[:, 1]        # -[Y]x
    G[:, 1, 0], G[:, 1, 2] = -Y[:, 2], Y[:, 0]
    G[:, 2, 0], G[:, 2, 1] = Y[:, 1], -Y[:, 0]
    G[:, :, 3:6] = np.eye(3)
    for j in range(3):
        G[:, :, 6 + j] = B[j] @ R.T
    J = D @ G                                          # [n, 2, 9]
    rn = np.linalg.norm(r, axis=1)
    w = np.where(rn <= k, 1.0, k / np.maximum(rn, 1e-12))
    A = np.einsum("n,nai,naj->ij", w, J, J)
    b = np.einsum("n,nai,na->i", w, J, r)
    out = np.zeros(USED)
    out[:45] = A[IU]
    out[45:54] = b
    out[54] = (w * rn * rn).sum()
    out[55] = w.sum()
    return out


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def solve_step(parts: np.ndarray, Rm, t, e, lam: float = 1e-3):
    """Sum the parts, solve the damped 9 x 9 system (Levenberg-Marquardt on the diagonal, a ridge on the
    expression weights), apply the update: (R, t, e, cost before the step). The system is filled from
    the upper triangle both ways and damped on its diagonal alone, which gives the same floats as adding
    the full matrices (a + 0 off the diagonal) in a third of the time: this runs four times a frame."""
    tot = parts.sum(axis=0)
    A = np.empty((NPAR, NPAR))
    A[IU] = tot[:45]
    A[IL] = tot[:45]
    dg = A[DIAG]
    ridge = 1e-3 * (dg[6] + dg[7] + dg[8]) / 3
    A[DIAG] = dg + lam * dg + RIDGE * ridge + 1e-12
    d = np.linalg.solve(A, tot[45:54])
    return _rodrigues(d[0:3]) @ Rm, t + d[3:6], np.clip(e + d[6:9], 0, 1), float(tot[54])


SLOTS = 16                   # partial-sum slots in a task's output (work-items), then reduced


def _iteration(g: TaskGraph, name: str, hr, rr, n: int) -> tuple:
    """One iteration's SPE tasks: the points split over the SPEs, each task's share of the normal
    equations put to its slice of a parts region, then the PPE's solve (reads the parts, writes the
    header). Returns (parts region, shares)."""
    m = g.machine
    per = -(-n // m.spe.count)
    shares = [(a, min(n, a + per)) for a in range(0, n, per)]
    parts = g.region(f"{name} parts", nbytes=4 * PART * len(shares))
    specs = []
    for s, (lo, hi) in enumerate(shares):
        p = g.plan(f"{name}.{s}")
        k = hi - lo
        buf = p.ls.alloc("in", 4 * HEADER + 4 * REC * k)
        out = p.ls.alloc("part", 4 * PART * SLOTS)
        p.get(buf, hr, 4 * HEADER, 1)
        p.get_span(buf, rr, 4 * REC * k, 1, buf_off=4 * HEADER, src_off=4 * REC * lo)
        p.wait(1)
        p.compute(0, buf, out, 4 * HEADER + 4 * REC * k, dst_size=4 * PART * SLOTS, units=k, arg=SLOTS,
                  name="normals")
        p.put(out, parts, 4 * PART, 2, dst_off=4 * PART * s)
        p.wait_all()
        specs.append(dict(name=f"{name}.{s}", kernel="pose", plan=p, reads=[hr, rr],
                          writes=[parts.slice(4 * PART * s, 4 * PART)]))
    g.spe_tasks(specs)
    g.ppe_step(f"{name} solve", None, reads=[parts, hr], writes=[hr],
               calls=[HostCall("host", 11, len(shares), 4 * PART * len(shares) + 4 * HEADER + 104)])
    return parts, shares


def pose_graph(m: Machine, h: np.ndarray, recs: np.ndarray, name: str = "pose"):
    """One iteration as a graph of its own, to run for real. Returns (graph, header, points, parts, shares)."""
    n = len(recs)
    if n < 6:
        raise CellsimError(f"pose: {n} points; at least 6 are needed for 9 unknowns")
    g = TaskGraph(m, name)
    hr = g.region("pose header", h)
    rr = g.region("pose points", np.ascontiguousarray(recs, np.float32).reshape(-1))
    parts, shares = _iteration(g, name, hr, rr, n)
    return g, hr, rr, parts, len(shares)


class SpePose:
    """``parts_fn`` for ``track.fit``: each call runs one iteration's SPE tasks for real (PoCL). A graph's
    plans depend only on how many points it takes, so one graph is kept per point count (the last
    ``KEEP`` counts used) and refilled with each call's header and points."""

    KEEP = 64

    def __init__(self, m: Machine, device=None, variant: str = "spu"):
        from collections import OrderedDict
        self.m, self.device, self._key = m, device, None
        self._graphs: OrderedDict = OrderedDict()
        self.variant = variant

    def __call__(self, h: np.ndarray, recs: np.ndarray) -> np.ndarray:
        from cellsim.runtime import run_functional
        n = len(recs)
        got = self._graphs.get(n)
        if got is None:
            got = self._graphs[n] = pose_graph(self.m, h, recs)
            if len(self._graphs) > self.KEEP:
                self._graphs.popitem(last=False)
        else:
            self._graphs.move_to_end(n)
        g, hr, rr, parts, ns = got
        if self._key is not recs:           # the same records for a round's iterations: set once
            g.set_data(rr, np.ascontiguousarray(recs, np.float32).reshape(-1))
            self._key = recs
        g.set_data(hr, h)
        raw = run_functional(g, self.device, variant=self.variant).read(parts, np.float32).reshape(ns, PART)
        return raw[:, :USED].astype(np.float64)            # the pad floats are never written


def timing_graph(m: Machine, counts: list[int], iters: int, reseeded: int, templates: int, name: str = "pose",
                 visibility: tuple | None = None, width: int = 640, height: int = 480, scored: int | None = None,
                 gap: tuple | None = None, seeding: tuple | None = None):
    """The pose phase as the models time it: each round's point records gathered (``host.cl`` fn 25), its
    ``iters`` iterations (SPE normals, then the PPE's solve) and its residual pass over every matched
    point with their median (fns 12 and 21), chained through the header, then the PPE's visibility (the
    vertices facing the camera, fn 17, the vertices projected, fn 14, and the z-buffer read at the points'
    and candidates' pixels, fn 16: ``visibility`` = (vertices, triangles, distinct pixels, in a ``width``
    x ``height`` frame)) and its re-seeding: the kept points taken out of the candidates (fn 22), the gap
    test (fn 20, ``gap`` = (kept points, candidates, grid cells) as ``render.gap_size`` gives them), the
    Shi-Tomasi scores of the ``scored`` candidates (``reseeded`` when not given) and their order (fn 23),
    the keep test's median (fn 21), the greedy placement (fn 24) and the templates cut; ``seeding`` =
    ``FrameResult.seeding`` (kept points, facing candidates, mesh vertices, candidates the placement
    examined, points fitted). First, each of the ``templates`` points' best match and its sub-pixel peak
    (fn 18) from the matcher's scores; the visibility's vertices take the expression's blend shapes first
    (fn 19)."""
    from .match import OUT, TPL
    g = TaskGraph(m, name)
    hr = g.region("pose header", nbytes=4 * HEADER)
    recs = [g.region(f"pose points {r}", nbytes=4 * REC * n) for r, n in enumerate(counts)]

    def gather(r):                              # round r's records, from the model's table
        return [HostCall("host", 25, counts[r], seeding_bytes(25, counts[r]))] if r < len(counts) else []

    if templates:
        sc = g.region("match scores", nbytes=4 * OUT * templates)
        g.ppe_step(f"{name} peaks", None, reads=[sc], writes=[hr, *recs[:1]],
                   calls=[HostCall("host", 18, templates, (4 * OUT + 16) * templates), *gather(0)])
    elif counts:
        g.ppe_step(f"{name} records 0", None, reads=[hr], writes=recs[:1], calls=gather(0))
    for r, n in enumerate(counts):
        for it in range(iters):
            _iteration(g, f"{name}{r}.{it}", hr, recs[r], n)
        every = counts[0]                       # the residuals of every matched point (round 0's records)
        g.ppe_step(f"{name} residuals {r}", None, reads=[hr, recs[0]], writes=[hr, *recs[r + 1:r + 2]],
                   calls=[HostCall("host", 12, every, 4 * HEADER + 4 * REC * every + 5 * every),
                          HostCall("host", 21, every, seeding_bytes(21, every)), *gather(r + 1)])
    seen = []
    if visibility is not None:
        nv, nt, npx = visibility
        vr = g.region("visibility", nbytes=max(16, 20 * npx))
        g.ppe_step(f"{name} visibility", None, reads=[hr], writes=[vr],
                   calls=[HostCall("host", 19, nv, 64 * nv),
                          HostCall("host", 17, nt, 36 * nv + 16 * nt),
                          HostCall("host", 14, nv, 64 + 32 * nv),
                          HostCall("host", 16, nt, sum(surface_bytes(nv, nt, npx, width, height)))])
        seen = [vr]
    tpl = g.region("templates", nbytes=max(16, TPL * TPL * templates))
    calls = []
    kept, cands, nv, examined, fitted = seeding if seeding is not None else (0,) * 5
    if cands:
        calls.append(HostCall("host", 22, cands, seeding_bytes(22, cands, kept=kept, vertices=nv)))
    if gap is not None and gap[1]:
        calls.append(HostCall("host", 20, gap[1], sum(gap_bytes(*gap))))
    scores = reseeded if scored is None else scored
    if scores:
        calls.append(HostCall("host", 13, scores, 104 * scores))
        if seeding is not None:
            calls.append(HostCall("host", 23, scores, seeding_bytes(23, scores)))
    if fitted:
        calls.append(HostCall("host", 21, fitted, seeding_bytes(21, fitted)))
    if examined:
        calls.append(HostCall("host", 24, examined, seeding_bytes(24, examined, width=width, height=height,
                                                                     gap=MIN_GAP)))
    calls.append(HostCall("stream", 0, TPL * TPL * templates, 2 * TPL * TPL * templates))
    g.ppe_step(f"{name} re-seed", None, reads=[hr, *seen], writes=[tpl], calls=calls)
    return g


# ------------------------------------------------------------------------------- cost harness
def cost_layout(k: int):
    size = 4 * HEADER + 4 * REC * k
    return size + 4 * PART, 0, size, size, 1


def cost_input(k: int):
    from .clip import builtin_clip
    from .model import load_model
    from .render import project, rotation, to_camera
    m = load_model("round")
    _, truth, cam = builtin_clip(n=12, progress=False)
    rng = np.random.default_rng(4)
    idx = rng.choice(len(m.vertices), k, replace=False)
    obs = project(to_camera(m.vertices[idx], truth.R[10], truth.t[10]), cam) + rng.normal(0, 1.5, (k, 2))
    h = header(rotation(*truth.angles[9]), truth.t[9], truth.expr[9], cam)
    data = np.concatenate([h, records(m, idx, obs).ravel(), np.zeros(PART, np.float32)]).astype(np.float32)
    return data.view(np.uint8), bytes(16)
