"""The host steps of ``kernels/host.cl`` from Python: run one on PoCL, its numpy reference, its counting input.

A host step is what the PPE (a K8 core on the PC) does between SPE phases. ``run(fn, src, ...)`` executes the
function on the OpenCL device through the kernel's ``host_cost`` entry (one work-item: one PPE thread), so
the code that is counted by Oclgrind is the code that runs. ``CASES[fn](n)`` builds a real input of ``n``
units (the registry's counting input and layout); the ``ref_*`` functions are the numpy references the tests
hold each function to.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

NAMES = {0: "erode3", 1: "dilate3", 2: "resample", 3: "chamfer", 4: "maxfilter", 5: "align", 6: "pack",
         7: "select", 8: "leaves", 9: "resize8", 10: "prep", 11: "solve", 12: "residuals", 13: "tensor",
         14: "project", 15: "bin", 16: "surface", 17: "normals", 18: "peak", 19: "blend", 20: "gap",
         21: "median", 22: "exclude", 23: "rank", 24: "place", 25: "gather", 26: "hairplace", 27: "cover",
         28: "hairtiles", 29: "areax", 30: "areay"}
UNITS = {0: "pixel", 1: "pixel", 2: "output pixel", 3: "pixel", 4: "pixel", 5: "fine output pixel",
         6: "pixel", 7: "node or member", 8: "sample", 9: "output pixel", 10: "pixel", 11: "part",
         12: "point", 13: "point", 14: "vertex", 15: "triangle", 16: "triangle", 17: "triangle", 18: "point",
         19: "vertex", 20: "candidate", 21: "value", 22: "candidate", 23: "candidate", 24: "candidate examined",
         25: "point", 26: "pose", 27: "block", 28: "tile tested", 29: "input pixel", 30: "row share"}
SIZES = {0: (1024, 4096, 2048), 1: (1024, 4096, 2048), 2: (1024, 4096, 2048), 3: (1024, 4096, 2048),
         4: (1024, 4096, 2048), 5: (1024, 4096, 2304), 6: (1024, 4096, 2304), 7: (256, 1024, 512),
         8: (1024, 3072, 2048), 9: (1024, 4096, 2048), 10: (1024, 4096, 2048), 11: (2, 8, 4),
         12: (16, 64, 32), 13: (4, 16, 8), 14: (64, 256, 128), 15: (48, 160, 96), 16: (48, 160, 96), 17: (64, 256, 128),
         18: (8, 32, 16), 19: (64, 256, 128), 20: (128, 512, 256), 21: (128, 512, 256), 22: (256, 1024, 512),
         23: (256, 1024, 512), 24: (64, 256, 128), 25: (32, 128, 64), 26: (4, 16, 8), 27: (100, 1600, 400),
         28: (64, 224, 132), 29: (1024, 4096, 2048), 30: (1024, 4096, 2048)}
# the binning's work per triangle depends on which triangles (culled or not, how many tiles each meets,
# twice: counted, then entered): its linear fit is checked to 8%
# and the surface's per triangle on whether it faces the camera and how many wanted pixels its box holds;
# the gap test's per candidate on how many kept points the cells around it hold; the placement's per
# candidate on how many points it has added around it; the cover's per block on whether it holds hair, and
# its rows' work grows with the side, not the blocks
TOLERANCE = {15: 0.08, 16: 0.05, 20: 0.05, 24: 0.05, 27: 0.05}
MAXW = 1088
CHAMFER = (0.955, 1.3693)


def _u8(a) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint8).reshape(-1)


def _pad16(n: int) -> int:
    return -(-n // 16) * 16


def params(*words) -> bytes:
    """Ints and floats as 32-bit words (what the kernel's ``P`` and ``PF`` read), padded to 64 bytes."""
    out = b"".join(np.int32(w).tobytes() if isinstance(w, (int, np.integer)) else np.float32(w).tobytes()
                   for w in words)
    return out + bytes(max(0, 64 - len(out)))


def run(fn: int, src: np.ndarray, dst_size: int, *, arg: int = 0, prm: bytes = b"", nbytes: int | None = None,
        device=None) -> np.ndarray:
    """Run host function ``fn`` on ``src`` (bytes) on the OpenCL device; returns its ``dst_size`` output bytes."""
    from cellsim.runtime.ocl import get_device
    dev = device or get_device()
    cl = dev.cl
    src = _u8(src)
    off = _pad16(len(src))
    ls_bytes = _pad16(off + dst_size)
    if ls_bytes > dev.local_mem_bytes:
        from cellsim.errors import KernelError
        raise KernelError(f"host step {NAMES[fn]}: {ls_bytes} B of working data, more than this OpenCL device's "
                          f"{dev.local_mem_bytes} B of local memory ({dev.description})")
    data = np.zeros(ls_bytes, np.uint8)
    data[:len(src)] = src
    mf = cl.mem_flags
    inp = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=data)
    out = cl.Buffer(dev.ctx, mf.READ_WRITE, ls_bytes)
    pb = cl.Buffer(dev.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.frombuffer(prm or bytes(64), np.uint8))
    k = dev.kernel("host", "host_cost")
    k(dev.queue, (1,), (1,), inp, out, cl.LocalMemory(ls_bytes), np.int32(ls_bytes), np.int32(fn), np.int32(0),
      np.int32(off), np.int32(len(src) if nbytes is None else nbytes), np.int32(arg), pb, np.int32(1))
    res = np.empty(ls_bytes, np.uint8)
    cl.enqueue_copy(dev.queue, res, out)
    dev.queue.finish()
    return res[off:off + dst_size]


# ------------------------------------------------------------------------------------- references
def ref_minmax(img: np.ndarray, is_max: bool) -> np.ndarray:
    p = np.pad(img, 1, mode="edge")
    H, W = img.shape
    stack = np.stack([p[dy:dy + H, dx:dx + W] for dy in range(3) for dx in range(3)])
    return stack.max(0) if is_max else stack.min(0)


def ref_resample(mask: np.ndarray, dw: int, dh: int, inv: float) -> np.ndarray:
    """Bilinear at (x + 0.5) * inv - 0.5, clamped as OpenCV clamps, thresholded at 1/2 (float32 arithmetic)."""
    sh, sw = mask.shape
    f32 = np.float32

    def axis(n, size):
        f = (np.arange(n, dtype=f32) + f32(0.5)) * f32(inv) - f32(0.5)
        i0 = np.floor(f).astype(int)
        a = (f - i0).astype(f32)
        a[i0 < 0] = 0
        i0 = np.maximum(i0, 0)
        a[i0 >= size - 1] = 0
        i0 = np.minimum(i0, size - 1)
        return i0, np.minimum(i0 + 1, size - 1), a
    x0, x1, ax = axis(dw, sw)
    y0, y1, by = axis(dh, sh)
    m = mask.astype(f32)
    top = m[y0][:, x0] * (1 - ax) + m[y0][:, x1] * ax
    bot = m[y1][:, x0] * (1 - ax) + m[y1][:, x1] * ax
    return ((top * (1 - by)[:, None] + bot * by[:, None]) >= f32(0.5)).astype(np.uint8)


def ref_chamfer(mask: np.ndarray) -> np.ndarray:
    """The two-pass 3 x 3 chamfer distance (float64 loops), outside the image as background."""
    a, b = CHAMFER
    H, W = mask.shape
    d = np.where(np.pad(mask, 1) > 0, np.inf, 0.0)
    for y in range(1, H + 1):
        for x in range(1, W + 1):
            if d[y, x]:
                d[y, x] = min(d[y, x], d[y, x - 1] + a, d[y - 1, x] + a, d[y - 1, x - 1] + b, d[y - 1, x + 1] + b)
    for y in range(H, 0, -1):
        for x in range(W, 0, -1):
            if d[y, x]:
                d[y, x] = min(d[y, x], d[y, x + 1] + a, d[y + 1, x] + a, d[y + 1, x + 1] + b, d[y + 1, x - 1] + b)
    return d[1:-1, 1:-1]


def ref_maxfilter(img: np.ndarray, r: int) -> np.ndarray:
    c = r // 2
    p = np.pad(img, c, mode="constant", constant_values=-np.inf)
    H, W = img.shape
    rows = np.max([p[:, j:j + W] for j in range(r)], axis=0)
    return np.max([rows[i:i + H] for i in range(r)], axis=0)


def ref_pack(mask: np.ndarray, weight: np.ndarray) -> np.ndarray:
    from cellsim.apps.mocap.silhouette import pack, planes_bytes
    return planes_bytes(pack(mask, weight))


def ref_select(ll: np.ndarray, sizes: np.ndarray, lp: np.ndarray, thr: float):
    from cellsim.apps.mocap.filter import _segment_logsumexp
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    post = ll + _segment_logsumexp(lp.astype(np.float64), np.arange(len(lp)), starts)
    return post, post >= post.max() - thr


def ref_leaves(ll: np.ndarray, lp: np.ndarray, N: int, mass: float):
    """``TreeFilter.step``'s leaf selection: the best sample, and the n best carrying ``mass`` (at most N)."""
    post = ll.astype(np.float64) + lp
    post -= post.max()
    post -= np.log(np.exp(post).sum())
    order = np.argsort(-post, kind="stable")
    cum = np.cumsum(np.exp(post[order]))
    n = min(N, int(np.searchsorted(cum, mass)) + 1, len(order))
    w = post[order[:n]]
    return int(order[0]), order[:n], w - np.log(np.exp(w).sum())


def ref_prep(rgb: np.ndarray):
    import cv2
    from cellsim.apps.face.makeup import to_tiles
    rgba = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), to_tiles(rgba)


def ref_resid(h: np.ndarray, recs: np.ndarray):
    R = h[0:9].astype(np.float64).reshape(3, 3)
    X = recs[:, 0:3] + sum(h[12 + j] * recs[:, 3 + 3 * j:6 + 3 * j] for j in range(3))
    Z = X @ R.T + h[9:12]
    p = np.stack([h[15] * Z[:, 0] / Z[:, 2] + h[16], h[15] * Z[:, 1] / Z[:, 2] + h[17]], 1)
    rn = np.linalg.norm(recs[:, 12:14] - p, axis=1)
    return rn, rn <= h[18]


# ------------------------------------------------------------------------------------- real inputs
@lru_cache(maxsize=None)
def _horse() -> np.ndarray:
    """scikit-image's horse: a real binary silhouette (1 = the horse), 328 x 400."""
    from skimage import data
    return (~data.horse()).astype(np.uint8)


def horse_mask(W: int, H: int) -> np.ndarray:
    import cv2
    return (cv2.resize(_horse() * 255, (W, H), interpolation=cv2.INTER_AREA) >= 128).astype(np.uint8)


@lru_cache(maxsize=None)
def _gray() -> np.ndarray:
    from skimage import data
    return data.camera()


def _wh(n: int) -> tuple[int, int]:
    W = 32 if n <= 1024 else 64
    return W, n // W


def case(fn: int, n: int):
    """(src bytes, dst bytes, arg, params, nbytes) of ``n`` units of host function ``fn`` on real data."""
    rng = np.random.default_rng(11 + fn)
    if fn in (0, 1, 3):
        W, H = 64, n // 64        # one width: the per-row work scales with the rows
        m = horse_mask(W, H)
        return _u8(m), (4 if fn == 3 else 1) * n, W, b"", n
    if fn == 2:
        dw, dh = _wh(n)
        sw, sh = int(dw / 1.3) + 1, int(dh / 1.3) + 1
        return _u8(horse_mask(sw, sh)), n, 0, params(sw, sh, dw, dh, 1 / 1.3), sw * sh
    if fn == 4:
        W, H = 64, n // 64        # one width: a line's padding to whole windows is per line
        return _u8(np.float32(ref_chamfer_fast(horse_mask(W, H)))), 4 * n, 17, params(W), 4 * n
    if fn in (5, 6):
        S = int(round(np.sqrt(n / (16 if fn == 5 else 1))))
        if fn == 6:
            from cellsim.apps.mocap.silhouette import observed_features
            a = observed_features(horse_mask(4 * S, 4 * S), S, 0.25)
            return np.concatenate([a.mask.ravel(), a.weight.ravel()]), 5 * S * S // 8, 0, b"", 2 * S * S
        src, prm = align_input(horse_mask(5 * S, 5 * S), S)
        return src, 2 * S * S, 0, prm, len(src)
    if fn == 7:
        K = n // 16
        ll = (-rng.uniform(0.1, 0.5, K) * 60).astype(np.float32)
        sizes = np.full(K, 15, np.int32)
        lp = rng.normal(-30, 8, 15 * K).astype(np.float32)
        return np.concatenate([_u8(ll), _u8(sizes), _u8(lp)]), 5 * K, K, params(2.4), 8 * K + 60 * K
    if fn == 8:
        ll = np.repeat((-rng.uniform(0.1, 0.4, n // 16) * 60), 16).astype(np.float32)
        lp = rng.normal(-30, 4, n).astype(np.float32)
        return np.concatenate([_u8(ll), _u8(lp)]), 8 + 8 * 64, 0, params(64, 0.999), 8 * n
    if fn == 9:
        dw, dh = _wh(n)
        sw, sh = int(round(dw * 1.1)), int(round(dh * 1.1))
        g = np.ascontiguousarray(_gray()[100:100 + sh, 150:150 + sw])
        return _u8(g), n, 0, params(sw, sh, dw, dh, dw), sw * sh
    if fn == 10:
        from skimage import data
        W, H = _wh(n)
        rgb = np.ascontiguousarray(data.astronaut()[40:40 + H, 180:180 + W])
        return _u8(rgb), 5 * n, W, b"", 3 * n
    if fn in (11, 12):
        from cellsim.apps.face.pose import PART, cost_input, normals_reference
        k = 8 * n if fn == 11 else n
        data = cost_input(k)[0].view(np.float32)
        h, recs = data[:24], data[24:24 + 16 * k].reshape(k, 16)
        if fn == 12:
            return _u8(np.concatenate([h, recs.ravel()])), 5 * n, 0, b"", 96 + 64 * n
        parts = np.zeros((n, PART), np.float32)
        for i in range(n):
            parts[i, :56] = normals_reference(h, recs[i::n])
        return np.concatenate([_u8(parts), _u8(h)]), 4 * 26, n, params(1e-3), 256 * n + 96
    if fn == 13:
        g = _gray()
        pts = np.stack([rng.integers(20, 490, n), rng.integers(20, 490, n)], 1)
        return tensor_input(g, pts), 4 * n, 0, b"", 100 * n
    if fn in (14, 15, 16, 17):
        src, prm, dst = face_input(fn, n)
        return src, dst, n, prm, len(src)
    if fn in (18, 19, 20):
        src, prm, dst, arg = track_input(fn, n)
        return src, dst, arg, prm, len(src)
    if fn in (21, 22, 23, 24, 25):
        src, prm, dst, arg = seeding_input(fn, n)
        return src, dst, arg, prm, len(src)
    if fn in (26, 27, 28):
        src, prm, dst, arg = hair_case(fn, n)
        return src, dst, arg, prm, len(src)
    if fn in (29, 30):
        src, prm, dst = area_case(fn, n)
        return src, dst, 0, prm, len(src)
    raise KeyError(fn)


AREA_RATIO = 1.18       # the counted inputs' downscale (the gesture scan's first step: the largest scale)


def area_sums(img: np.ndarray, dw: int) -> np.ndarray:
    """fn 29's output: each row's exact integer shares of ``dw`` columns (apps/gesture/detect.py)."""
    from cellsim.apps.gesture.detect import _area_pass
    return _area_pass(img.astype(np.int64), dw).astype(np.uint32)


def area_case(fn: int, n: int):
    """(src, params, dst bytes) of ``n`` units of fn 29 (input pixels of a W x H crop of the camera
    photograph, to W / 1.18 columns) or fn 30 (row shares: the same crop's fn 29 output, to H / 1.18 rows)."""
    W, H = _wh(n)
    if fn == 29:
        g = np.ascontiguousarray(_gray()[100:100 + H, 150:150 + W])
        dw = int(round(W / AREA_RATIO))
        return _u8(g), params(W, H, dw, W), 4 * H * dw
    sw, dh = int(round(W * AREA_RATIO)), int(round(H / AREA_RATIO))     # H rows of W shares: n units
    g = np.ascontiguousarray(_gray()[100:100 + H, 150:150 + sw])
    return _u8(area_sums(g, W)), params(sw, H, W, dh, W, 0, 0, dh), _pad16(dh * W) + 8 * W


def peak_input(scores: np.ndarray):
    """PEAK's (src, params, dst bytes) for the matcher's scores, [n, 176] uint32 as it puts them."""
    s = np.ascontiguousarray(scores, np.uint32).reshape(-1, 176)
    return _u8(s), b"", 16 * len(s)


def blend_input(model, expr, idx: np.ndarray | None = None):
    """BLEND's (src, params, dst bytes) for the model's vertices ``idx`` (all when None) at the expression
    weights ``expr`` (jaw, blink, smile)."""
    sel = slice(None) if idx is None else idx
    rec = np.concatenate([model.vertices[sel]] + [model.blend[k][sel] for k in ("jaw", "blink", "smile")],
                         1).astype(np.float32)
    return _u8(rec), params(*(float(e) for e in expr)), 16 * len(rec)


def gap_input(kept: np.ndarray, cand: np.ndarray, gap: float):
    """GAP's (src, params, dst bytes) for the kept points and the candidates (pixels, [k, 2] and [n, 2])."""
    from cellsim.apps.face.render import gap_bytes, gap_size
    pts = np.concatenate([np.asarray(kept, np.float32).reshape(-1, 2), np.asarray(cand, np.float32).reshape(-1, 2)])
    return _u8(pts), params(len(kept), float(gap)), gap_bytes(*gap_size(kept, cand, gap))[1]


def gap(kept: np.ndarray, cand: np.ndarray, g: float, device=None) -> np.ndarray:
    """GAP run on the device (as the PPE): whether each candidate lies at least ``g`` from every kept
    point (pixels, [k, 2] and [n, 2]), bool [n], from the code the models count (a k-d tree's nearest
    distance gives the same answer, tests/test_host.py)."""
    if not len(cand):
        return np.zeros(0, bool)
    if not len(kept):
        return np.ones(len(cand), bool)
    src, prm, dst = gap_input(kept, cand, g)
    return run(20, src, dst, arg=len(cand), prm=prm, device=device)[:len(cand)].astype(bool)


def track_input(fn: int, n: int):
    """The tracker's PPE steps on the built-in clip's model at one of its poses: PEAK on the matcher's
    scores of ``n`` points (real windows and templates: frame 7 against frame 6), BLEND on ``n`` of the
    mesh's vertices at the pose's expression, GAP on ``n`` candidates against 480 kept points (the mesh's
    facing vertices projected, the kept ones as far apart as seeding leaves them). Returns (src, params,
    dst bytes, arg)."""
    m, R, t, cam = _face_pose()
    rng = np.random.default_rng(5)
    if fn == 19:
        idx = np.sort(rng.choice(len(m.vertices), n, replace=False))
        src, prm, dst = blend_input(m, (0.3, 0.1, 0.2), idx)
        return src, prm, dst, 0
    x, front = _seen()
    if fn == 18:
        import cv2
        from cellsim.apps.face.clip import builtin_clip
        from cellsim.apps.face.match import OUT, POS, TPL, WIN
        clip, _, _ = builtin_clip(n=8, progress=False)
        prev, cur = (cv2.cvtColor(clip[k], cv2.COLOR_RGB2GRAY) for k in (6, 7))
        pts = x[rng.choice(front, n, replace=False)].astype(int)
        s = np.zeros((n, OUT), np.uint32)
        for i, (px, py) in enumerate(pts):
            tpl = prev[py - TPL // 2:py + TPL // 2, px - TPL // 2:px + TPL // 2]
            win = cur[py - WIN // 2:py + WIN // 2, px - WIN // 2:px + WIN // 2]
            s[i, :POS * POS] = np.rint(cv2.matchTemplate(win, tpl, cv2.TM_SQDIFF)).astype(np.uint32).ravel()
        src, prm, dst = peak_input(s)
        return src, prm, dst, 0
    from cellsim.apps.face.render import MIN_GAP
    order = rng.permutation(front)
    kept, rest = [], []
    for v in order:                                # greedily MIN_GAP apart, as seeding leaves the points
        if len(kept) < 480 and all(np.hypot(*(x[v] - x[u])) >= MIN_GAP for u in kept[-60:]):
            kept.append(v)
        else:
            rest.append(v)
    cand = np.array(rest[:n])
    src, prm, dst = gap_input(x[kept], x[cand], MIN_GAP)
    return src, prm, dst, len(cand)


# ------------------------------------------------------- the tracker's bookkeeping: fns 21 to 25
def median_input(x: np.ndarray):
    """MEDIAN's (src, params, dst bytes) for the values ``x`` (as float32)."""
    return _u8(np.asarray(x, np.float32)), b"", 16 + 8 * len(x) + 4 * 256


def exclude_input(kept: np.ndarray, cand: np.ndarray, nv: int):
    """EXCLUDE's (src, params, dst bytes) for the kept vertices and the candidates (of a mesh of ``nv``)."""
    k, n, nv16 = len(kept), len(cand), _pad16(nv)
    src = np.concatenate([np.asarray(kept, np.int32), np.asarray(cand, np.int32)])
    return _u8(src), params(k, nv16), 16 + _pad16(4 * n) + nv16


def rank_input(scores: np.ndarray):
    """RANK's (src, params, dst bytes) for the candidates' scores (float32)."""
    return _u8(np.asarray(scores, np.float32)), b"", 16 * len(scores) + 4 * 256


def place_input(pts: np.ndarray, want: int, g: float, width: int, height: int):
    """PLACE's (src, params, dst bytes) for the candidates in order (pixels inside a ``width`` x ``height``
    frame, [n, 2]), at most ``want`` added ``g`` apart."""
    from cellsim.apps.face.render import place_bytes
    p = np.asarray(pts, np.float32).reshape(-1, 2)
    return _u8(p), params(int(want), float(g), int(width), int(height)), place_bytes(len(p), g, width, height)[1]


def gather_input(table: np.ndarray, idx: np.ndarray, obs: np.ndarray):
    """GATHER's (src, params, dst bytes): the model's table ([nv, 12] float32: rest position, the jaw,
    blink and smile offsets), the points' vertices and their observed positions."""
    src = np.concatenate([_u8(np.asarray(table, np.float32)), _u8(np.asarray(idx, np.int32)),
                          _u8(np.asarray(obs, np.float32).reshape(-1, 2))])
    return src, params(len(table)), 64 * len(idx)


def model_table(model) -> np.ndarray:
    """[nv, 12] float32: each vertex's rest position and its jaw, blink and smile offsets (GATHER's table)."""
    return np.concatenate([model.vertices] + [model.blend[k] for k in ("jaw", "blink", "smile")], 1).astype(np.float32)


def seeding_input(fn: int, n: int):
    """The counting inputs of fns 21 to 25 on the built-in clip's model at one of its poses (``_seen``):
    MEDIAN on the reprojection residuals of ``n`` of the pose harness's real points (``pose.cost_input``),
    EXCLUDE on ``n`` facing vertices against 480 kept ones (the whole mesh's marks), RANK on the Shi-Tomasi
    scores of ``n`` facing vertices' patches in the clip's first frame, PLACE on ``n`` of them best first
    (all may be added: every candidate examined), GATHER on ``n`` points (the table holding only their
    rows: Oclgrind's 32 KB). Returns (src, params, dst bytes, arg)."""
    m, R, t, cam = _face_pose()
    x, front = _seen()
    rng = np.random.default_rng(21)
    if fn == 21:
        from cellsim.apps.face.pose import cost_input as pose_input
        data = pose_input(n)[0].view(np.float32)
        rn, _ = ref_resid(data[:24].astype(np.float64), data[24:24 + 16 * n].reshape(n, 16).astype(np.float64))
        src, prm, dst = median_input(rn)
        return src, prm, dst, 0
    if fn == 22:
        order = rng.permutation(front)
        pool = np.resize(order, n + 480)
        src, prm, dst = exclude_input(pool[:480], np.sort(pool[480:480 + n]), len(m.vertices))
        return src, prm, dst, n
    if fn in (23, 24):
        import cv2
        from cellsim.apps.face.clip import builtin_clip
        clip, _, _ = builtin_clip(n=1, progress=False)
        gray = cv2.cvtColor(clip[0], cv2.COLOR_RGB2GRAY)
        pick = np.sort(rng.choice(front, n, replace=len(front) < n))
        ev = cv2.cornerMinEigenVal(gray, 8, 3)            # the tracker's texture score (track.texture_score)
        xi, yi = (np.clip(x[pick, j].astype(int), 0, gray.shape[1 - j] - 1) for j in (0, 1))
        sc = ev[yi, xi]
        if fn == 23:
            src, prm, dst = rank_input(sc)
            return src, prm, dst, 0
        from cellsim.apps.face.render import MIN_GAP
        src, prm, dst = place_input(x[pick[np.argsort(-sc, kind="stable")]], n, MIN_GAP, cam.width, cam.height)
        return src, prm, dst, 0
    idx = rng.choice(front, n, replace=False)
    rows, local = np.unique(idx, return_inverse=True)
    obs = x[idx] + rng.normal(0, 1.5, (n, 2))
    src, prm, dst = gather_input(model_table(m)[rows], local, obs)
    return src, prm, dst, n


# ---------------------------------------------------------------- the hair's PPE step: fns 26 to 28
def hairplace_input(poses, cam):
    """HAIRPLACE's (src, params, dst bytes) for the poses [(R, t)] in the camera ``cam``."""
    from cellsim.apps.face.hair import CY, HPX, HS, MIP_LEVELS, MIP_MAX, PITCHES, YAWS
    head = np.zeros(32)
    head[:8] = (cam.focal, cam.width, cam.height, HPX, HS, CY, MIP_MAX, MIP_LEVELS)
    head[8:21], head[21:26] = YAWS, PITCHES
    rows = [np.concatenate([np.asarray(R, float).ravel(), np.asarray(t, float)]) for R, t in poses]
    return _u8(np.concatenate([head, *rows])), b"", 112 * len(poses)


def cover_input(maps: np.ndarray):
    """COVER's (src, params, dst bytes) for the four views' cover maps at one level ([4, n, n] bool)."""
    n = maps.shape[-1]
    return _u8(np.ascontiguousarray(maps, np.uint8)), b"", 16 + 4 * (n + 1) ** 2


def hairtiles_input(A: np.ndarray, cover_out: np.ndarray, cam, ft: int, S: int, tested: int):
    """HAIRTILES' (src, params, dst bytes): the level's map ``A`` (2 x 3), COVER's output bytes, for
    ``tested`` tiles tested (``hair_tiles``' third figure)."""
    from cellsim.apps.face.hair import COVER_BLOCK
    src = np.concatenate([_u8(np.asarray(A, np.float64).ravel()), _u8(cover_out)])
    return src, params(cam.width, cam.height, ft, S, COVER_BLOCK), 16 + 32 * tested


def ref_cover(maps: np.ndarray) -> np.ndarray:
    """COVER's output bytes in numpy: the four maps' union's box and summed-area table."""
    u = np.asarray(maps).any(0)
    n = u.shape[-1]
    sat = np.zeros((n + 1, n + 1), np.int32)
    sat[1:, 1:] = u.astype(np.int32).cumsum(0).cumsum(1)
    ys, xs = np.nonzero(u)
    box = np.array([xs.min(), ys.min(), xs.max(), ys.max()] if len(xs) else [n, n, -1, -1], np.int32)
    return np.concatenate([_u8(box), _u8(sat)])


@lru_cache(maxsize=1)
def _hair_scene():
    """The built-in clip's poses and the bob style's cover blocks (every level), read-only."""
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.hair import MIP_LEVELS, cover_blocks, database, level
    _, truth, cam = builtin_clip(n=12, progress=False)
    db = database("bob", progress=False)
    return truth, cam, [cover_blocks(level(db, L)) for L in range(MIP_LEVELS)]


def hair_case(fn: int, n: int):
    """The real inputs of fns 26 to 28 for ``n`` units, as (src, params, dst bytes, arg): HAIRPLACE for
    ``n`` of the built-in clip's poses (moved about, to land on several views and levels), COVER for the
    four views around its sixth pose at the level whose cover is sqrt(n) blocks a side, HAIRTILES at the
    first of a row of that pose's depths and rolls whose footprint tests exactly ``n`` tiles."""
    from cellsim.apps.face.hair import COVER_BLOCK, HS, hair_place, hair_tiles, mip_level
    from cellsim.apps.face.makeup import FT
    from cellsim.apps.face.render import rotation
    truth, cam, covers = _hair_scene()
    rng = np.random.default_rng(26)
    if fn == 26:
        poses = [(rotation(*(truth.angles[k % 12] + rng.normal(0, 10, 3))),
                  truth.t[k % 12] * np.array([1, 1, rng.uniform(0.8, 4.0)])) for k in range(n)]
        src, prm, dst = hairplace_input(poses, cam)
        return src, prm, dst, n
    pl = hair_place(rotation(*truth.angles[6]), truth.t[6], cam)
    if fn == 27:
        side = int(round(np.sqrt(n)))
        L = [c.shape[-1] for c in covers].index(side)
        src, prm, dst = cover_input(np.stack([covers[L][pi, yi] for pi, yi in pl.views]))
        return src, prm, dst, side
    for z in np.arange(0.45, 3.0, 0.005):
        for roll in (0.0, 12.0, 25.0):
            a = truth.angles[6].copy()
            a[2] += roll
            pl = hair_place(rotation(*a), truth.t[6] * np.array([1, 1, z / truth.t[6][2]]), cam)
            L = mip_level(pl.A)
            maps = np.stack([covers[L][pi, yi] for pi, yi in pl.views])
            AL = pl.A / 2 ** L
            tested = hair_tiles(AL, cam, maps.any(0), FT, HS >> L)[2]
            if tested == n:                    # COVER's output, from numpy (nothing else may run here:
                src, prm, dst = hairtiles_input(AL, ref_cover(maps), cam, FT, HS >> L, tested)   # it is counted)
                return src, prm, dst, tested
    raise ValueError(f"hairtiles counting input: no pose tests exactly {n} tiles")


def ref_chamfer_fast(mask: np.ndarray) -> np.ndarray:
    import cv2
    return cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]


def align_input(fine: np.ndarray, S: int, k: int = 4):
    """The ALIGN function's input for a fine mask: the mask, its thickness (as ``observed_features`` makes
    it) and the centring shift."""
    import cv2
    ys, xs = np.nonzero(fine)
    dx, dy = k * S / 2 - (xs.mean() + 0.5), k * S / 2 - (ys.mean() + 0.5)
    dt = ref_chamfer_fast(fine)
    local = cv2.dilate(dt, np.ones((4 * k + 1, 4 * k + 1), np.uint8))
    tau = np.maximum(1.0, 2 * local).astype(np.float32)
    fh, fw = fine.shape
    src = np.zeros(_pad16(fw * fh) + 4 * fw * fh, np.uint8)
    src[:fw * fh] = _u8(fine)
    src[_pad16(fw * fh):] = _u8(tau)
    return src, params(fw, fh, S, k, float(dx), float(dy))


def tensor_input(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.concatenate([_u8(np.ascontiguousarray(gray[y - 5:y + 5, x - 5:x + 5])) for x, y in pts])


@lru_cache(maxsize=4)
def _face_pose():
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import rotation
    m = load_model("round")
    _, truth, cam = builtin_clip(n=12, progress=False)
    return m, rotation(*truth.angles[6]), truth.t[6], cam


@lru_cache(maxsize=1)
def _seen():
    """At ``_face_pose``: every vertex projected to the screen, and the vertices facing the camera
    (``render.facing``), ascending: where the tracker's counting inputs take their points."""
    from cellsim.apps.face.render import facing, project, to_camera
    m, R, t, cam = _face_pose()
    P = to_camera(m.vertices, R, t)
    x, front = project(P, cam), np.nonzero(facing(m, P))[0]
    x.flags.writeable = front.flags.writeable = False
    return x, front


def project_header(R, t, cam) -> np.ndarray:
    h = np.zeros(16, np.float32)
    h[:9], h[9:12] = np.asarray(R).ravel(), t
    h[12:15] = (cam.focal, cam.width / 2, cam.height / 2)
    return h


def face_input(fn: int, n: int):
    m, R, t, cam = _face_pose()
    rng = np.random.default_rng(3)
    if fn == 14:
        V = np.zeros((n, 4), np.float32)
        V[:, :3] = m.vertices[rng.choice(len(m.vertices), n, replace=False)]
        return np.concatenate([_u8(project_header(R, t, cam)), _u8(V)]), b"", 16 * n
    tri = rng.permutation(len(m.faces))[:n]       # nested: a larger count takes the smaller's triangles too
    used, faces = np.unique(m.faces[tri], return_inverse=True)   # only the vertices they use (Oclgrind's 32 KB)
    if fn == 16:
        # pixels as seed_candidates asks about them: facing vertices' (the kept points and the candidates)
        # and the four template corners of some, those in the chosen triangles' boxes; 460 vertices and
        # 200 corner sets put 3.5 wanted pixels in a triangle's box (7.1 box rows a triangle), as the
        # built-in clip's frames do (3.4 and 7.0: 1,699 distinct pixels over all 6,300 triangles)
        from cellsim.apps.face.render import support_probes, to_camera
        x, front = _seen()
        front = rng.permutation(front)[:460]
        q = np.concatenate([x[front].astype(np.int64), support_probes(x, front[:200])])
        q = q[(q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < cam.width) & (q[:, 1] < cam.height)]
        c = x[m.faces[tri]]                                  # [n, 3, 2]
        lo, hi = np.floor(c.min(1) - 0.5), np.ceil(c.max(1) - 0.5)
        inbox = ((q[:, None, 0] >= lo[None, :, 0]) & (q[:, None, 0] <= hi[None, :, 0])
                 & (q[:, None, 1] >= lo[None, :, 1]) & (q[:, None, 1] <= hi[None, :, 1])).any(1)
        return surface_input(to_camera(m.vertices[used], R, t), faces.reshape(-1, 3), cam, q[inbox, 0], q[inbox, 1])
    if fn == 17:
        # a patch of the mesh (breadth first through shared vertices from the cheek's triangle): about as
        # many vertices a triangle as the whole mesh has (0.51), where random triangles have 2.8
        from cellsim.apps.face.render import to_camera
        tri = _patch(m.faces, n, int(np.argmin(np.abs(m.vertices[m.faces[:, 0], 0] - 0.04)
                                               + np.abs(m.vertices[m.faces[:, 0], 1]))))
        used, faces = np.unique(m.faces[tri], return_inverse=True)
        return normals_input(to_camera(m.vertices[used], R, t), faces.reshape(-1, 3))
    return bin_input(m, faces.reshape(-1, 3), m.eye_faces[tri], R, t, cam, vertices=used)


def _patch(faces: np.ndarray, n: int, start: int) -> np.ndarray:
    """The first ``n`` triangles reached from ``start`` breadth first through shared vertices (nested: a
    larger count takes the smaller's triangles too)."""
    from collections import deque
    by_vertex: dict = {}
    for t, f in enumerate(faces.tolist()):
        for v in f:
            by_vertex.setdefault(v, []).append(t)
    order, seen, todo = [start], {start}, deque([start])
    while todo and len(order) < n:
        for v in faces[todo.popleft()].tolist():
            for u in by_vertex[v]:
                if u not in seen:
                    seen.add(u)
                    order.append(u)
                    todo.append(u)
    return np.array(order[:n])


def normals_input(P: np.ndarray, faces: np.ndarray):
    """NORMALS' (src, params, dst bytes) for camera-space vertices ``P`` and triangles ``faces``."""
    V = np.zeros((len(P), 4), np.float32)
    V[:, :3] = P
    tris = np.zeros((len(faces), 4), np.int32)
    tris[:, :3] = faces
    return np.concatenate([_u8(V), _u8(tris)]), params(len(P)), 20 * len(P)


def surface(P: np.ndarray, faces: np.ndarray, cam, px: np.ndarray, py: np.ndarray, device=None):
    """SURFACE run on the device (one work-item, as the PPE): ``render.surface_at``'s (tri [n] int32, bary
    [n, 3] float32) at the pixels (px, py), from the code the models count."""
    upix, q = np.unique(np.asarray(py, np.int64) * cam.width + np.asarray(px, np.int64), return_inverse=True)
    src, prm, dst = _surface_src(P, faces, cam, upix)
    out = run(16, src, dst, arg=len(faces), prm=prm, device=device)
    res = out[:16 * len(upix)].view(np.int32).reshape(-1, 4)
    return res[q, 0], res[q, 1:].view(np.float32)



def surface_input(P: np.ndarray, faces: np.ndarray, cam, px: np.ndarray, py: np.ndarray):
    """SURFACE's (src, params, dst bytes) for camera-space vertices ``P``, triangles ``faces`` and the pixels
    (px, py) (integers inside the frame; any order, repeats allowed)."""
    return _surface_src(P, faces, cam, np.unique(np.asarray(py, np.int64) * cam.width + np.asarray(px, np.int64)))


def _surface_src(P: np.ndarray, faces: np.ndarray, cam, pix: np.ndarray):
    """``surface_input`` from the pixels' distinct indices (y W + x, ascending): the vertices projected as
    ``render._setup`` projects them (float64, then float32)."""
    from cellsim.apps.face.render import project, surface_bytes
    f32 = np.float32
    V = np.empty((len(P), 4), f32)
    V[:, :2] = project(P, cam)
    V[:, 3] = P[:, 2]
    V[:, 2] = f32(1) / V[:, 3]
    tris = np.zeros((len(faces), 4), np.int32)
    tris[:, :3] = faces
    src = np.concatenate([_u8(V), _u8(tris), _u8(pix.astype(np.int32))])
    return src, params(cam.width, cam.height, len(P), len(pix)), surface_bytes(len(P), len(faces), len(pix),
                                                                               cam.width, cam.height)[1]


def projected(m, R, t, cam) -> np.ndarray:
    """[N, 4] float32 (sx, sy, 1/z, z) of the model's vertices, as PROJECT gives them (numpy)."""
    from cellsim.apps.face.render import project, to_camera
    P = to_camera(m.vertices, R, t).astype(np.float32)
    out = np.zeros((len(P), 4), np.float32)
    out[:, :2] = project(P, cam)
    out[:, 2] = np.float32(1) / P[:, 2]
    out[:, 3] = P[:, 2]
    return out


def bin_input(m, faces, eye, R, t, cam, TS: int = 32, vertices=None):
    """BIN's input: triangles (indices into ``vertices`` of the model, all when None) and those vertices
    projected, with their texture coordinates."""
    from cellsim.apps.face.render import bin_bytes, bin_entries
    tris = np.zeros((len(faces), 4), np.int32)
    tris[:, :3], tris[:, 3] = faces, eye
    sel = slice(None) if vertices is None else vertices
    V = projected(m, R, t, cam)[sel]
    src = np.concatenate([_u8(tris), _u8(V), _u8(m.uv.astype(np.float32)[sel])])
    return src, params(cam.width, cam.height, TS, len(V)), bin_bytes(len(V), len(faces), bin_entries(
        tris, V, cam.width, cam.height, TS), cam.width, cam.height, TS)[1]


@lru_cache(maxsize=None)
def _cached(fn: int, n: int):
    return case(fn, n)


def layout(fn: int, n: int):
    """The cost harness's (ls_bytes, src_off, dst_off, nbytes, arg) for ``n`` units."""
    src, dst, arg, _, nbytes = _cached(fn, n)
    off = _pad16(len(src))
    return off + dst, 0, off, nbytes, arg


def cost_input(fn: int, n: int):
    src, _, _, prm, _ = _cached(fn, n)
    return _u8(src), prm or bytes(64)


for _fn in NAMES:     # "cellsim.kernels.host:input_N" for the registry
    globals()[f"input_{_fn}"] = (lambda f: (lambda n: cost_input(f, n)))(_fn)
