"""Cameras, head poses and the reference rasteriser (numpy) of textured face meshes.

Camera space is OpenCV's (x right, y down, z forward); a face model (x to its left, y up, z toward the
camera) is posed by ``R = C @ Rz(roll) @ Rx(pitch) @ Ry(yaw)`` with ``C = diag(1, -1, -1)`` (facing the
camera at zero angles), then translated; OpenCV's projection functions apply to ``R`` and ``t`` as they
are.

The rasteriser is vectorised over (triangle, pixel) pairs: every pixel centre (x + 0.5, y + 0.5) inside a
triangle's clipped bounding box is tested with the edge functions the SPE kernel (``kernels/raster.cl``)
uses, in float32 in the same order, and the nearest covering triangle wins (ties to the lower triangle
index, as a sequential z-buffer with ``z < zbuf`` does). Attributes are interpolated perspective-correctly:
screen barycentrics weighted by 1/z and renormalised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

C_FLIP = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Camera:
    width: int = 640
    height: int = 480
    focal: float = 800.0       # pixels
    def K(self) -> np.ndarray:
        return np.array([[self.focal, 0, self.width / 2], [0, self.focal, self.height / 2], [0, 0, 1.0]])


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Model-to-camera rotation for head angles in degrees (yaw about the head's vertical axis, positive
    turning the face toward image right; pitch nodding, positive up; roll in the image plane)."""
    y, p, r = np.radians([yaw, pitch, roll])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return C_FLIP @ Rz @ Rx @ Ry


def angles(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``rotation``: (yaw, pitch, roll) in degrees."""
    M = C_FLIP @ R                       # Rz Rx Ry
    pitch = np.degrees(np.arcsin(np.clip(M[2, 1], -1, 1)))
    yaw = np.degrees(np.arctan2(-M[2, 0], M[2, 2]))
    roll = np.degrees(np.arctan2(-M[0, 1], M[1, 1]))
    return float(yaw), float(pitch), float(roll)


def rotation_error_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


# The light, in the camera's frame (from the upper left, toward the face): the built-in clips' faces are
# shaded by it, and the hair views by the same direction, so the hair is lit as the face is.
LIGHT = np.array([-0.4, -0.5, -0.77]) / np.linalg.norm([-0.4, -0.5, -0.77])


def to_camera(V: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return V @ R.T + t


def project(P: np.ndarray, cam: Camera) -> np.ndarray:
    """Camera-space points -> pixel coordinates (pixel centres at integer + 0.5)."""
    return np.stack([cam.focal * P[:, 0] / P[:, 2] + cam.width / 2,
                     cam.focal * P[:, 1] / P[:, 2] + cam.height / 2], axis=1)


def _setup(P: np.ndarray, F: np.ndarray, cam: Camera, x0: int, y0: int, w: int, h: int):
    """What both rasterisers need per triangle, in float32: its screen corners and the reciprocal of its
    signed area (``tab`` [7, T]: ax, ay, bx, by, cx, cy, 1/area), 1/z at its corners (``izF`` [3, T]), the
    pixel box clipped to the window (x0, y0, w, h), and the triangles to draw (in front of the camera, not
    degenerate, box not empty). Kept as rows, so that a (triangle, pixel) pair's data is one gather."""
    f32 = np.float32
    S = np.ascontiguousarray(project(P, cam).astype(f32).T)
    iz = (f32(1) / P[:, 2].astype(f32))
    Ft = np.ascontiguousarray(F.T)
    tab = np.empty((7, len(F)), f32)
    for k in range(3):
        S.take(Ft[k], axis=1, out=tab[2 * k:2 * k + 2])
    ax, ay, bx, by, cx, cy = tab[:6]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    with np.errstate(divide="ignore"):                # (degenerate triangles are not drawn)
        np.divide(f32(1), area, out=tab[6])
    front = (P[:, 2] > 0)[Ft].all(axis=0) & (np.abs(area) > f32(1e-6))
    half = f32(0.5)
    bx0 = np.maximum(x0, np.floor(np.minimum(np.minimum(ax, bx), cx) - half).astype(np.int64))
    bx1 = np.minimum(x0 + w - 1, np.ceil(np.maximum(np.maximum(ax, bx), cx) - half).astype(np.int64))
    by0 = np.maximum(y0, np.floor(np.minimum(np.minimum(ay, by), cy) - half).astype(np.int64))
    by1 = np.minimum(y0 + h - 1, np.ceil(np.maximum(np.maximum(ay, by), cy) - half).astype(np.int64))
    ids = np.nonzero(front & (bx1 >= bx0) & (by1 >= by0))[0]
    return tab, iz[Ft], (bx0, bx1, by0, by1), ids


def _nearest(tab, izF, tri, px, py, key):
    """Of the candidate (triangle, pixel) pairs, those whose pixel centre the triangle covers, and for each
    ``key`` (a pixel) the nearest (largest 1/z; ties to the lower triangle): (keys, triangles, their
    perspective-correct barycentrics)."""
    f32 = np.float32
    fx, fy = px.astype(f32) + f32(0.5), py.astype(f32) + f32(0.5)
    A0, A1, B0, B1, C0, C1, inv = tab.take(tri, axis=1)
    w0 = ((B0 - fx) * (C1 - fy) - (B1 - fy) * (C0 - fx)) * inv
    w1 = ((C0 - fx) * (A1 - fy) - (C1 - fy) * (A0 - fx)) * inv
    w2 = f32(1) - w0 - w1
    inside = np.nonzero((w0 >= 0) & (w1 >= 0) & (w2 >= 0))[0]
    tri, key, w0, w1, w2 = tri[inside], key[inside], w0[inside], w1[inside], w2[inside]
    I0, I1, I2 = izF.take(tri, axis=1)
    q0, q1, q2 = w0 * I0, w1 * I1, w2 * I2
    izp = q0 + q1 + q2                        # 1/z at the pixel; nearest = largest
    # nearest first within a key, ties to the lower triangle: the pairs come in triangle order, so a stable
    # sort on (key, 1/z descending) in one int64 does what lexsort((tri, -izp, key)) does (1/z > 0, so its
    # float32 bits order as it does)
    desc = np.uint32(0xFFFFFFFF) - izp.view(np.uint32)
    order = np.argsort((key.astype(np.int64) << 32) | desc.astype(np.int64), kind="stable")
    ks = key[order]
    first = np.ones(len(order), bool)
    first[1:] = ks[1:] != ks[:-1]
    win = order[first]
    rz = f32(1) / izp[win]
    return key[win], tri[win], np.stack([q0[win] * rz, q1[win] * rz, q2[win] * rz], 1)


def rasterise(P: np.ndarray, F: np.ndarray, cam: Camera, x0: int = 0, y0: int = 0,
              w: int | None = None, h: int | None = None):
    """Nearest covering triangle per pixel of the window (x0, y0, w, h) and its perspective-correct
    barycentrics: (tri [h, w] int32, -1 where none; bary [h, w, 3] float32)."""
    w = cam.width if w is None else w
    h = cam.height if h is None else h
    tab, izF, (bx0, bx1, by0, by1), tri_ids = _setup(P, F, cam, x0, y0, w, h)
    bw, bh = bx1 - bx0 + 1, by1 - by0 + 1
    n = (bw * bh)[tri_ids]
    tri = np.repeat(tri_ids, n)
    start = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(len(tri)) - start
    px = bx0[tri] + k % bw[tri]
    py = by0[tri] + k // bw[tri]
    pix, t_win, b_win = _nearest(tab, izF, tri, px, py, (py - y0) * w + (px - x0))
    out_t = np.full(h * w, -1, np.int32)
    out_b = np.zeros((h * w, 3), np.float32)
    out_t[pix] = t_win
    out_b[pix] = b_win
    return out_t.reshape(h, w), out_b.reshape(h, w, 3)


def surface_at(P: np.ndarray, F: np.ndarray, cam: Camera, px: np.ndarray, py: np.ndarray):
    """``rasterise``'s answer at the pixels (px, py) only (integer, inside the frame): the nearest
    covering triangle and its perspective-correct barycentrics there, (tri [n] int32, bary [n, 3]),
    equal to ``rasterise(P, F, cam)`` read at those pixels. The same float32 arithmetic and tie-breaks
    (nearest, then the lower triangle), but the coverage test runs only where a triangle's box meets a
    wanted pixel: the tracker needs the surface at its few thousand vertices, not at every pixel.

    The reference of the PPE's step that the models count, ``kernels/host.cl`` fn 16 SURFACE
    (``kernels/host.py`` ``surface`` runs it; the two give the same answer, tests/test_host.py)."""
    w, h = cam.width, cam.height
    pix_q = np.asarray(py, np.int64) * w + np.asarray(px, np.int64)
    upix, back = np.unique(pix_q, return_inverse=True)
    tab, izF, (bx0, bx1, by0, by1), ids = _setup(P, F, cam, 0, 0, w, h)
    bh = by1 - by0 + 1
    # each box's rows, and in each row the wanted pixels between the box's ends (upix is sorted)
    n = bh[ids]
    tri = np.repeat(ids, n)
    row = by0[tri] + np.arange(len(tri)) - np.repeat(np.cumsum(n) - n, n)
    before = np.zeros(w * h + 1, np.int64)      # wanted pixels before each pixel: a box row's are a range
    before[upix + 1] = 1
    np.cumsum(before, out=before)
    lo = before[row * w + bx0[tri]]
    m = before[row * w + bx1[tri] + 1] - lo
    tri = np.repeat(tri, m)
    qi = np.repeat(lo - (np.cumsum(m) - m), m) + np.arange(len(tri))
    pix = upix[qi]
    q, t_win, b_win = _nearest(tab, izF, tri, pix % w, pix // w, qi)
    out_t = np.full(len(upix), -1, np.int32)
    out_b = np.zeros((len(upix), 3), np.float32)
    out_t[q] = t_win
    out_b[q] = b_win
    return out_t[back], out_b[back]


def sample_bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Texture (H x W x C, float or uint8) at normalised (u, v), texel centres at (i + 0.5) / size,
    clamped at the edges."""
    H, W = tex.shape[:2]
    x = np.clip(u * W - 0.5, 0, W - 1)
    y = np.clip(v * H - 0.5, 0, H - 1)
    xi, yi = np.minimum(x.astype(np.int64), W - 2), np.minimum(y.astype(np.int64), H - 2)
    fx, fy = (x - xi)[..., None], (y - yi)[..., None]
    t = tex.astype(np.float32)
    return ((t[yi, xi] * (1 - fx) + t[yi, xi + 1] * fx) * (1 - fy)
            + (t[yi + 1, xi] * (1 - fx) + t[yi + 1, xi + 1] * fx) * fy)


def bilinear_rgba(img: np.ndarray, xf: np.ndarray, yf: np.ndarray) -> np.ndarray:
    """``kernels/sample.h`` in numpy: the RGBA image (H x W x 4) at texel coordinates already clamped or
    tested to the image (texel centres at integers), float32 in the kernel's order: [N, 4]."""
    f32, one = np.float32, np.float32(1)
    h, w = img.shape[:2]
    xi, yi = np.minimum(xf.astype(np.int64), w - 2), np.minimum(yf.astype(np.int64), h - 2)
    ox, oy = (xf - xi.astype(f32))[:, None], (yf - yi.astype(f32))[:, None]
    T = img.astype(f32)
    return (T[yi, xi] * (one - ox) + T[yi, xi + 1] * ox) * (one - oy) + \
        (T[yi + 1, xi] * (one - ox) + T[yi + 1, xi + 1] * ox) * oy


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals: each vertex sums the unnormalised normals of its triangles, in the
    order of ``F``'s first corners, then its second, then its third (``np.bincount`` adds its weights in
    order, as ``np.add.at`` over each corner in turn does, in a tenth of the time). The triangles' normals
    are taken coordinate by coordinate (``np.cross``'s products and differences, in a third of its time,
    with the corners gathered from the vertices' columns)."""
    X = np.ascontiguousarray(np.asarray(V).T)
    Fi = np.asarray(F, np.intp)
    a0, a1, a2 = (np.take(X, np.ascontiguousarray(Fi[:, k]), axis=1) for k in range(3))
    u, w = a1 - a0, a2 - a0
    fn = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])
    corner = Fi.T.ravel()
    n = np.stack([np.bincount(corner, weights=np.tile(c, 3), minlength=len(V)) for c in fn], 1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


SUPPORT_PX = 3.5            # a seed's template corners' pixel centres, from its centre: all must be on the face


def facing(model, P: np.ndarray, among: np.ndarray | None = None) -> np.ndarray:
    """Vertices (camera-space ``P``) whose normal is within 75 degrees of the view, eyeballs excluded, among
    ``among``: what ``track.visible`` then tests against the z-buffer. bool [N]."""
    n = vertex_normals(P, model.faces)
    view = P / np.linalg.norm(P, axis=1, keepdims=True)
    cand = (n * view).sum(1) < -0.25                   # facing the camera
    cand[model.eye_vertices] = False
    if among is not None:
        cand &= among
    return cand


def support_probes(P: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """The pixels whose surface decides whether the templates of the vertices ``cand`` (projected at ``P``)
    lie on the face: each one's four corner pixels, [4 len(cand), 2] integer."""
    off = np.array([[-SUPPORT_PX, -SUPPORT_PX], [SUPPORT_PX, -SUPPORT_PX], [-SUPPORT_PX, SUPPORT_PX],
                    [SUPPORT_PX, SUPPORT_PX]])
    return (P[cand][:, None, :] + off[None]).reshape(-1, 2).astype(np.int64)


MIN_GAP = 5.0               # pixels between a seeded point and every other (the tracker's, and its gap test's)


def gap_size(kept: np.ndarray, cand: np.ndarray, gap: float) -> tuple[int, int, int]:
    """The size of the re-seeding's gap test (``kernels/host.cl`` fn 20 GAP) for the kept points and the
    candidates (pixels): (kept points, candidates, cells of its grid over both, ``gap`` a side with a
    border), the grid sized in float32 as the kernel sizes it."""
    if not len(kept) or not len(cand):
        return (len(kept), 0, 0)
    pts = np.concatenate([np.asarray(kept, np.float32).reshape(-1, 2), np.asarray(cand, np.float32).reshape(-1, 2)])
    w, h = ((pts.max(0) - pts.min(0)) / np.float32(gap)).astype(int) + 3
    return (len(kept), len(cand), int(w * h))


def gap_bytes(k: int, n: int, cells: int) -> tuple[int, int]:
    """GAP's source and destination bytes (its layout in ``kernels/host.cl``) for ``gap_size``'s figures."""
    return 8 * (k + n), -(-n // 16) * 16 + 4 * (cells + 1) + 4 * k


# The sizes of the PPE's steps' working data (their layouts in kernels/host.cl), for the models' traffic:
# here, beside gap_bytes and surface_bytes, so that the apps charge them without importing the kernels'
# Python side (which imports the apps for its counting inputs).
def _pad16(n: int) -> int:
    return -(-n // 16) * 16


def seeding_bytes(fn: int, n: int, *, kept: int = 0, vertices: int = 0, width: int = 640, height: int = 480,
                  gap: float = 5.0) -> int:
    """The bytes fns 21 to 25 read and write (their layouts above) for ``n`` units: the models' traffic.
    ``kept`` and ``vertices``: EXCLUDE's; ``width``, ``height`` and ``gap``: PLACE's grid."""
    if fn == 21:
        return 4 * n + 16 + 8 * n + 4 * 256
    if fn == 22:
        return 4 * (kept + n) + 16 + _pad16(4 * n) + _pad16(vertices)
    if fn == 23:
        return 4 * n + 16 * n + 4 * 256
    if fn == 24:
        return sum(place_bytes(n, gap, width, height))
    if fn == 25:
        return 48 * n + 12 * n + 64 * n
    raise KeyError(fn)

def place_bytes(n: int, g: float, width: int, height: int) -> tuple[int, int]:
    """PLACE's source and destination bytes (its layout in ``kernels/host.cl``)."""
    cells = (int(width / np.float32(g)) + 3) * (int(height / np.float32(g)) + 3)
    return 8 * n, 16 + _pad16(n) + 2 * (-(-cells // 8) * 8) + 2 * n

def bin_entries(tris: np.ndarray, V: np.ndarray, W: int, H: int, TS: int) -> int:
    """How many (tile, drawn triangle) entries BIN makes for these int4 triangles over the projected
    vertices ``V`` (float4, as PROJECT gives them), in BIN's float32 arithmetic."""
    a, b, c = (V[tris[:, j]] for j in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    on = (tris[:, 3] == 0) & (area < np.float32(-1e-6)) & (a[:, 2] > 0) & (b[:, 2] > 0) & (c[:, 2] > 0)
    xs, ys = np.stack([a[:, 0], b[:, 0], c[:, 0]], 1), np.stack([a[:, 1], b[:, 1], c[:, 1]], 1)
    h = np.float32(0.5)
    x0, x1 = np.floor(xs.min(1) - h).astype(int), np.ceil(xs.max(1) - h).astype(int)
    y0, y1 = np.floor(ys.min(1) - h).astype(int), np.ceil(ys.max(1) - h).astype(int)
    on &= ~((x1 < 0) | (y1 < 0) | (x0 >= W) | (y0 >= H))
    nx = np.minimum(W - 1, x1) // TS - np.maximum(0, x0) // TS + 1
    ny = np.minimum(H - 1, y1) // TS - np.maximum(0, y0) // TS + 1
    return int((nx * ny)[on].sum())

def bin_bytes(nv: int, nt: int, entries: int, W: int, H: int, TS: int = 32) -> tuple[int, int]:
    """BIN's source and destination bytes (its layout in ``kernels/host.cl``) for ``nv`` vertices, ``nt``
    triangles and ``entries`` (tile, drawn triangle) entries."""
    T = (W // TS) * (H // TS)
    return 16 * nt + 24 * nv, 64 * nt + 4 * (T + 1) + 4 * T + _pad16(nt) + 16 * nt + 4 * entries

def hair_bytes(fn: int, n: int, *, blocks: int = 0) -> int:
    """The bytes fns 26 to 28 read and write (their layouts above) for ``n`` units; ``blocks``: the
    cover's, for HAIRTILES (its summed-area table)."""
    if fn == 26:
        return 256 + 96 * n + 112 * n
    if fn == 27:
        return 4 * n + 16 + 4 * (int(np.sqrt(n)) + 1) ** 2
    if fn == 28:
        return 48 + 16 + 4 * (int(np.sqrt(blocks)) + 1) ** 2 + 16 + 32 * n
    raise KeyError(fn)


def surface_bytes(nv: int, nt: int, npx: int, width: int, height: int) -> tuple[int, int]:
    """The source and destination bytes of the PPE's z-buffer read (``kernels/host.cl`` fn 16 SURFACE, its
    layout there) for ``nv`` vertices, ``nt`` triangles and ``npx`` wanted pixels in a ``width`` x ``height``
    frame."""
    return 16 * nv + 16 * nt + 4 * npx, 20 * npx + 4 * (height + 1) + 4 * height * ((width + 255) // 256)
