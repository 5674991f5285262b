"""Hairstyle simulation by image-based rendering: a database of hairstyles rendered from hair geometry in
several directions, the views nearest the tracked head orientation blended on the SPEs, and the blend
composited onto the frame on the SPEs (``kernels/hair.cl``).

* **Geometry** (``strands``): strands rooted on MakeHuman's hair-helper cap (the scalp), area-uniform,
  combed away from the crown along the scalp and lifted off it by the style's amount, grown segment by
  segment under the style's gravity, kept outside an ellipsoid around the skull, a fringe stopped above
  the eyebrows, ends cut at the style's length.
  Styles (``STYLES``): ``short``, ``bob``, ``long``.
* **Database** (``database``): each style seen from yaws ``YAWS`` and pitches ``PITCHES`` (65 views) as
  HS x HS premultiplied RGBA images, HPX pixels per metre (screen resolution: a texel is at most a frame
  pixel over the built-in clips), centred ``CY`` below the eyes. Strand segments are drawn far to near
  (anti-aliased lines ``STRAND_M`` wide at twice the resolution, then area-averaged), each only where it
  is in front of the head's own surface, so the head hides the hair behind it; the head itself stays
  transparent. Cached under ``~/.cache/cellsim/face/``.
* **Blend and composite** (phase ``hair``, ``hair_graph``): the four views around the tracked (yaw,
  pitch), bilinear weights, placed by the tracked head's roll, scale and position (an in-plane
  similarity: yaw and pitch are in the views). SPE tasks take the 32 x 32 frame tiles that can sample
  hair, double-buffered: per tile one DMA list brings the tile and its box of texels from each of the
  four views, the SPE blends the box and composites the tile from it. A blended view at this
  resolution (1.6 MB) would not fit a local store. A head far from the camera takes a coarser mipmap
  level of the database (``mip_level``, ``level``), so that a tile's box stays small.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from cellsim.paths import cache_dir, cache_file
from cellsim.errors import CellsimError, LocalStoreOverflow
from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine
from cellsim.plan import Computes, Gather, Scatter, item_numbers, pipelines

from .model import head_faces, load_model, scalp_faces, shaped_base
from .render import LIGHT, Camera, angles, bilinear_rgba, hair_bytes, project, rotation, surface_at

# At screen resolution: a texel of a view is at most a frame pixel over the built-in clips (the head 0.57 to
# 0.63 m from an 800 px camera: 1.07 to 1.18 texels a frame pixel). 128 px views at 300 px a metre were
# upscaled about 4.5 times on screen (docs/FACE.md, "Hair").
HS = 640                      # database image side, pixels
HPX = 1500.0                  # pixels per metre in the database images
STRAND_M = 1.2e-3             # the drawn width of a strand (a lock), metres
CY = 0.04                     # the image centre sits this far below the eyes (metres)
# views 7.5 degrees apart in yaw and 10 in pitch: halfway between two views 15 degrees apart the blend's
# outline overlapped a view rendered there by 0.86 to 0.91 (intersection over union), and by 0.92 to 0.94
# at 7.5 degrees, with half the colour error (docs/FACE.md)
YAWS = tuple(float(y) for y in np.arange(-45.0, 45.1, 7.5))
PITCHES = (-20.0, -10.0, 0.0, 10.0, 20.0)


@dataclass(frozen=True)
class Style:
    length: float        # metres
    gravity: float       # downward pull added to the direction per segment
    lift: float          # initial upward bias at the root
    cut_y: float         # strands end below this height (metres from the eyes, y up)
    colour: tuple        # RGB
    strands: int = 20000
    segments: int = 14


STYLES = {
    "short": Style(0.06, 0.10, 0.35, -0.02, (55, 38, 25)),
    "bob": Style(0.17, 0.25, 0.15, -0.085, (115, 55, 30)),
    "long": Style(0.34, 0.35, 0.1, -0.24, (190, 150, 85)),
}
SKULL_C = np.array([0.0, 0.02, -0.045])          # head ellipsoid in the model frame (metres)
SKULL_R = np.array([0.083, 0.125, 0.105])
CROWN = np.array([0.0, 0.14, -0.06])


def _area_sample(V, F, n, rng):
    a = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    t = rng.choice(len(F), n, p=a / a.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return (V[F[t]] * w[..., None]).sum(1)


@lru_cache(maxsize=None)
def strands(style: str, model: str = "neutral", seed: int = 3) -> np.ndarray:
    """[S, K + 1, 3] strand polylines in the model frame; NaN after a strand's cut (grown once per style:
    every view renders the same strands)."""
    st = STYLES[style]
    m = load_model(model)
    Vb = m.from_base(shaped_base(model))
    rng = np.random.default_rng(seed)
    roots = _area_sample(Vb, scalp_faces(), st.strands, rng)
    out = roots - SKULL_C
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    # combed away from the crown, along the scalp, lifted off it by the style's amount
    away = roots - CROWN
    away -= (away * out).sum(1, keepdims=True) * out
    away /= np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-9)
    d = away + st.lift * out + 0.1 * rng.standard_normal(out.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    K = st.segments
    step = st.length / K * (0.8 + 0.4 * rng.random(st.strands))
    P = np.full((st.strands, K + 1, 3), np.nan)
    P[:, 0] = roots
    alive = np.ones(st.strands, bool)
    for k in range(1, K + 1):
        d = d + st.gravity * np.array([0, -1.0, 0])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = P[:, k - 1] + step[:, None] * d
        # keep outside the skull ellipsoid, a few millimetres off it
        q = (p - SKULL_C) / (SKULL_R + 0.004)
        r = np.linalg.norm(q, axis=1)
        inside = r < 1
        p[inside] = SKULL_C + q[inside] / r[inside, None] * (SKULL_R + 0.004)
        fringe = (p[:, 2] > 0.0) & (p[:, 1] < 0.035)          # over the face: stop above the brows
        alive &= ~fringe & (p[:, 1] > st.cut_y) & ~np.isnan(P[:, k - 1, 0])
        P[alive, k] = p[alive]
    return P


def _view_camera():
    D = 10.0
    return Camera(2 * HS, 2 * HS, 2 * HPX * D), np.array([0.0, -CY, D])


def render_view(style: str, yaw: float, pitch: float, model: str = "neutral") -> np.ndarray:
    """One database image: HS x HS premultiplied RGBA uint8. Drawn at twice the size, then area-averaged."""
    st = STYLES[style]
    m = load_model(model)
    cam, off = _view_camera()
    R = rotation(yaw, pitch, 0.0)
    Vb = m.from_base(shaped_base(model))
    H = Vb @ R.T + off
    S = strands(style, model)
    C = S @ R.T + off
    a, b = C[:, :-1].reshape(-1, 3), C[:, 1:].reshape(-1, 3)
    ok = ~np.isnan(a[:, 0]) & ~np.isnan(b[:, 0])
    a, b = a[ok], b[ok]
    pa, pb = project(a, cam), project(b, cam)
    mid = (a + b) / 2
    pm = project(mid, cam)
    xi = np.clip(pm[:, 0].astype(int), 0, cam.width - 1)
    yi = np.clip(pm[:, 1].astype(int), 0, cam.height - 1)
    # a segment is drawn where it is in front of the head's own surface at its middle's pixel (the head's
    # depth only at those pixels: the whole z-buffer at this size would be most of a view's time)
    F = head_faces()
    tri, bary = surface_at(H, F, cam, xi, yi)
    zhead = np.where(tri >= 0, (H[F[np.maximum(tri, 0)], 2] * bary).sum(1), np.inf)
    vis = mid[:, 2] < zhead + 0.002
    tang = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1, keepdims=True), 1e-9)
    light = LIGHT                                  # the face's light (the clip's), in the camera's frame
    shade = 0.55 + 0.45 * np.sqrt(np.clip(1 - (tang @ light) ** 2, 0, 1))
    rng = np.random.default_rng(7)
    tint = np.repeat(0.85 + 0.3 * rng.random(len(S)), S.shape[1] - 1)[ok]
    col = np.clip(np.array(st.colour, float)[None] * (shade * tint)[:, None], 0, 255)
    rgb = np.zeros((cam.height, cam.width, 3), np.uint8)
    alpha = np.zeros((cam.height, cam.width), np.uint8)
    order = np.argsort(-mid[:, 2])
    order = order[vis[order]]
    sh = 4                                   # sub-pixel bits for cv2.line
    width = max(1, int(round(STRAND_M * 2 * HPX)))
    p0s, p1s = np.round(pa * (1 << sh)).astype(np.int64), np.round(pb * (1 << sh)).astype(np.int64)
    for p0, p1, c in zip(p0s[order].tolist(), p1s[order].tolist(), col[order].tolist()):
        cv2.line(rgb, p0, p1, c, width, cv2.LINE_AA, sh)
        cv2.line(alpha, p0, p1, 255, width, cv2.LINE_AA, sh)
    out = np.zeros((HS, HS, 4), np.uint8)
    out[..., :3] = cv2.resize(rgb, (HS, HS), interpolation=cv2.INTER_AREA)
    out[..., 3] = cv2.resize(alpha, (HS, HS), interpolation=cv2.INTER_AREA)
    out[..., :3] = np.minimum(out[..., :3], out[..., 3:])      # premultiplied: colour <= alpha
    return out


def database(style: str, model: str = "neutral", progress: bool = True) -> np.ndarray:
    """One style's views, [len(PITCHES), len(YAWS), HS, HS, 4], rendered once and cached; the cache file
    mapped read-only (a style is 107 MB, and a frame reads four of its views; a render worker maps the
    same file instead of being sent it)."""
    check_style(style)
    from cellsim.paths import code_key
    from . import model as model_mod, render as render_mod
    code = code_key(__file__, model_mod.__file__, render_mod.__file__)         # the code that grows and renders it
    h = hashlib.sha1(f"{code} {style} {STYLES[style]} {model} {HS} {HPX} {STRAND_M} {CY} {YAWS} {PITCHES}".encode())
    m = load_model(model)
    h.update(np.ascontiguousarray(m.from_base(shaped_base(model))).tobytes())   # the head the hair is grown on
    key = h.hexdigest()[:12]
    path = cache_dir() / "face" / f"hair-{style}-{key}.npy"
    if path.exists():
        return np.load(path, mmap_mode="r")      # mapped, not read: a run touches four views a frame
    jobs = [(p, y) for p in PITCHES for y in YAWS]
    it = jobs
    if progress:
        from tqdm import tqdm
        it = tqdm(jobs, desc=f"rendering the {style} hair views", unit="view", leave=False)
    imgs = np.zeros((len(PITCHES), len(YAWS), HS, HS, 4), np.uint8)
    for p, y in it:
        imgs[PITCHES.index(p), YAWS.index(y)] = render_view(style, y, p, model)
    with cache_file(path) as tmp:
        np.save(tmp, imgs)
    return np.load(path, mmap_mode="r")


# ----------------------------------------------------------------------------- per frame
def nearest_views(yaw: float, pitch: float) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The four database views around (yaw, pitch) as (pitch index, yaw index), bilinear weights."""
    def bracket(v, grid):
        g = np.asarray(grid)
        v = float(np.clip(v, g[0], g[-1]))
        i = int(np.clip(np.searchsorted(g, v) - 1, 0, len(g) - 2))
        return i, (v - g[i]) / (g[i + 1] - g[i])
    yi, fy = bracket(yaw, YAWS)
    pi, fp = bracket(pitch, PITCHES)
    views = [(pi, yi), (pi, yi + 1), (pi + 1, yi), (pi + 1, yi + 1)]
    w = np.array([(1 - fp) * (1 - fy), (1 - fp) * fy, fp * (1 - fy), fp * fy], np.float32)
    return views, w


def placement(R: np.ndarray, t: np.ndarray, cam: Camera) -> np.ndarray:
    """The 2 x 3 inverse map, frame pixel -> hair image pixel, of the tracked head's roll, scale, place."""
    _, _, roll = angles(R)
    o = project(t[None], cam)[0]
    k = HPX * t[2] / cam.focal                # hair pixels per frame pixel
    c, s = np.cos(np.radians(roll)), np.sin(np.radians(roll))
    # R = C Rz(roll) Rx Ry = Rz(-roll) rotation(yaw, pitch, 0): camera coordinates are the view's turned
    # by -roll about the optical axis, so a frame offset turns back by +roll; the model's origin is at
    # hair pixel (HS / 2, HS / 2 - CY HPX)
    Rm = np.array([[c, -s], [s, c]]) * k
    A = np.zeros((2, 3))
    A[:, :2] = Rm
    A[:, 2] = -Rm @ o + np.array([HS / 2, HS / 2 - CY * HPX])
    return A


COVER_BLOCK = 16              # texels a side of a block of the views' hair cover


_DERIVED: list = []           # what is made once per database array: (array, {what: value}), the last few


def _derived(db: np.ndarray) -> dict:
    """The things made once from a database array (its levels, its cover), kept while it is in use."""
    for arr, made in _DERIVED:
        if arr is db:
            return made
    _DERIVED.append((db, {}))
    del _DERIVED[:-6]
    return _DERIVED[-1][1]


def cover_blocks(db_style: np.ndarray) -> np.ndarray:
    """Which COVER_BLOCK x COVER_BLOCK texel blocks of each view hold hair (alpha > 0): bool [P, Y, S / B,
    S / B] for views S texels a side, made once per database (the PPE keeps it beside the views)."""
    made = _derived(db_style)
    if "cover" not in made:
        P, Y, S = db_style.shape[:3]
        n = S // COVER_BLOCK
        made["cover"] = (db_style[..., 3] > 0).reshape(P, Y, n, COVER_BLOCK, n, COVER_BLOCK).any(axis=(3, 5))
    return made["cover"]


# Mipmap levels for a head far from the camera: level L is the database at 1 / 2^L of its resolution
# (each view area-averaged; premultiplied colour averages correctly). A frame tile samples a box of texels
# that grows with the texels a pixel covers; at level 0 past about 1.7 texels a pixel two tiles' boxes of
# four views no longer fit a local store at every roll (docs/FACE.md), and sampling the full-resolution
# views that sparsely would skip texels (aliasing). A frame takes the first level at which a pixel covers
# at most MIP_MAX texels.
MIP_MAX = 1.5
MIP_LEVELS = 4                # 640, 320, 160 and 80 texels a side


def mip_level(A: np.ndarray) -> int:
    """The database level a frame's hair takes: the first with at most MIP_MAX texels a frame pixel."""
    det = float(A[0, 0]) * float(A[1, 1]) - float(A[0, 1]) * float(A[1, 0])
    k = float(np.sqrt(abs(det)))
    L = 0
    while k / 2 ** L > MIP_MAX and L < MIP_LEVELS - 1:
        L += 1
    return L


def level(db_style: np.ndarray, L: int) -> np.ndarray:
    """Level ``L`` of a style's database, [P, Y, HS >> L, HS >> L, 4] (made once, from the level above)."""
    levels = _derived(db_style).setdefault("levels", [db_style])
    while len(levels) <= L:
        prev = levels[-1]
        P, Y, S = prev.shape[:3]
        nxt = np.empty((P, Y, S // 2, S // 2, 4), np.uint8)
        for pi in range(P):
            for yi in range(Y):
                nxt[pi, yi] = cv2.resize(prev[pi, yi], (S // 2, S // 2), interpolation=cv2.INTER_AREA)
        nxt.setflags(write=False)            # a cache: read-only, so a run's arena may keep its views (Arena)
        levels.append(nxt)
    return levels[L]


def footprint(A: np.ndarray, cam: Camera, box=(0, 0, HS, HS)) -> tuple[int, int, int, int]:
    """Frame box (x0, y0, w, h) the hair image's ``box`` lands in; x0 and w multiples of 4 pixels. The
    box's corners go back through the affine inverse in closed form, operation for operation as the
    PPE's HAIRTILES (``kernels/host.cl`` fn 28) takes them."""
    (a00, a01, a02), (a10, a11, a12) = (tuple(float(v) for v in row) for row in A)
    bx0, by0, bx1, by1 = box
    if bx1 <= bx0 or by1 <= by0:
        return 0, 0, 0, 0
    det = a00 * a11 - a01 * a10
    i00, i01, i10, i11 = a11 / det, -a01 / det, -a10 / det, a00 / det
    t0, t1 = -(i00 * a02 + i01 * a12), -(i10 * a02 + i11 * a12)
    xs = [i00 * x + i01 * y + t0 for y in (by0, by1) for x in (bx0, bx1)]
    ys = [i10 * x + i11 * y + t1 for y in (by0, by1) for x in (bx0, bx1)]
    x0 = max(0, int(np.floor(min(xs))) // 4 * 4)
    y0 = max(0, int(np.floor(min(ys))))
    x1 = min(cam.width, -(-int(np.ceil(max(xs))) // 4) * 4)
    y1 = min(cam.height, int(np.ceil(max(ys))))
    return x0, y0, max(0, x1 - x0), max(0, y1 - y0)


def hair_tiles(A: np.ndarray, cam: Camera, cover: np.ndarray, ft: int,
               S: int = HS) -> tuple[np.ndarray, np.ndarray, int]:
    """The frame tiles that can sample hair, and the texel box each one samples: (tiles [n, 2] as tile x,
    y, row by row; boxes [n, 4] as x0, y0, x1, y1; how many tiles were tested, those of the cover's
    footprint). ``cover``: the four views' union of ``cover_blocks``.
    A tile's pixel centres map (affinely) into a box bounded by its corners' images, widened by a texel
    for the bilinear sample's neighbour and another for float rounding, clipped to the image, its columns
    widened to whole quadwords (4 texels). A tile whose box holds no block with hair samples only clear
    texels, which leave its pixels as they were, and is left out. ``S``: the views' side in texels."""
    B = COVER_BLOCK
    ys, xs = np.nonzero(cover)
    if not len(ys):
        return np.zeros((0, 2), np.int64), np.zeros((0, 4), np.int64), 0
    x0, y0, bw, bh = footprint(A, cam, (max(0, xs.min() * B - 1), max(0, ys.min() * B - 1),
                                        min(S, (xs.max() + 1) * B + 1), min(S, (ys.max() + 1) * B + 1)))
    if bw == 0 or bh == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 4), np.int64), 0
    ty, tx = np.mgrid[y0 // ft:(y0 + bh - 1) // ft + 1, x0 // ft:(x0 + bw - 1) // ft + 1]
    tiles = np.stack([tx.ravel(), ty.ravel()], 1).astype(np.int64)
    x = tiles[:, 0:1] * ft + np.array([0.5, ft - 0.5, 0.5, ft - 0.5])
    y = tiles[:, 1:2] * ft + np.array([0.5, 0.5, ft - 0.5, ft - 0.5])
    hx = A[0, 0] * x + A[0, 1] * y + A[0, 2] - 0.5
    hy = A[1, 0] * x + A[1, 1] * y + A[1, 2] - 0.5
    bx0 = np.clip(np.floor(hx.min(1)).astype(np.int64) - 1, 0, S) // 4 * 4
    bx1 = -(-np.clip(np.floor(hx.max(1)).astype(np.int64) + 3, 0, S) // 4) * 4
    by0 = np.clip(np.floor(hy.min(1)).astype(np.int64) - 1, 0, S)
    by1 = np.clip(np.floor(hy.max(1)).astype(np.int64) + 3, 0, S)
    n = S // B
    sat = np.zeros((n + 1, n + 1), np.int32)
    sat[1:, 1:] = cover.astype(np.int32).cumsum(0).cumsum(1)
    c0, c1 = bx0 // B, np.minimum(n, -(-bx1 // B))
    r0, r1 = by0 // B, np.minimum(n, -(-by1 // B))
    ok = (bx1 > bx0) & (by1 > by0)
    ok &= (sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]) > 0
    return tiles[ok], np.stack([bx0, by0, bx1, by1], 1)[ok], len(tiles)


DESC = 32                     # a tile's descriptor: int4 (x0, y0, w, h) of its pixels, int4 (x0, y0, w, h) of its box


def hair_params(w, A: np.ndarray, S: int = HS) -> np.ndarray:
    """The hair tasks' parameters: the four views' weights, the placement's six floats, the views' side S
    (int)."""
    params = np.zeros(12, np.float32)
    params[:len(w)] = w
    params[4:10] = A.ravel()
    params.view(np.int32)[10] = S
    return params


def hair_footprint(db_style: np.ndarray | None, views, A: np.ndarray, cam: Camera,
                   cover: np.ndarray | None = None) -> tuple[int, np.ndarray, np.ndarray, int]:
    """Where the hair at placement ``A`` lands: the database level the frame takes (``mip_level``), and
    at that level the frame tiles that can sample hair and their texel boxes (``hair_tiles``): (level,
    tiles, boxes, tiles tested). ``cover``: the four views' union of ``cover_blocks`` at that level (from
    ``db_style`` when not given). Needs only the pose, so the face app makes it in the tracker's
    process."""
    from .makeup import FT
    L = mip_level(A)
    if cover is None:
        cb = cover_blocks(level(db_style, L))
        cover = np.zeros(cb.shape[2:], bool)
        for pi, yi in views:
            cover |= cb[pi, yi]
    return (L, *hair_tiles(A / 2 ** L, cam, cover, FT, HS >> L))


def hair_graph(m: Machine, frame_tiles: np.ndarray | None, db_style: np.ndarray | None, views, w, A: np.ndarray,
               cam: Camera, name: str = "hair", cover: np.ndarray | None = None, footprint: tuple | None = None):
    """Blend four database views and composite the blend over the frame (``makeup.to_tiles`` layout), tile
    by tile: returns (graph, frame region). ``db_style``: [P, Y, HS, HS, 4], level 0; the frame takes the
    level ``mip_level(A)`` of it. ``cover``: where those four views hold hair at that level (the union of
    their ``cover_blocks``; from ``db_style`` when not given). ``footprint``: ``hair_footprint``'s, when
    the caller has it.

    Per frame tile that can sample hair (``hair_tiles``), an SPE gets by one DMA list the tile's
    descriptor, its pixels, and the rows of the tile's texel box from each of the four views; blends the
    box (``hair.cl`` fn 0) and composites the tile from it (fn 1); puts the pixels back. At screen
    resolution a blended view (1.6 MB) is far larger than a local store, and a tile samples only a box of
    about its own size; a texel where two tiles' boxes overlap is blended by both. The tiles are dealt out
    as runs of consecutive tiles, so that what a task declares is one slice of the frame per row of tiles.
    The rest of the frame is untouched."""
    from .makeup import FT
    W, H = cam.width, cam.height
    L, tiles, boxes, tested = footprint if footprint is not None else hair_footprint(db_style, views, A, cam, cover)
    S = HS >> L                                # the level's side, texels
    A = A / 2 ** L                             # frame pixel -> the level's texel
    db = None if db_style is None else level(db_style, L)
    img = S * S * 4
    g = TaskGraph(m, name)
    fr = g.region("frame", frame_tiles, nbytes=4 * W * H)
    # the four views, each where the database holds it in main memory (a region each: the graph reads no
    # other view, so a frame's functional run moves 6.6 MB instead of the whole style's 107 MB); laid out
    # first, so that a frame's views sit where the frame before's did (a kept arena keeps them)
    vrs = [g.region(f"hair view {pi} {yi}", None if db is None else db[pi, yi].reshape(-1), nbytes=img)
           for pi, yi in views]
    # the PPE's part: the views, weights, placement and level at the pose (host.cl fn 26), the four views'
    # hair cover at that level as a summed-area table (fn 27), the tiles that can sample hair (fn 28)
    nb = (S // COVER_BLOCK) ** 2
    cov = g.region("hair cover", nbytes=4 * nb)
    dr = g.region("tiles", nbytes=max(16, DESC * len(tiles)))
    g.ppe_step(f"{name} place and tiles", None, reads=[cov], writes=[dr],
               calls=[HostCall("host", 26, 1, hair_bytes(26, 1)), HostCall("host", 27, nb, hair_bytes(27, nb)),
                      HostCall("host", 28, tested, hair_bytes(28, tested, blocks=nb))])
    if not len(tiles):
        return g, fr
    bw, bh = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    desc = np.concatenate([tiles * FT, np.full((len(tiles), 2), FT), boxes[:, :2], bw[:, None], bh[:, None]],
                          1).astype(np.int32)
    g.set_data(dr, desc)
    params = hair_params(w, A, S)
    K = len(views)
    esz = m.mfc.list_element_bytes
    spes = m.spe.count
    tile_b = FT * FT * 4
    box_b = bw * bh * 4
    per = -(-len(tiles) // spes)
    offs = (tiles[:, 1] * (W // FT) + tiles[:, 0]) * tile_b          # each tile's bytes in the frame
    # the tasks' plans and buffers first (task s takes tiles lo..hi), then every task's work as arrays at once
    plans, spans, bufs, lists, blended = [], [], [], [], []
    for s in range(spes):
        lo, hi = s * per, min(len(tiles), (s + 1) * per)
        if lo >= hi:
            break
        p = g.plan(f"hair{s}")
        mine_b, mine_h = box_b[lo:hi], bh[lo:hi]
        try:
            bufs.append(tuple(p.ls.alloc(f"tile{k}", DESC + tile_b + K * int(mine_b.max())) for k in range(2)))
            blended.append(p.ls.alloc("blended", int(mine_b.max())))
            lists.append(tuple(p.ls.alloc(f"list{k}", esz * (2 + K * int(mine_h.max())), align=8) for k in range(2)))
        except LocalStoreOverflow as e:
            raise LocalStoreOverflow(
                f"{e}: a frame tile samples a box of up to {int(bw[lo:hi].max())} x {int(mine_h.max())} texels "
                f"of each of {K} hair views (level {L} of the hair database, {S} texels a side) beside two "
                f"tiles' pixels") from None
        plans.append(p)
        spans.append((lo, hi))
    T = spans[-1][1]
    # per tile: its descriptor, its pixels, then each view's rows of its box, by one list
    rows = np.repeat(bh, K)                                          # per (tile, view)
    nel = 2 + K * bh
    item = np.repeat(np.arange(T), nel)
    first = np.cumsum(nel) - nel
    which = np.zeros(int(nel.sum()), np.int64)
    which[first], which[first + 1] = 0, 1
    offsets = np.zeros(len(which), np.int64)
    sizes = np.zeros(len(which), np.int64)
    offsets[first], sizes[first] = DESC * np.arange(T), DESC
    offsets[first + 1], sizes[first + 1] = offs, tile_b
    rest = np.ones(len(which), bool)
    rest[first], rest[first + 1] = False, False
    t_of = np.repeat(np.arange(T), K * bh)                          # each row element's tile
    v_of = np.repeat(np.tile(np.arange(K), T), rows)                 # and view
    r_in = np.arange(len(t_of)) - np.repeat(np.cumsum(rows) - rows, rows)
    which[rest] = 2 + v_of
    offsets[rest] = (boxes[t_of, 1] + r_in) * (S * 4) + boxes[t_of, 0] * 4
    sizes[rest] = bw[t_of] * 4
    gather = Gather((dr, fr, *vrs), item, which, offsets, sizes)
    k = np.arange(T)
    counts = [hi - lo for lo, hi in spans]
    par = item_numbers(counts) % 2                                   # the tile's buffer in its task
    scatter = Scatter(fr, bufs, k, par, np.full(T, DESC), offs, np.full(T, tile_b))
    # per tile: the blend of its box (fn 0) into ``blended``, then the composite of its pixels (fn 1)
    two = np.repeat(k, 2)
    f1 = np.tile([0, 1], T)
    bb = np.repeat(box_b, 2)
    p2 = np.repeat(par, 2)
    to_blend = np.array([[b.offset - x.offset for x in bb_] for bb_, b in zip(bufs, blended)], np.int64)
    computes = Computes(T, tuple((*bb_, b) for bb_, b in zip(bufs, blended)), two, f1, p2, np.where(f1 == 0, 2, p2),
                        np.where(f1 == 0, K * bb, DESC + tile_b), dst_size=np.where(f1 == 0, bb, DESC + tile_b),
                        units=np.where(f1 == 0, bb // 4, FT * FT),
                        arg=np.where(f1 == 0, K, to_blend[two // per, p2]),
                        src_off=np.where(f1 == 0, DESC + tile_b, 0), names=("blend", "composite"), name=f1)
    pipelines(plans, counts, bufs, lists, gather, computes, scatter)
    specs = []
    for s, (p, (lo, hi)) in enumerate(zip(plans, spans)):
        p.wait_all()
        # the frame slices touched: consecutive tiles of a row are consecutive in the tile-major frame
        o = offs[lo:hi]
        cut = np.nonzero(np.diff(o) != tile_b)[0] + 1
        own = [fr.slice(int(r[0]), int(r[-1] - r[0]) + tile_b) for r in np.split(o, cut)]
        specs.append(dict(name=f"hair{s}", kernel="hair", plan=p, reads=[*own, *vrs, dr], writes=own, params=params))
    g.spe_tasks(specs)
    return g, fr


def apply_hair(m: Machine, frame_rgba: np.ndarray, db_style: np.ndarray, R, t, cam: Camera, device=None,
               variant: str = "spu"):
    """Blend and composite on the runtime (PoCL): (frame RGBA with hair, the graph that ran).
    ``variant``: the build of the kernels that runs (``cellsim.runtime.ocl.VARIANTS``)."""
    from .makeup import from_tiles, to_tiles
    tiles, g = apply_hair_tiles(m, to_tiles(frame_rgba), db_style, R, t, cam, device, variant)
    return from_tiles(tiles, cam.width, cam.height), g


class HairPlace(NamedTuple):
    """Where a head pose takes the hair: the four database views and their weights, and the placement."""
    views: list
    weights: np.ndarray
    A: np.ndarray


def hair_place(R, t, cam: Camera) -> HairPlace:
    yaw, pitch, _ = angles(R)
    return HairPlace(*nearest_views(yaw, pitch), placement(R, t, cam))


def apply_hair_tiles(m: Machine, frame_tiles: np.ndarray, db_style: np.ndarray, R, t, cam: Camera,
                     device=None, variant: str = "spu", place: HairPlace | None = None,
                     footprint: tuple | None = None, arena=None):
    """``apply_hair`` on a frame in the tile-major RGBA layout (``makeup.to_tiles``), returned in it, with
    the graph. ``place``: ``hair_place(R, t, cam)``, and ``footprint``: ``hair_footprint`` at it, when the
    caller has them already. ``arena``: a ``runtime.Arena`` kept between frames, so that the database
    views a frame shares with the frame before are not copied again (the frame returned is then a view
    of it, valid until the next call with that arena)."""
    from cellsim.runtime import run_functional
    views, w, A = place or hair_place(R, t, cam)
    g, fr = hair_graph(m, frame_tiles, db_style, views, w, A, cam, footprint=footprint)
    return run_functional(g, device, variant=variant, arena=arena).read(fr, np.uint8), g


# ----------------------------------------------------------------------------- numpy reference
def blend_reference(db_style: np.ndarray, views, w) -> np.ndarray:
    """``hair.cl`` fn 0 in numpy, the same float32 operations in the same order: the densest covering
    view's alpha, faded below half the weight, and the views' weighted mean colour at that alpha."""
    f32 = np.float32
    S = db_style.shape[2]
    acc = np.zeros((S, S, 4), f32)
    cover = np.zeros((S, S), f32)
    amax = np.zeros((S, S), f32)
    for (pi, yi), wj in zip(views, np.asarray(w, f32)):
        v = db_style[pi, yi]
        acc = acc + v.astype(f32) * wj
        c = (v[..., 3] > 0) & (wj > 0)
        cover = np.where(c, cover + wj, cover)
        amax = np.where(c, np.maximum(amax, v[..., 3].astype(f32)), amax)
    alpha = amax * np.minimum(f32(1), cover / f32(0.5))
    has = acc[..., 3] > 0
    o = np.zeros((S, S, 4), f32)
    o[has, :3] = acc[has, :3] / acc[has, 3:] * alpha[has, None]
    o[has, 3] = alpha[has]
    return np.clip(o + f32(0.5), 0, 255).astype(np.uint8)


def composite_reference(frame_rgba: np.ndarray, hair: np.ndarray, A: np.ndarray, cam: Camera) -> np.ndarray:
    """Every frame pixel the whole hair image (S x S, ``A`` mapping to its texels) covers (a clear hair pixel
    leaves the frame as it was)."""
    f32 = np.float32
    out = frame_rgba.copy()
    S = hair.shape[0]
    x0, y0, bw, bh = footprint(A, cam, (0, 0, S, S))
    if not bw or not bh:
        return out
    a = A.astype(f32)
    fx = (np.arange(x0, x0 + bw, dtype=f32) + f32(0.5))[None, :]
    fy = (np.arange(y0, y0 + bh, dtype=f32) + f32(0.5))[:, None]
    hx = a[0, 0] * fx + a[0, 1] * fy + a[0, 2] - f32(0.5)
    hy = a[1, 0] * fx + a[1, 1] * fy + a[1, 2] - f32(0.5)
    lim = f32(S - 1)
    ok = (hx >= 0) & (hy >= 0) & (hx <= lim) & (hy <= lim)
    c = bilinear_rgba(hair, hx[ok], hy[ok])
    one = f32(1)
    al = (c[:, 3] / f32(255))[:, None]
    sub = out[y0:y0 + bh, x0:x0 + bw]
    f = sub[ok][:, :3].astype(f32)
    o = f * (one - al) + c[:, :3] + f32(0.5)
    vals = sub[ok]
    vals[:, :3] = np.clip(o, 0, 255).astype(np.uint8)
    sub[ok] = vals
    return out


def check_style(style: str) -> str:
    if style not in STYLES:
        raise CellsimError(f"no hairstyle {style!r}: one of {', '.join(STYLES)}")
    return style

