"""The host steps (kernels/host.cl: what the PPE, or a PC core, runs) on PoCL against numpy references.

Each function runs on the OpenCL device exactly as it is counted (the ``host_cost`` entry, one work-item)
and is compared with a reference that shares no code with it: numpy loops or array code, OpenCV where the
app's own result comes from OpenCV, and the app's own functions (``solve_step``, ``records``/``drawn``/
``bin_tiles``, ``TreeFilter``'s selection).
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from cellsim.kernels import host as H


def _run(fn, n):
    src, dst, arg, prm, nb = H.case(fn, n)
    return src, prm, H.run(fn, src, dst, arg=arg, prm=prm, nbytes=nb)


@pytest.mark.parametrize("fn", [0, 1])
def test_erode_dilate_equal_numpy_and_opencv(fn):
    m = H.horse_mask(96, 80) * 255
    got = H.run(fn, m, m.size, arg=96).reshape(80, 96)
    want = H.ref_minmax(m, fn == 1)
    assert np.array_equal(got, want)
    k = np.ones((3, 3), np.uint8)
    assert np.array_equal(got, (cv2.dilate if fn else cv2.erode)(m, k))
    assert 0 < (got > 0).sum() < m.size and not np.array_equal(got, m)


def test_resample_equals_numpy_and_opencv():
    m = H.horse_mask(70, 60)
    dw, dh, inv = 91, 78, 1 / 1.3
    got = H.run(2, m, dw * dh, prm=H.params(70, 60, dw, dh, inv)).reshape(dh, dw)
    assert np.array_equal(got, H.ref_resample(m, dw, dh, inv))
    cv = cv2.resize(m.astype(np.float32), (dw, dh), fx=1.3, fy=1.3, interpolation=cv2.INTER_LINEAR) >= 0.5
    assert (got != cv).mean() < 0.002


def test_chamfer_equals_two_pass_loops_and_opencv():
    m = H.horse_mask(64, 48)
    got = H.run(3, m, 4 * m.size, arg=64).view(np.float32).reshape(48, 64)
    assert np.allclose(got, H.ref_chamfer(m), atol=1e-4)
    assert np.allclose(got, H.ref_chamfer_fast(m), atol=1e-3)
    assert got.max() > 3


def test_maxfilter_equals_numpy_and_opencv():
    for w, h in ((80, 60), (81, 62)):           # four lines at a time, and the lines left over
        d = np.float32(H.ref_chamfer_fast(H.horse_mask(w, h)))
        got = H.run(4, d, d.nbytes, arg=17, prm=H.params(w)).view(np.float32).reshape(h, w)
        assert np.array_equal(got, H.ref_maxfilter(d, 17))
        assert np.array_equal(got, cv2.dilate(d, np.ones((17, 17), np.uint8)))


def test_align_and_pack_equal_the_apps_features():
    from cellsim.apps.mocap.silhouette import align
    S = 24
    fine = H.horse_mask(110, 100)
    src, prm = H.align_input(fine, S)
    got = H.run(5, src, 2 * S * S, prm=prm)
    mask, weight = got[:S * S].reshape(S, S), got[S * S:].reshape(S, S)
    tau = src[-4 * fine.size:].view(np.float32).reshape(fine.shape)
    a = align(fine.astype(bool), tau, S)
    assert np.array_equal(mask, a.mask) and np.array_equal(weight, a.weight) and weight.max() > 0
    planes = H.run(6, np.concatenate([a.mask.ravel(), a.weight.ravel()]), 5 * S * S // 8)
    assert np.array_equal(planes, H.ref_pack(a.mask, a.weight))


def test_select_and_leaves_equal_the_filters_selection():
    src, prm, got = _run(7, 512)
    K = 32
    ll, sizes = src[:4 * K].view(np.float32), src[4 * K:8 * K].view(np.int32)
    lp = src[8 * K:].view(np.float32)
    post, keep = H.ref_select(ll.astype(np.float64), sizes, lp, 2.4)
    assert np.allclose(got[:4 * K].view(np.float32), post, atol=1e-3)
    assert np.array_equal(got[4 * K:].astype(bool), keep) and 0 < keep.sum() < K
    src, prm, got = _run(8, 1024)
    ll, lp = src[:4096].view(np.float32), src[4096:].view(np.float32)
    best, idx, w = H.ref_leaves(ll, lp.astype(np.float64), 64, 0.999)
    out = got.view(np.int32)
    assert out[0] == best and out[1] == len(idx) > 1
    assert np.array_equal(out[2:2 + len(idx)], idx)
    assert np.allclose(got[8 + 4 * 64:8 + 4 * 64 + 4 * len(idx)].view(np.float32), w, atol=1e-4)


def test_resize8_is_opencvs_bit_exact_bilinear():
    g = np.ascontiguousarray(H._gray()[50:200, 60:260])
    for dw, dh in ((182, 136), (100, 75), (57, 43)):
        got = H.run(9, g, dw * dh, prm=H.params(200, 150, dw, dh, dw)).reshape(dh, dw)
        want = cv2.resize(g, (dw, dh), interpolation=cv2.INTER_LINEAR_EXACT)
        assert np.array_equal(got, want)


def test_area_resize_passes_equal_the_numpy_area_average_and_opencvs_within_one():
    """fn 29 and 30 (the gesture scan's scales by area) give apps/gesture/detect.area_resize's bytes exactly,
    at the scan's ratios and at ratios that split pixels unevenly; that is the exact mean of the covered
    pixels (float64 here, an independent route) rounded, and within one grey level of cv2's INTER_AREA."""
    from cellsim.apps.gesture.detect import area_resize
    g = np.ascontiguousarray(H._gray()[50:200, 60:260])
    for dw, dh in ((169, 127), (100, 75), (57, 43), (33, 25), (200, 150)):
        sums = H.run(29, g, 4 * 150 * dw, prm=H.params(200, 150, dw, 200)).view(np.uint32).reshape(150, dw)
        assert np.array_equal(sums, H.area_sums(g, dw))
        got = H.run(30, sums, -(-dw * dh // 16) * 16 + 8 * dw, prm=H.params(200, 150, dw, dh, dw, 0, 0, dh))
        want = area_resize(g, dw, dh)
        assert np.array_equal(got[:dw * dh].reshape(dh, dw), want), (dw, dh)
        # a band of output rows from the input rows it covers (as an SPE makes its share), the parameters
        # in the table's second row (arg 1), the rows a stride of 208 bytes apart
        y0, ny = dh // 3, max(1, dh // 4)
        j0, j1 = y0 * 150 // dh, ((y0 + ny) * 150 - 1) // dh + 1
        padded = np.zeros((j1 - j0, 208), np.uint8)
        padded[:, :200] = g[j0:j1]
        prm = H.params(*[0] * 8) + H.params(200, j1 - j0, dw, 208)
        band = H.run(29, padded, 4 * (j1 - j0) * dw, prm=prm[:32] + prm[64:96], arg=1)
        prm = H.params(*[0] * 8)[:32] + H.params(200, 150, dw, dh, dw, j0, y0, ny)[:32]
        got = H.run(30, band, -(-dw * ny // 16) * 16 + 8 * dw, prm=prm, arg=1)[:dw * ny]
        assert np.array_equal(got.reshape(ny, dw), want[y0:y0 + ny]), (dw, dh, y0, ny)
        # the exact area mean: the frame upsampled to a common grid (pixel replication) and block-averaged
        up = g.astype(np.float64).repeat(dh, 0).repeat(dw, 1)
        mean = up.reshape(dh, 150, dw, 200).mean(axis=(1, 3))
        assert np.abs(want - mean).max() <= 0.5 + 255 * 200 * 150 / 2 ** 33   # (the rounding's 2^32 / (w h))
        assert np.abs(want.astype(int) - cv2.resize(g, (dw, dh), interpolation=cv2.INTER_AREA)).max() <= 1
    with pytest.raises(Exception, match="a downscale only"):
        area_resize(g, 201, 150)


def test_prep_equals_opencv_grey_and_the_tile_layout():
    from skimage import data
    rgb = np.ascontiguousarray(data.astronaut()[:64, :96])
    got = H.run(10, rgb, 5 * 64 * 96, arg=96)
    gray, tiles = H.ref_prep(rgb)
    assert np.array_equal(got[:64 * 96].reshape(64, 96), gray)
    assert np.array_equal(got[64 * 96:], tiles)


def test_solve_equals_solve_step():
    from cellsim.apps.face.pose import solve_step
    src, prm, got = _run(11, 4)
    parts = src[:4 * 64 * 4].view(np.float32).reshape(4, 64)
    h = src[4 * 64 * 4:].view(np.float32)
    R, t, e, cost = solve_step(parts[:, :56].astype(np.float64), h[:9].reshape(3, 3).astype(np.float64),
                               h[9:12].astype(np.float64), h[12:15].astype(np.float64))
    out = got.view(np.float32)
    assert np.allclose(out[:9], R.ravel(), atol=2e-4)
    assert np.allclose(out[9:12], t, atol=2e-4 * np.abs(t).max())
    assert np.allclose(out[12:15], e, atol=1e-3)
    assert np.isclose(out[24], cost, rtol=1e-4)
    assert not np.allclose(out[:12], h[:12])     # a real step was taken


def test_residuals_equal_numpy():
    src, prm, got = _run(12, 32)
    f = src.view(np.float32)
    rn, inl = H.ref_resid(f[:24].astype(np.float64), f[24:].reshape(32, 16).astype(np.float64))
    assert np.allclose(got[:128].view(np.float32), rn, rtol=1e-4, atol=1e-4)
    assert np.array_equal(got[128:].astype(bool), inl) and 0 < inl.sum() < 32


def test_tensor_equals_corner_min_eigenval():
    g = H._gray()
    rng = np.random.default_rng(2)
    pts = np.stack([rng.integers(20, 490, 40), rng.integers(20, 490, 40)], 1)
    got = H.run(13, H.tensor_input(g, pts), 160).view(np.float32)
    ev = cv2.cornerMinEigenVal(g, 8, 3)
    want = ev[pts[:, 1], pts[:, 0]]
    assert np.allclose(got, want, rtol=1e-3, atol=1e-7) and want.max() > 0


def test_project_and_bin_equal_the_makeup_records_and_tiles():
    from cellsim.apps.face.makeup import bin_tiles, drawn, records
    from cellsim.apps.face.render import to_camera
    m, R, t, cam = H._face_pose()
    V = np.zeros((len(m.vertices), 4), np.float32)
    V[:, :3] = m.vertices
    out = H.run(14, np.concatenate([H._u8(H.project_header(R, t, cam)), H._u8(V)]), V.nbytes)
    assert np.allclose(out.view(np.float32).reshape(-1, 4), H.projected(m, R, t, cam), rtol=1e-5, atol=1e-3)
    from cellsim.runtime.ocl import get_device
    # the model's triangles in one call, or as many of the first as this device's local memory holds (PoCL
    # sizes it from the host's cache: 512 KB on a 2-core EPYC, too small for all 6,300 with their bins)
    T = len(m.faces)
    while True:
        src, prm, dst = H.bin_input(m, m.faces[:T], m.eye_faces[:T], R, t, cam)
        if H._pad16(H._pad16(len(src)) + dst) <= get_device().local_mem_bytes:
            break
        T = T * 9 // 10
    assert T >= 2500
    got = H.run(15, src, dst, arg=T, prm=prm)
    W, Hh, TS = cam.width, cam.height, 32
    nT = (W // TS) * (Hh // TS)
    P = to_camera(m.vertices, R, t)
    Rec = records(P, m, cam)
    d = drawn(Rec, m)
    d = d[d < T]
    o = 64 * T
    start = got[o:o + 4 * (nT + 1)].view(np.int32)
    quads = got[o + 4 * (nT + 1):o + 4 * (2 * nT + 1)].view(np.int32)
    keep = got[o + 4 * (2 * nT + 1):o + 4 * (2 * nT + 1) + T].astype(bool)
    entries = got[o + 4 * (2 * nT + 1) + H._pad16(T) + 16 * T:].view(np.int32)
    k = int(keep.sum())
    assert np.array_equal(np.nonzero(keep)[0], d) or (keep != np.isin(np.arange(T), d)).sum() <= 2
    assert np.allclose(got[:64 * k].view(np.float32).reshape(k, 16)[np.isin(np.nonzero(keep)[0], d)],
                       Rec[np.intersect1d(d, np.nonzero(keep)[0])], rtol=1e-5, atol=1e-3)
    # each tile's drawn triangles (as model triangles) and quads, against bin_tiles on the drawn records
    tiles, groups = bin_tiles(Rec[d], cam, TS)
    drawn_k = np.nonzero(keep)[0]
    assert start[-1] == len(entries) and len(entries) > T
    miss = 0
    for ty in range(Hh // TS):
        for tx in range(W // TS):
            q = ty * (W // TS) + tx
            mine = set(drawn_k[entries[start[q]:start[q + 1]]].tolist())
            want = set(d[tiles[(tx, ty)]].tolist()) if (tx, ty) in tiles else set()
            miss += len(mine ^ want)
            if mine == want:
                assert quads[q] == (groups[(tx, ty)] if want else 0), (tx, ty)
    assert miss <= 0.01 * start[-1]


def test_surface_equals_the_trackers_z_buffer_read_and_the_full_rasteriser():
    """SURFACE (fn 16, ``host.surface``), the tracker's visibility on the PPE, gives ``render.surface_at``'s
    numpy answer to the bit at the pixels the tracker reads (its points', its candidates' and their
    templates' corners) on two models at three poses of the built-in clip, and ``rasterise``'s (a reference
    that shares no code with either) where that covers the frame."""
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, rasterise, surface_at, to_camera
    from cellsim.apps.face.track import EXPR, facing, support_probes
    from cellsim.runtime.ocl import get_device
    dev = get_device()
    _, truth, cam = builtin_clip(n=30, progress=False)
    for name in ("round", "neutral"):
        m = load_model(name)
        for k in (3, 17, 29):
            P = to_camera(m.shape(dict(zip(EXPR, truth.expr[k]))), truth.R[k], truth.t[k])
            x = project(P, cam)
            front = np.nonzero(facing(m, P))[0]
            q = np.concatenate([x[front].astype(np.int64), support_probes(x, front[:400]),
                                x[::7].astype(np.int64) + 3])       # and some off the face
            q = q[(q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < cam.width) & (q[:, 1] < cam.height)]
            want_t, want_b = surface_at(P, m.faces, cam, q[:, 0], q[:, 1])
            got_t, got_b = H.surface(P, m.faces, cam, q[:, 0], q[:, 1], dev)
            assert np.array_equal(got_t, want_t) and np.array_equal(got_b, want_b), (name, k)
            assert 0.5 < (got_t >= 0).mean() < 1                   # most on the face, some off it
            if k == 17:
                tri, bary = rasterise(P, m.faces, cam)
                assert np.array_equal(got_t, tri[q[:, 1], q[:, 0]])
                assert np.allclose(got_b, bary[q[:, 1], q[:, 0]], atol=1e-6)


def test_normals_equal_the_trackers_facing_test():
    """NORMALS (fn 17), the facing test the tracker's visibility starts from, gives ``facing``'s cosines
    (numpy's area-weighted normals, in float64) to float32 rounding, and the same facing vertices."""
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import to_camera, vertex_normals
    from cellsim.apps.face.track import EXPR, facing
    _, truth, cam = builtin_clip(n=20, progress=False)
    for name, k in (("round", 5), ("neutral", 17)):
        m = load_model(name)
        P = to_camera(m.shape(dict(zip(EXPR, truth.expr[k]))), truth.R[k], truth.t[k])
        src, prm, dst = H.normals_input(P, m.faces)
        got = H.run(17, src, dst, arg=len(m.faces), prm=prm).view(np.float32)[4 * len(P):]
        want = (vertex_normals(P, m.faces) * (P / np.linalg.norm(P, axis=1, keepdims=True))).sum(1)
        assert np.allclose(got, want, atol=1e-4) and not np.allclose(got, -want, atol=1e-4)
        front = got < -0.25
        front[m.eye_vertices] = False
        ref = facing(m, P)
        assert (front != ref).sum() <= 2 and 0.3 < ref.mean() < 0.8, name


def test_peak_equals_the_trackers_sub_pixel_fit():
    """PEAK on the matcher's scores of real windows (frame 7 against frame 6's templates): the best
    position, its score and the edge flag as ``track._subpix`` gives them, the parabola's offsets to
    float32 rounding (the kernel returns position plus offset)."""
    from cellsim.apps.face.track import _subpix
    src, _, got = _run(18, 32)
    got = got.view(np.float32).reshape(-1, 4)
    s = src.view(np.uint32).reshape(-1, 176)[:, :169].reshape(-1, 13, 13).astype(np.float32)
    d, off, best, edge = _subpix(s)
    assert np.array_equal(np.rint(got[:, :2] - off).astype(int), d)
    assert np.abs(got[:, :2] - d - off).max() < 2e-6 and np.abs(off).max() > 0.05
    assert np.array_equal(got[:, 2], best) and np.array_equal(got[:, 3] > 0, edge)


def test_blend_equals_the_models_shape():
    """BLEND: the face models' vertices at expression weights, as ``FaceModel.shape`` gives them (float64)
    to float32 rounding, on both models and three expressions."""
    from cellsim.apps.face.model import load_model
    for name in ("round", "oval"):
        m = load_model(name)
        for e in ((0.0, 0.0, 0.0), (0.6, 0.0, 0.3), (0.2, 1.0, 0.5)):
            src, prm, dst = H.blend_input(m, e)
            got = H.run(19, src, dst, prm=prm).view(np.float32).reshape(-1, 4)
            want = m.shape(dict(zip(("jaw", "blink", "smile"), e)))
            assert np.abs(got[:, :3] - want).max() < 1e-6 and not got[:, 3].any()
            if any(e):
                assert np.abs(want - m.vertices).max() > 1e-3


def test_gap_equals_a_kd_trees_nearest_distance():
    """GAP: which candidates lie at least MIN_GAP from every kept point, as a k-d tree's nearest
    distance says (scipy's cKDTree, the tracker's numpy path): on the counting input (480 kept points
    spread as seeding leaves them) and on candidates placed just inside and just outside the gap."""
    from scipy.spatial import cKDTree
    from cellsim.apps.face.track import MIN_GAP
    src, prm, got = _run(20, 512)
    pts = src.view(np.float32).reshape(-1, 2).astype(np.float64)
    kept, cand = pts[:-512], pts[-512:]
    want = cKDTree(kept).query(cand)[0] >= MIN_GAP
    assert np.array_equal(got[:512].astype(bool), want) and 0 < want.sum() < 512
    rng = np.random.default_rng(4)
    ang = rng.uniform(0, 2 * np.pi, 200)
    r = np.where(np.arange(200) % 2, MIN_GAP + 0.01, MIN_GAP - 0.01)
    near = kept[rng.integers(0, len(kept), 200)] + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    src, prm, dst = H.gap_input(kept, near, MIN_GAP)
    got = H.run(20, src, dst, arg=200, prm=prm)[:200].astype(bool)
    want = cKDTree(kept).query(near)[0] >= MIN_GAP
    assert np.array_equal(got, want) and 0 < want.sum() < 100


def test_median_equals_numpys():
    """MEDIAN: ``np.median`` (the pose fit's and the keep test's thresholds) of the pose harness's real
    residuals, at an even and an odd count, and of values with many ties."""
    src, _, got = _run(21, 256)
    x = src.view(np.float32)
    assert got[:4].view(np.float32)[0] == np.median(x)
    rng = np.random.default_rng(2)
    for v in (x[:255], x[:2], x[:1], rng.integers(0, 4, 301).astype(np.float32), np.ones(64, np.float32)):
        s, prm, dst = H.median_input(v)
        assert H.run(21, s, dst)[:4].view(np.float32)[0] == np.median(v), len(v)


def test_exclude_equals_the_trackers_not_kept():
    """EXCLUDE: the facing vertices that are not kept points, in order, as ``track.not_kept`` gives them,
    with the kept vertices among the candidates (as in the tracker) and apart from them."""
    from cellsim.apps.face.track import not_kept
    x, front = H._seen()
    rng = np.random.default_rng(3)
    for kept in (rng.choice(front, 480, replace=False), np.zeros(0, int), front[:5]):
        s, prm, dst = H.exclude_input(kept, front, 3211)
        out = H.run(22, s, dst, arg=len(front), prm=prm).view(np.int32)
        want = not_kept(front, kept)
        assert out[0] == len(want) and np.array_equal(out[4:4 + out[0]], want)
    src, prm, got = _run(22, 512)
    v = src.view(np.int32)
    assert np.array_equal(got.view(np.int32)[4:4 + 512], not_kept(v[480:], v[:480]))


def test_rank_equals_the_trackers_order():
    """RANK: the candidates best first with ties in order, as ``track.rank`` (a stable argsort) orders
    the real Shi-Tomasi scores and values with ties, zeros of both signs and negatives."""
    from cellsim.apps.face.track import rank
    src, _, got = _run(23, 512)
    s = src.view(np.float32)
    assert np.array_equal(got[:4 * 512].view(np.int32), rank(s))
    rng = np.random.default_rng(6)
    tie = rng.choice(np.array([0.0, -0.0, 1e-7, -1e-6, 0.25, 0.25, 3.0], np.float32), 700)
    for v in (tie, s[::-1].copy(), s[:1]):
        src, prm, dst = H.rank_input(v)
        assert np.array_equal(H.run(23, src, dst)[:4 * len(v)].view(np.int32), rank(v))


def test_place_equals_the_trackers_greedy_placement():
    """PLACE: which candidates the greedy placement adds, and how many it examines, as ``track.place``
    gives them: real candidates best first with every one allowed and with a few, and candidates placed
    just inside and just outside the gap from one another."""
    from cellsim.apps.face.render import MIN_GAP
    from cellsim.apps.face.track import place
    src, prm, got = _run(24, 256)
    pts = src.view(np.float32).reshape(-1, 2).astype(np.float64)
    for want in (256, 40, 0):
        s, prm, dst = H.place_input(pts, want, MIN_GAP, 640, 480)
        out = H.run(24, s, dst, prm=prm, nbytes=len(s))
        at, examined = place(pts, want)
        n_ex = int(out[:4].view(np.int32)[0])
        assert n_ex == examined and np.array_equal(np.nonzero(out[16:16 + n_ex])[0], at)
        assert len(at) == min(want, len(at)) and (want == 0 or 0 < len(at) < examined or len(at) == want)
    rng = np.random.default_rng(8)
    base = rng.uniform(50, 590, (60, 2)) * [1, 0.8]
    ang = rng.uniform(0, 2 * np.pi, 60)
    r = np.where(np.arange(60) % 2, MIN_GAP + 0.01, MIN_GAP - 0.01)
    near = np.concatenate([base, base + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)])
    s, prm, dst = H.place_input(near, 1000, MIN_GAP, 640, 480)
    out = H.run(24, s, dst, prm=prm, nbytes=len(s))
    at, examined = place(near, 1000)
    assert np.array_equal(np.nonzero(out[16:16 + examined])[0], at) and 60 < len(at) < 120


def test_gather_equals_the_pose_records():
    """GATHER: the pose fit's point records as ``pose.records`` builds them, from the whole model's
    table."""
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.pose import records
    m = load_model("round")
    x, front = H._seen()
    rng = np.random.default_rng(9)
    idx = rng.choice(front, 300, replace=False)
    obs = x[idx] + rng.normal(0, 1.5, (300, 2))
    src, prm, dst = H.gather_input(H.model_table(m), idx, obs)
    got = H.run(25, src, dst, arg=300, prm=prm).view(np.float32).reshape(-1, 16)
    assert np.array_equal(got, records(m, idx, obs))
    src, prm, got = _run(25, 64)
    assert got.view(np.float32).reshape(-1, 16)[:, :12].any()


def test_hairplace_equals_the_hairs_placement():
    """HAIRPLACE: the four views, their weights, the placement map and the level, as ``hair_place`` and
    ``mip_level`` give them (double precision: the map to 1e-12), for the built-in clip's poses moved
    about (several views, rolls and levels)."""
    from cellsim.apps.face.hair import hair_place, mip_level
    from cellsim.apps.face.render import rotation
    src, _, got = _run(26, 16)
    truth, cam, _ = H._hair_scene()
    d = src.view(np.float64)[32:].reshape(16, 12)
    levels = set()
    for p in range(16):
        R, t = d[p, :9].reshape(3, 3), d[p, 9:]
        pl = hair_place(R, t, cam)
        row = got[112 * p:112 * (p + 1)]
        assert [tuple(v) for v in row[:32].view(np.int32).reshape(4, 2)] == [tuple(v) for v in pl.views]
        assert np.allclose(row[32:48].view(np.float32), pl.weights, atol=1e-6)
        assert np.allclose(row[64:112].view(np.float64).reshape(2, 3), pl.A, rtol=1e-12, atol=1e-9)
        assert row[48:52].view(np.int32)[0] == mip_level(pl.A)
        levels.add(mip_level(pl.A))
    assert len(levels) >= 2


def test_cover_and_hairtiles_equal_the_hairs_footprint():
    """COVER then HAIRTILES: the frame tiles that can sample hair and their texel boxes, exactly as
    ``hair_footprint`` gives them, over the built-in clip's poses at three depths (levels 0 to 2) and
    rolls; COVER's table is the union's summed-area table, its box the union's."""
    from cellsim.apps.face.hair import HS, hair_footprint, hair_place, mip_level
    from cellsim.apps.face.makeup import FT
    from cellsim.apps.face.render import rotation
    truth, cam, covers = H._hair_scene()
    seen = set()
    for k in range(0, 12, 3):
        for z, roll in ((0.6, 0.0), (1.1, 20.0), (2.2, -15.0)):
            a = truth.angles[k] + np.array([0, 0, roll])
            pl = hair_place(rotation(*a), truth.t[k] * np.array([1, 1, z / truth.t[k][2]]), cam)
            L = mip_level(pl.A)
            maps = np.stack([covers[L][pi, yi] for pi, yi in pl.views])
            n = maps.shape[-1]
            s, _, dst = H.cover_input(maps)
            cov = H.run(27, s, dst, arg=n)
            u = maps.any(0)
            sat = np.zeros((n + 1, n + 1), np.int32)
            sat[1:, 1:] = u.astype(np.int32).cumsum(0).cumsum(1)
            ys, xs = np.nonzero(u)
            assert np.array_equal(cov[16:].view(np.int32).reshape(n + 1, n + 1), sat)
            assert tuple(cov[:16].view(np.int32)) == (xs.min(), ys.min(), xs.max(), ys.max())
            assert np.array_equal(cov, H.ref_cover(maps))
            Lw, tiles, boxes, tested = hair_footprint(None, pl.views, pl.A, cam, cover=u)
            s, prm, dst = H.hairtiles_input(pl.A / 2 ** L, cov, cam, FT, HS >> L, tested)
            out = H.run(28, s, dst, arg=tested, prm=prm).view(np.int32)
            kept = out[4:4 + 8 * out[0]].reshape(-1, 8)
            assert Lw == L and out[0] == len(tiles) > 0
            assert np.array_equal(kept[:, :2], tiles) and np.array_equal(kept[:, 2:6], boxes)
            seen.add(L)
            assert tested > len(tiles) or L > 0
    assert seen == {0, 1, 2}
