"""Virtual make-up on the SPEs: the face mesh, posed by the tracker, rasterised with an RGBA make-up texture
in screen tiles (``kernels/raster.cl``), and a numpy reference that gives the same pixels.

* **Make-up texture** (``makeup_texture``): MT x MT RGBA over the models' texture coordinates, painted
  from the models' regions (``model.REGIONS``: lips, upper eyelids, cheeks), each region's per-vertex
  weight rasterised in texture space, blurred, times the style's colour and opacity. Styles:
  ``natural``, ``glam``, ``bold`` (``STYLES``).
* **Tiles.** The PPE projects the mesh (``records``: per triangle its vertices' screen position, 1/z
  and texture coordinates, 64 bytes) and bins triangles into the TS x TS screen tiles their boxes meet.
  Each SPE takes tiles in turn. A task fetches the make-up texture once (64 KB at MT = 128), then per tile
  gathers with one DMA list the tile's descriptor, its TS rows of the frame (RGBA) and its triangles'
  records, double-buffered; runs setup, visibility and shade in place; and scatters the rows back.
  TS is 32 pixels, or 16 where a tile's triangles do not fit two buffers beside the texture.
* **Cost.** The work is measured when the graph is built (triangles per tile, 4-pixel groups tested,
  tile pixels) and charged to the three compute steps.
* **Declared PPE cost** (no kernel): the projection, 40 cycles a vertex (a 3 x 4 transform, a divide, the
  viewport), and the binning, 60 cycles a triangle (its box, the tiles it meets, the record writes).
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from cellsim.errors import CellsimError, LocalStoreOverflow
from cellsim.graph import Cost, TaskGraph
from cellsim.machine import Machine

from .model import FaceModel, load_model
from .render import Camera, project, rasterise

MT = 128
REC = 64
SETUP = 32
STYLES = {
    # region: (RGB, opacity)
    "natural": {"lips": ((190, 70, 80), 0.45), "eyelids": ((150, 110, 90), 0.35), "cheeks": ((230, 120, 120), 0.18)},
    "glam": {"lips": ((200, 20, 60), 0.75), "eyelids": ((120, 60, 160), 0.6), "cheeks": ((240, 100, 130), 0.3)},
    "bold": {"lips": ((120, 0, 40), 0.85), "eyelids": ((30, 40, 90), 0.7), "cheeks": ((220, 80, 80), 0.35)},
}
PROJECT_CYCLES_PER_VERTEX = 40
BIN_CYCLES_PER_TRIANGLE = 60


@lru_cache(maxsize=None)
def makeup_texture(style: str = "glam", size: int = MT) -> np.ndarray:
    """MT x MT x 4 uint8 RGBA make-up in texture space."""
    if style not in STYLES:
        raise CellsimError(f"no make-up style {style!r}: one of {', '.join(STYLES)}")
    m = load_model("neutral")
    cam = Camera(size, size, float(size))
    # texture space as a camera image: (u - 0.5, v - 0.5, 1) projects to pixel (u, v) * size
    P = np.stack([m.uv[:, 0] - 0.5, m.uv[:, 1] - 0.5, np.ones(len(m.uv))], axis=1)
    tri, bary = rasterise(P, m.faces, cam)
    hit = tri >= 0
    out = np.zeros((size, size, 3), np.float32)
    alpha = np.zeros((size, size), np.float32)
    for region, (rgb, opacity) in STYLES[style].items():
        w = np.zeros((size, size), np.float32)
        # lips: only the strongly rolled vertices (the roll reaches a little past the lips' edge)
        wv = m.regions[region]
        wv = np.clip((wv - 0.4) / 0.4, 0, 1) if region == "lips" else wv
        w[hit] = (wv[m.faces[tri[hit]]] * bary[hit]).sum(1)
        w = cv2.GaussianBlur(w, (0, 0), size / 128)
        a = opacity * np.clip(w, 0, 1)
        out = out * (1 - a[..., None]) + np.array(rgb, np.float32) * a[..., None]
        alpha = alpha + a * (1 - alpha)
    rgba = np.zeros((size, size, 4), np.uint8)
    col = np.where(alpha[..., None] > 0, out / np.maximum(alpha[..., None], 1e-6) *
                   np.clip(alpha[..., None], 0, 1) / np.maximum(alpha[..., None], 1e-6), 0)
    rgba[..., :3] = np.clip(col + 0.5, 0, 255).astype(np.uint8)
    rgba[..., 3] = np.clip(alpha * 255 + 0.5, 0, 255).astype(np.uint8)
    return rgba


def records(P: np.ndarray, model: FaceModel, cam: Camera) -> np.ndarray:
    """[T, 16] float32 per triangle: (sx, sy, 1/z, u, v) for each vertex, one pad."""
    f32 = np.float32
    S = project(P, cam).astype(f32)
    iz = f32(1) / P[:, 2].astype(f32)
    uv = model.uv.astype(f32)
    per_v = np.concatenate([S, iz[:, None], uv], axis=1)            # [N, 5]
    R = np.zeros((len(model.faces), 16), f32)
    R[:, :15] = per_v[model.faces].reshape(-1, 15)
    return R


def _boxes(R: np.ndarray):
    xs, ys = R[:, [0, 5, 10]], R[:, [1, 6, 11]]
    f = np.float32(0.5)
    return (np.floor(xs.min(1) - f).astype(int), np.ceil(xs.max(1) - f).astype(int),
            np.floor(ys.min(1) - f).astype(int), np.ceil(ys.max(1) - f).astype(int))


def _valid(R: np.ndarray) -> np.ndarray:
    ax, ay, bx, by, cx, cy = (R[:, k] for k in (0, 1, 5, 6, 10, 11))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return (R[:, 2] > 0) & (R[:, 7] > 0) & (R[:, 12] > 0) & (np.abs(area) > np.float32(1e-6))


def bin_tiles(R: np.ndarray, cam: Camera, ts: int):
    """{(tx, ty): triangle indices (ascending)} for the tiles any valid triangle's box meets, and the
    4-pixel groups each tile's visibility pass tests."""
    x0, x1, y0, y1 = _boxes(R)
    ok = _valid(R) & (x1 >= 0) & (y1 >= 0) & (x0 < cam.width) & (y0 < cam.height)
    tiles: dict = {}
    groups: dict = {}
    for t in np.nonzero(ok)[0]:
        for ty in range(max(0, y0[t]) // ts, min(cam.height - 1, y1[t]) // ts + 1):
            for tx in range(max(0, x0[t]) // ts, min(cam.width - 1, x1[t]) // ts + 1):
                cx0, cx1 = max(x0[t], tx * ts), min(x1[t], tx * ts + ts - 1)
                cy0, cy1 = max(y0[t], ty * ts), min(y1[t], ty * ts + ts - 1)
                if cx1 < cx0 or cy1 < cy0:
                    continue
                tiles.setdefault((tx, ty), []).append(t)
                groups[(tx, ty)] = groups.get((tx, ty), 0) + (cy1 - cy0 + 1) * (-(-(cx1 - cx0 + 1) // 4))
    return {k: np.array(v) for k, v in tiles.items()}, groups


def _tile_bytes(ts: int, n: int) -> int:
    return 16 + 4 * ts * ts + (REC + SETUP) * n + 8 * ts * ts


def makeup_graph(m: Machine, frame_rgba: np.ndarray | None, P: np.ndarray, model: FaceModel, cam: Camera,
                 tex: np.ndarray, name: str = "makeup"):
    """The make-up graph over the frame (H x W x 4 uint8; None to time only). Returns (graph, frame
    region, tiles drawn)."""
    R = records(P, model, cam)
    last = None
    for ts in (32, 16):
        try:
            return _build(m, frame_rgba, R, P, model, cam, tex, ts, name)
        except LocalStoreOverflow as e:
            last = e
    raise last


def _build(m, frame_rgba, R, P, model, cam, tex, ts, name):
    W, H = cam.width, cam.height
    if W % ts or H % ts:
        raise CellsimError(f"makeup: frame {W}x{H} is not a whole number of {ts}-pixel tiles")
    tiles, groups = bin_tiles(R, cam, ts)
    keys = sorted(tiles, key=lambda k: (k[1], k[0]))
    g = TaskGraph(m, name)
    nverts = len(P)
    g.ppe_step("project and bin", None, cost={
        "ppu": Cost(PROJECT_CYCLES_PER_VERTEX * nverts + BIN_CYCLES_PER_TRIANGLE * len(R), 0),
        "k8": Cost(PROJECT_CYCLES_PER_VERTEX * nverts + BIN_CYCLES_PER_TRIANGLE * len(R), 0)})
    fr = g.region("frame", frame_rgba.reshape(-1) if frame_rgba is not None else None, nbytes=4 * W * H)
    rec = g.region("records", R.view(np.uint8).reshape(-1))
    desc = np.zeros((max(1, len(keys)), 4), np.int32)
    for i, (tx, ty) in enumerate(keys):
        desc[i] = (tx * ts, ty * ts, len(tiles[(tx, ty)]), ts)
    dr = g.region("tiles", desc.view(np.uint8).reshape(-1))
    tr = g.region("makeup texture", np.ascontiguousarray(tex).reshape(-1))
    params = np.array([tex.shape[0], 0, 0, 0], np.int32)
    spes = m.spe.count
    esz = m.mfc.list_element_bytes
    for s in range(spes):
        mine = keys[s::spes]
        if not mine:
            break
        p = g.plan(f"{name}{s}")
        tb = p.ls.alloc("texture", tex.nbytes)
        p.get_span(tb, tr, tex.nbytes, 0)
        nmax = max(len(tiles[k]) for k in mine)
        bufs = [p.ls.alloc(f"tile{k}", _tile_bytes(ts, nmax)) for k in range(2)]
        lists = [p.ls.alloc(f"list{k}", esz * (1 + ts + nmax), align=8) for k in range(2)]
        p.wait(0)

        def fetch(i):
            tx, ty = mine[i]
            k = keys.index((tx, ty))
            els = [(dr, 16 * k, 16)] + [(fr, ((ty * ts + r) * W + tx * ts) * 4, 4 * ts) for r in range(ts)]
            els += [(rec, REC * int(t), REC) for t in tiles[(tx, ty)]]
            p.getl(bufs[i % 2], lists[i % 2], els, 1 + i % 2)

        fetch(0)
        for i, key in enumerate(mine):
            if i + 1 < len(mine):
                if i >= 1:
                    p.wait(3 + (i + 1) % 2)
                fetch(i + 1)
            b = bufs[i % 2]
            p.wait(1 + i % 2)
            n = len(tiles[key])
            size = _tile_bytes(ts, n)
            size += -size % 16
            p.compute(0, b, b, size, units=n, name="setup")
            p.compute(1, b, b, size, units=max(1, groups[key]), name="visibility")
            p.compute(2, b, b, size, units=ts * ts, arg=tb.offset - b.offset, name="shade")
            tx, ty = key
            for r in range(ts):              # the rows back (a list would scatter from the buffer's start)
                p.put(b, fr, 4 * ts, 3 + i % 2, buf_off=16 + 4 * ts * r, dst_off=((ty * ts + r) * W + tx * ts) * 4)
        p.wait_all()
        g.spe_task(f"{name}{s}", "raster", p, reads=[fr, rec, dr, tr], writes=[fr], params=params)
    return g, fr, len(keys)


def apply_makeup(m: Machine, frame_rgb: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera,
                 tex: np.ndarray, device=None):
    """Run the make-up graph for real (PoCL): (RGB frame with make-up, graph)."""
    from cellsim.runtime import run_functional
    rgba = np.concatenate([frame_rgb, np.full(frame_rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    g, fr, _ = makeup_graph(m, rgba, P, model, cam, tex)
    out = run_functional(g, device).read(fr, np.uint8).reshape(cam.height, cam.width, 4)
    return np.ascontiguousarray(out[..., :3]), g


def makeup_reference(frame_rgb: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera,
                     tex: np.ndarray) -> np.ndarray:
    """The same make-up in numpy: rasterise (nearest triangle, perspective-correct barycentrics), sample,
    blend, in the kernel's float32 order."""
    f32 = np.float32
    tri, bary = rasterise(P, model.faces, cam)
    out = frame_rgb.copy()
    hit = tri >= 0
    b = bary[hit]
    uv = model.uv.astype(f32)[model.faces[tri[hit]]]
    u = uv[:, 0, 0] * b[:, 0] + uv[:, 1, 0] * b[:, 1] + uv[:, 2, 0] * b[:, 2]
    v = uv[:, 0, 1] * b[:, 0] + uv[:, 1, 1] * b[:, 1] + uv[:, 2, 1] * b[:, 2]
    mt = tex.shape[0]
    fm = f32(mt)
    xf = np.clip(u * fm - f32(0.5), f32(0), fm - f32(1))
    yf = np.clip(v * fm - f32(0.5), f32(0), fm - f32(1))
    xi = np.minimum(xf.astype(np.int64), mt - 2)
    yi = np.minimum(yf.astype(np.int64), mt - 2)
    ox, oy = (xf - xi.astype(f32))[:, None], (yf - yi.astype(f32))[:, None]
    T = tex.astype(f32)
    one = f32(1)
    c = (T[yi, xi] * (one - ox) + T[yi, xi + 1] * ox) * (one - oy) + \
        (T[yi + 1, xi] * (one - ox) + T[yi + 1, xi + 1] * ox) * oy
    a = (c[:, 3] / f32(255))[:, None]
    f = frame_rgb[hit].astype(f32)
    o = f * (one - a) + c[:, :3] * a + f32(0.5)
    out[hit] = np.clip(o, 0, 255).astype(np.uint8)
    return out
