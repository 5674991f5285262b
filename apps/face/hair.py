"""Hairstyle simulation by image-based rendering: a database of hairstyles rendered from hair geometry in
several directions, the views nearest the tracked head orientation blended on the SPEs, and the blend
composited onto the frame on the SPEs (``kernels/hair.cl``).

* **Geometry** (``strands``): strands rooted on MakeHuman's hair-helper cap (the scalp), area-uniform,
  combed away from the crown along the scalp and lifted off it by the style's amount, grown segment by
  segment under the style's gravity, kept outside an ellipsoid around the skull, a fringe stopped above
  the eyebrows, ends cut at the style's length.
  Styles (``STYLES``): ``short``, ``bob``, ``long``.
* **Database** (``database``): each style seen from yaws ``YAWS`` and pitches ``PITCHES`` (21 views) as
  HS x HS premultiplied RGBA images, HPX pixels per metre, centred ``CY`` below the eyes. Strand segments
  are drawn far to near (anti-aliased lines at twice the resolution, then area-averaged), each only where
  it is in front of the head's own surface (z-buffered against the whole head mesh), so the head hides
  the hair behind it; the head itself stays transparent. Cached under ``~/.cache/cellsim/face/``.
* **Blend** (phase ``hair blend``): the four views around the tracked (yaw, pitch), bilinear weights.
  SPE tasks take bands of rows; each fetches the four images' rows in chunks, double-buffered, so the
  database transfer overlaps the blending, and puts the blended rows.
* **Composite** (phase ``hair composite``): the blend, placed by the tracked head's roll, scale and
  position (an in-plane similarity: yaw and pitch are in the views), over the frame. SPE tasks take the
  32 x 32 frame tiles the hair covers in turn, double-buffered, with the blended image resident in the
  local store.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from cellsim.paths import cache_dir, cache_file
from cellsim.errors import CellsimError
from cellsim.graph import TaskGraph
from cellsim.machine import Machine
from cellsim.plan import Gather, Scatter

from .model import head_faces, load_model, scalp_faces, shaped_base
from .render import LIGHT, Camera, angles, bilinear_rgba, project, rasterise, rotation

HS = 128                      # database image side, pixels
HPX = 300.0                   # pixels per metre in the database images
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
    strands: int = 2500
    segments: int = 14


STYLES = {
    "short": Style(0.06, 0.10, 0.35, -0.02, (55, 38, 25), strands=4000),
    "bob": Style(0.17, 0.25, 0.15, -0.085, (115, 55, 30), strands=4000),
    "long": Style(0.34, 0.35, 0.1, -0.24, (190, 150, 85), strands=4000),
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
    """One database image: HS x HS premultiplied RGBA uint8."""
    st = STYLES[style]
    m = load_model(model)
    cam, off = _view_camera()
    R = rotation(yaw, pitch, 0.0)
    Vb = m.from_base(shaped_base(model))
    H = Vb @ R.T + off
    tri, bary = rasterise(H, head_faces(), cam)
    zbuf = np.full(tri.shape, np.inf)
    hit = tri >= 0
    zbuf[hit] = (H[head_faces()[tri[hit]], 2] * bary[hit]).sum(1)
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
    vis = mid[:, 2] < zbuf[yi, xi] + 0.002
    tang = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1, keepdims=True), 1e-9)
    light = LIGHT                                  # the face's light (the clip's), in the camera's frame
    shade = 0.55 + 0.45 * np.sqrt(np.clip(1 - (tang @ light) ** 2, 0, 1))
    rng = np.random.default_rng(7)
    tint = np.repeat(0.85 + 0.3 * rng.random(len(S)), S.shape[1] - 1)[ok]
    col = np.clip(np.array(st.colour, float)[None] * (shade * tint)[:, None], 0, 255)
    rgb = np.zeros((cam.height, cam.width, 3), np.uint8)
    alpha = np.zeros((cam.height, cam.width), np.uint8)
    order = np.argsort(-mid[:, 2])
    sh = 4                                   # sub-pixel bits for cv2.line
    for i in order[vis[order]]:
        p0 = tuple(int(v) for v in np.round(pa[i] * (1 << sh)))
        p1 = tuple(int(v) for v in np.round(pb[i] * (1 << sh)))
        cv2.line(rgb, p0, p1, tuple(float(c) for c in col[i]), 2, cv2.LINE_AA, sh)
        cv2.line(alpha, p0, p1, 255, 2, cv2.LINE_AA, sh)
    out = np.zeros((HS, HS, 4), np.uint8)
    out[..., :3] = cv2.resize(rgb, (HS, HS), interpolation=cv2.INTER_AREA)
    out[..., 3] = cv2.resize(alpha, (HS, HS), interpolation=cv2.INTER_AREA)
    out[..., :3] = np.minimum(out[..., :3], out[..., 3:])      # premultiplied: colour <= alpha
    return out


def database(style: str, model: str = "neutral", progress: bool = True) -> np.ndarray:
    """One style's views, [len(PITCHES), len(YAWS), HS, HS, 4], rendered once and cached."""
    check_style(style)
    from cellsim.paths import code_key
    from . import model as model_mod, render as render_mod
    code = code_key(__file__, model_mod.__file__, render_mod.__file__)         # the code that grows and renders it
    h = hashlib.sha1(f"{code} {style} {STYLES[style]} {model} {HS} {HPX} {CY} {YAWS} {PITCHES}".encode())
    m = load_model(model)
    h.update(np.ascontiguousarray(m.from_base(shaped_base(model))).tobytes())   # the head the hair is grown on
    key = h.hexdigest()[:12]
    path = cache_dir() / "face" / f"hair-{style}-{key}.npy"
    if path.exists():
        return np.load(path)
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
    return imgs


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


def hair_cover(db_style: np.ndarray, views) -> np.ndarray:
    """Where any of ``views`` has hair (alpha > 0): bool [HS, HS] (the PPE keeps these per view)."""
    a = np.zeros((HS, HS), bool)
    for pi, yi in views:
        a |= db_style[pi, yi, ..., 3] > 0
    return a


def hair_box(db_style: np.ndarray, views, cover: np.ndarray | None = None) -> tuple[int, int, int, int]:
    """The hair-image box (x0, y0, x1, y1) outside which all of ``views`` are clear: the union of their
    alpha's bounding boxes, one pixel wider for the bilinear sample."""
    a = hair_cover(db_style, views) if cover is None else cover
    if not a.any():
        return 0, 0, 0, 0
    ys, xs = np.nonzero(a)
    return max(0, xs.min() - 1), max(0, ys.min() - 1), min(HS, xs.max() + 2), min(HS, ys.max() + 2)


def _tiles_with_hair(tiles: np.ndarray, A: np.ndarray, cover: np.ndarray, ft: int) -> np.ndarray:
    """Which frame tiles ([n, 2] tile x, y) can sample a texel where ``cover`` has hair: each tile's pixel
    centres map (affinely) into a hair box bounded by its corners', widened by a texel for the bilinear
    sample and another for float rounding; a tile whose box is clear samples only clear texels (all
    bytes zero), which leave its pixels as they were."""
    if not len(tiles):
        return np.zeros(0, bool)
    sat = np.zeros((HS + 1, HS + 1), np.int32)
    sat[1:, 1:] = cover.astype(np.int32).cumsum(0).cumsum(1)
    x = tiles[:, 0:1] * ft + np.array([0.5, ft - 0.5, 0.5, ft - 0.5])
    y = tiles[:, 1:2] * ft + np.array([0.5, 0.5, ft - 0.5, ft - 0.5])
    hx = A[0, 0] * x + A[0, 1] * y + A[0, 2] - 0.5
    hy = A[1, 0] * x + A[1, 1] * y + A[1, 2] - 0.5
    x0 = np.clip(np.floor(hx.min(1)).astype(int) - 1, 0, HS)
    x1 = np.clip(np.floor(hx.max(1)).astype(int) + 3, 0, HS)
    y0 = np.clip(np.floor(hy.min(1)).astype(int) - 1, 0, HS)
    y1 = np.clip(np.floor(hy.max(1)).astype(int) + 3, 0, HS)
    return (sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]) > 0


def footprint(A: np.ndarray, cam: Camera, box=(0, 0, HS, HS)) -> tuple[int, int, int, int]:
    """Frame box (x0, y0, w, h) the hair image's ``box`` lands in; x0 and w multiples of 4 pixels."""
    M = np.vstack([A, [0, 0, 1]])
    inv = np.linalg.inv(M)
    bx0, by0, bx1, by1 = box
    if bx1 <= bx0 or by1 <= by0:
        return 0, 0, 0, 0
    corners = np.array([[bx0, by0, 1], [bx1, by0, 1], [bx0, by1, 1], [bx1, by1, 1]], float) @ inv[:2].T
    x0 = max(0, int(np.floor(corners[:, 0].min())) // 4 * 4)
    y0 = max(0, int(np.floor(corners[:, 1].min())))
    x1 = min(cam.width, -(-int(np.ceil(corners[:, 0].max())) // 4) * 4)
    y1 = min(cam.height, int(np.ceil(corners[:, 1].max())))
    return x0, y0, max(0, x1 - x0), max(0, y1 - y0)


BLEND_ROWS = 4                # rows of each view a chunk


def _blend_params(w) -> np.ndarray:
    """The blend tasks' parameters: the views' weights, four floats."""
    params = np.zeros(4, np.float32)
    params[:len(w)] = w
    return params


def blend_graph(m: Machine, db: np.ndarray | None, views, w, name: str = "hair blend"):
    """Blend four views of one style (db: [P, Y, HS, HS, 4]); returns (graph, blended region)."""
    g = TaskGraph(m, name)
    img = HS * HS * 4
    nviews = len(PITCHES) * len(YAWS)
    src = g.region("hair database", db.reshape(-1) if db is not None else None, nbytes=nviews * img)
    out = g.region("hair blended", nbytes=img)
    params = _blend_params(w)
    row = HS * 4
    chunks = [(r, min(BLEND_ROWS, HS - r)) for r in range(0, HS, BLEND_ROWS)]
    spes = m.spe.count
    K = len(views)
    for s in range(spes):
        mine = chunks[s::spes]
        if not mine:
            break
        p = g.plan(f"hairblend{s}")
        ins = [p.ls.alloc(f"in{k}", K * BLEND_ROWS * row) for k in range(2)]
        outs = [p.ls.alloc(f"out{k}", BLEND_ROWS * row) for k in range(2)]

        def fetch(i):
            r, n = mine[i]
            for j, (pi, yi) in enumerate(views):
                base = (pi * len(YAWS) + yi) * img
                p.get(ins[i % 2], src, n * row, 1 + i % 2, buf_off=j * n * row, src_off=base + r * row)

        def step(i):
            r, n = mine[i]
            p.compute(0, ins[i % 2], outs[i % 2], K * n * row, dst_size=n * row, units=n * HS, arg=K, name="blend")
            p.put(outs[i % 2], out, n * row, 3 + i % 2, dst_off=r * row)
        p.double_buffered(len(mine), fetch, step)
        p.wait_all()
        g.spe_task(f"hairblend{s}", "hair", p, reads=[src], writes=[out.slice(r * row, n * row) for r, n in mine],
                   params=params)
    return g, out


def composite_graph(m: Machine, frame_tiles: np.ndarray | None, hair: np.ndarray | None, A: np.ndarray,
                    cam: Camera, box=(0, 0, HS, HS), name: str = "hair composite", cover: np.ndarray | None = None):
    """Composite the blended hair (HS x HS x 4) over the frame (``makeup.to_tiles`` layout); returns
    (graph, frame region). Tasks take the frame tiles that the hair image's ``box`` (``hair_box``: where
    any blended view has hair) lands on, a run of consecutive tiles each; with ``cover`` (``hair_cover``)
    only those of them that can sample a texel with hair. The rest of the frame is untouched."""
    from .makeup import FT
    W, H = cam.width, cam.height
    x0, y0, bw, bh = footprint(A, cam, box)
    g = TaskGraph(m, name)
    fr = g.region("frame", frame_tiles, nbytes=4 * W * H)
    hr = g.region("hair blended", hair.reshape(-1) if hair is not None else None, nbytes=HS * HS * 4)
    if bw == 0 or bh == 0:
        return g, fr
    ty, tx = np.mgrid[y0 // FT:(y0 + bh - 1) // FT + 1, x0 // FT:(x0 + bw - 1) // FT + 1]
    tiles = np.stack([tx.ravel(), ty.ravel()], 1).astype(np.int64)      # (tile x, tile y), row by row
    if cover is not None:                      # only the tiles that can sample hair (``hair_cover``)
        tiles = tiles[_tiles_with_hair(tiles, A, cover, FT)]
        if not len(tiles):
            return g, fr
    desc = np.concatenate([tiles * FT, np.full((len(tiles), 2), FT)], 1).astype(np.int32)
    dr = g.region("tiles", desc.view(np.uint8).reshape(-1))
    params = np.zeros(8, np.float32)
    params[:6] = A.ravel()
    params = params.view(np.int32)
    params[6] = HS
    params = params.view(np.float32)
    esz = m.mfc.list_element_bytes
    spes = m.spe.count
    tile_b = FT * FT * 4
    per = -(-len(tiles) // spes)
    offs = (tiles[:, 1] * (W // FT) + tiles[:, 0]) * tile_b          # each tile's bytes in the frame
    for s in range(spes):
        # a run of consecutive tiles each (the work per tile is the same), so that what a task declares is
        # one slice of the frame per row of tiles it touches
        lo, hi = s * per, min(len(tiles), (s + 1) * per)
        if lo >= hi:
            break
        n = hi - lo
        p = g.plan(f"haircomp{s}")
        hb = p.ls.alloc("hair", HS * HS * 4)
        p.get_span(hb, hr, HS * HS * 4, 0)
        bufs = [p.ls.alloc(f"tile{k}", 16 + tile_b) for k in range(2)]
        lists = [p.ls.alloc(f"list{k}", esz * 2, align=8) for k in range(2)]
        p.wait(0)
        # per tile: its descriptor and its pixels by one list; composited in place; its pixels put back
        item = np.arange(n)
        o = offs[lo:hi]
        gather = Gather((dr, fr), np.repeat(item, 2), np.tile([0, 1], n),
                        np.stack([16 * np.arange(lo, hi), o], 1).ravel(), np.tile([16, tile_b], n))
        scatter = Scatter(fr, tuple(bufs), item, item % 2, np.full(n, 16), o, np.full(n, tile_b))
        computes = [[dict(fn=1, src=bufs[i % 2], dst=bufs[i % 2], size=16 + tile_b, units=FT * FT,
                          arg=hb.offset - bufs[i % 2].offset, name="composite")] for i in range(n)]
        p.pipeline(bufs, lists, gather, computes, scatter)
        p.wait_all()
        # the frame slices touched: consecutive tiles of a row are consecutive in the tile-major frame
        cut = np.nonzero(np.diff(o) != tile_b)[0] + 1
        own = [fr.slice(int(r[0]), int(r[-1] - r[0]) + tile_b) for r in np.split(o, cut)]
        g.spe_task(f"haircomp{s}", "hair", p, reads=[*own, hr, dr], writes=own, params=params)
    return g, fr


_BLENDS: list = []            # the last few blend graphs: (machine, database, views, graph, blended region)


def _blend_for(m: Machine, db_style: np.ndarray, views, w):
    """``blend_graph`` for these four views, built once and re-weighted for each frame: its plans depend
    only on which views it blends (and the head usually stays between the same four for many frames);
    the weights are the tasks' parameters."""
    key = tuple(views)
    for i, (mm, db, v, g, out) in enumerate(_BLENDS):
        if mm is m and db is db_style and v == key:
            params = _blend_params(w)
            for t in g.tasks:
                t.params = params
            _BLENDS.append(_BLENDS.pop(i))
            return g, out
    g, out = blend_graph(m, db_style, views, w)
    _BLENDS.append((m, db_style, key, g, out))
    del _BLENDS[:-4]
    return g, out


def apply_hair(m: Machine, frame_rgba: np.ndarray, db_style: np.ndarray, R, t, cam: Camera, device=None,
               variant: str = "spu"):
    """Blend and composite on the runtime (PoCL): (frame RGBA with hair, blend graph, composite graph).
    ``variant``: the build of the kernels that runs (``cellsim.runtime.ocl.VARIANTS``)."""
    from .makeup import from_tiles, to_tiles
    tiles, gb, gc, hair = apply_hair_tiles(m, to_tiles(frame_rgba), db_style, R, t, cam, device, variant)
    return from_tiles(tiles, cam.width, cam.height), gb, gc, hair


class HairPlace(NamedTuple):
    """Where a head pose takes the hair: the four database views and their weights, and the placement."""
    views: list
    weights: np.ndarray
    A: np.ndarray


def hair_place(R, t, cam: Camera) -> HairPlace:
    yaw, pitch, _ = angles(R)
    return HairPlace(*nearest_views(yaw, pitch), placement(R, t, cam))


def apply_hair_tiles(m: Machine, frame_tiles: np.ndarray, db_style: np.ndarray, R, t, cam: Camera,
                     device=None, variant: str = "spu", place: HairPlace | None = None):
    """``apply_hair`` on a frame in the tile-major RGBA layout (``makeup.to_tiles``), returned in it.
    ``place``: ``hair_place(R, t, cam)`` when the caller has it already."""
    from cellsim.runtime import run_functional
    views, w, A = place or hair_place(R, t, cam)
    gb, out = _blend_for(m, db_style, views, w)
    hair = run_functional(gb, device, variant=variant).read(out, np.uint8).reshape(HS, HS, 4)
    cover = hair_cover(db_style, views)
    gc, fr = composite_graph(m, frame_tiles, hair, A, cam, hair_box(db_style, views, cover), cover=cover)
    return run_functional(gc, device, variant=variant).read(fr, np.uint8), gb, gc, hair


# ----------------------------------------------------------------------------- numpy reference
def blend_reference(db_style: np.ndarray, views, w) -> np.ndarray:
    """``hair.cl`` fn 0 in numpy, the same float32 operations in the same order: the densest covering
    view's alpha, faded below half the weight, and the views' weighted mean colour at that alpha."""
    f32 = np.float32
    acc = np.zeros((HS, HS, 4), f32)
    cover = np.zeros((HS, HS), f32)
    amax = np.zeros((HS, HS), f32)
    for (pi, yi), wj in zip(views, np.asarray(w, f32)):
        v = db_style[pi, yi]
        acc = acc + v.astype(f32) * wj
        c = (v[..., 3] > 0) & (wj > 0)
        cover = np.where(c, cover + wj, cover)
        amax = np.where(c, np.maximum(amax, v[..., 3].astype(f32)), amax)
    alpha = amax * np.minimum(f32(1), cover / f32(0.5))
    has = acc[..., 3] > 0
    o = np.zeros((HS, HS, 4), f32)
    o[has, :3] = acc[has, :3] / acc[has, 3:] * alpha[has, None]
    o[has, 3] = alpha[has]
    return np.clip(o + f32(0.5), 0, 255).astype(np.uint8)


def composite_reference(frame_rgba: np.ndarray, hair: np.ndarray, A: np.ndarray, cam: Camera) -> np.ndarray:
    """Every frame pixel the whole hair image covers (a clear hair pixel leaves the frame as it was)."""
    f32 = np.float32
    out = frame_rgba.copy()
    x0, y0, bw, bh = footprint(A, cam)
    if not bw or not bh:
        return out
    a = A.astype(f32)
    fx = (np.arange(x0, x0 + bw, dtype=f32) + f32(0.5))[None, :]
    fy = (np.arange(y0, y0 + bh, dtype=f32) + f32(0.5))[:, None]
    hx = a[0, 0] * fx + a[0, 1] * fy + a[0, 2] - f32(0.5)
    hy = a[1, 0] * fx + a[1, 1] * fy + a[1, 2] - f32(0.5)
    lim = f32(HS - 1)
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

