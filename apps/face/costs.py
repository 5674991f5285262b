"""Real inputs for counting the face kernels' instructions (``cellsim calibrate raster|hair``).

Every input is a small real case, sized to Oclgrind's 32 KB of local memory: the neutral face model facing
the camera at 0.6 m in a 640 x 480 frame (the built-in clip's first pose), its triangles binned into one
16 x 16 tile on the cheek, the built-in clip's first frame as the pixels, the glam make-up's three layers
at an eighth of their resolution, and rows of the bob hairstyle's frontal view.

* ``raster`` fn 0 (setup, unit: triangle): the tile's first n triangles (its neighbours' after them).
* ``raster`` fn 1 (visibility, unit: aligned 4-pixel quad): a block of the tile's triangles in order while
  their groups fit in 64, then filler triangles straddling the tile's top edge (clipped to one row of 1
  to 4 groups) for the rest, so the block tests exactly 64 groups; the input is n / 64 copies of the
  block (linear in n by construction; the tile's triangles average about 3 groups each).
* ``raster`` fn 2 (shade, unit: tile pixel): a fully covered tile of side sqrt(n) on the cheek, its
  visibility buffer from the numpy reference (an uncovered pixel is skipped, so this is the upper bound
  per pixel; each pixel tests all three layers' boxes and samples the blush's: a pixel under two layers
  costs more, one under none less).
* ``hair`` fn 0 (blend, unit: pixel): n pixels of four views' rows.
* ``hair`` fn 1 (composite, unit: pixel): one band row of n frame pixels, all of them over the hair.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .makeup import _tile_bytes

TILE = (288, 256)             # the cost tile's corner (x0, y0): the model's right cheek at 0.6 m
TS = 16
SHADE_TILE = (256, 256)       # covered by the face, inside the blush layer's box, outside the lids' and lips'


@lru_cache(maxsize=1)
def _scene():
    from .clip import background, face_texture, render_face
    from .makeup import records
    from .model import load_model
    from .render import Camera, rotation, to_camera
    m = load_model("neutral")
    cam = Camera()
    R, t = rotation(0, 0, 0), np.array([0.0, 0.0, 0.6])
    P = to_camera(m.vertices, R, t)
    frame = render_face(m, R, t, np.zeros(3), cam, background(cam), face_texture())
    return m, cam, P, records(P, m, cam), frame


def _tile_triangles(x0, y0, ts):
    from .makeup import bin_tiles
    m, cam, P, R, _ = _scene()
    tiles, _ = bin_tiles(R, cam, ts)
    return tiles.get((x0 // ts, y0 // ts), np.zeros(0, int))


def _pack(x0, y0, ts, recs: np.ndarray, frame_tile: np.ndarray | None = None, owner=None) -> np.ndarray:
    n = len(recs)
    head = np.array([x0, y0, n, ts], np.int32).view(np.uint8)
    tile = np.zeros(4 * ts * ts, np.uint8) if frame_tile is None else frame_tile.reshape(-1)
    vis = np.zeros(8 * ts * ts, np.uint8)
    if owner is not None:
        best = np.where(owner >= 0, 1.0, 0.0).astype(np.float32)
        vis = np.concatenate([best.view(np.uint8).ravel(), owner.astype(np.int32).view(np.uint8).ravel()])
    return np.concatenate([head, tile, recs.astype(np.float32).view(np.uint8).ravel(),
                           np.zeros(32 * n, np.uint8), vis])


# ------------------------------------------------------------------- raster fn 0: setup
def setup_layout(n: int):
    size = _tile_bytes(TS, n)
    return size, 0, 0, size, 0


def setup_input(n: int):
    _, _, _, R, _ = _scene()
    tri = _tile_triangles(*TILE, TS)
    more = np.setdiff1d(_tile_triangles(TILE[0] + TS, TILE[1], TS), tri)
    idx = np.concatenate([tri, more])[:n]
    return _pack(*TILE, TS, R[idx]), np.array([32, 0, 0, 0], np.int32).tobytes()


# ------------------------------------------------------------------- raster fn 1: visibility
def _filler(x0, y0, groups):
    """A triangle straddling the tile's top edge whose box, clipped to the tile, is one row of ``groups``
    aligned 4-pixel quads (from the tile's left edge)."""
    xa, xb = x0, x0 + 4 * groups - 1
    r = np.zeros(16, np.float32)
    verts = [(xa + 0.5, y0 - 0.5), (xb + 0.5, y0 - 0.5), (xa + 0.5, y0 + 0.5)]
    for k, (sx, sy) in enumerate(verts):
        r[5 * k:5 * k + 5] = (sx, sy, 1 / 0.6, 0.5, 0.5)
    return r


BLOCK = 64                    # 4-pixel groups in one block of the visibility input


def _visibility_records(n: int):
    """``n / BLOCK`` copies of one block of exactly BLOCK groups, so the counts are linear in n."""
    if n % BLOCK:
        raise ValueError(f"visibility cost input: {n} is not a multiple of {BLOCK} groups")
    return np.tile(_visibility_block(BLOCK), (n // BLOCK, 1))


@lru_cache(maxsize=None)
def _visibility_block(n: int):
    from .makeup import _boxes
    _, _, _, R, _ = _scene()
    x0, y0 = TILE
    recs, used = [], 0
    bx0, bx1, by0, by1 = _boxes(R)
    for t in _tile_triangles(x0, y0, TS):
        cx0, cx1 = max(bx0[t], x0), min(bx1[t], x0 + TS - 1)
        cy0, cy1 = max(by0[t], y0), min(by1[t], y0 + TS - 1)
        g = (cy1 - cy0 + 1) * ((cx1 - x0) // 4 - (cx0 - x0) // 4 + 1)
        if used + g > n:
            break
        recs.append(R[t])
        used += g
    while used < n:
        g = min(4, n - used)
        recs.append(_filler(x0, y0, g))
        used += g
    return np.array(recs)


def visibility_layout(n: int):
    size = _tile_bytes(TS, len(_visibility_records(n)))
    return size, 0, 0, size, 0


def _with_setup(data: np.ndarray, recs: np.ndarray, x0: int, y0: int, ts: int) -> np.ndarray:
    """``data`` with the setup records the kernel's fn 0 writes for ``recs`` filled in."""
    from .makeup import _boxes, _valid
    k = len(recs)
    bx0, bx1, by0, by1 = _boxes(recs)
    ax, ay, bx, by, cx, cy = (recs[:, j] for j in (0, 1, 5, 6, 10, 11))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    s = np.zeros((k, 8), np.int32)
    s[:, 0] = (np.float32(1) / area).astype(np.float32).view(np.int32)
    s[:, 1], s[:, 2] = np.maximum(x0, bx0), np.minimum(x0 + ts - 1, bx1)
    s[:, 3], s[:, 4] = np.maximum(y0, by0), np.minimum(y0 + ts - 1, by1)
    s[:, 5] = _valid(recs) & (s[:, 2] >= s[:, 1]) & (s[:, 4] >= s[:, 3])
    off = 16 + 4 * ts * ts + 64 * k
    data[off:off + 32 * k] = s.view(np.uint8).ravel()
    return data


def visibility_input(n: int):
    recs = _visibility_records(n)
    return _with_setup(_pack(*TILE, TS, recs), recs, *TILE, TS), np.array([32, 0, 0, 0], np.int32).tobytes()


# ------------------------------------------------------------------- raster fn 2: shade
def _shade_case(n: int):
    from .makeup import makeup_layers
    from .render import rasterise
    ts = int(round(np.sqrt(n)))
    m, cam, P, R, frame = _scene()
    x0, y0 = SHADE_TILE           # every size's pixels do the same work: so the counts are linear
    tri, _ = rasterise(P, m.faces, cam, x0, y0, ts, ts)
    ids = np.unique(tri[tri >= 0])
    owner = np.searchsorted(ids, np.maximum(tri, 0)).astype(np.int32)
    owner[tri < 0] = -1
    ftile = np.concatenate([frame[y0:y0 + ts, x0:x0 + ts], np.full((ts, ts, 1), 255, np.uint8)], 2)
    data = _with_setup(_pack(x0, y0, ts, R[ids], ftile, owner), R[ids], x0, y0, ts)
    mk = makeup_layers("glam", 0.125)          # the three layers, at an eighth of the resolution
    return data, mk, ts, len(ids)


def shade_layout(n: int):
    data, mk, ts, k = _shade_case(n)
    size = len(data)
    size += -size % 16
    return size + mk.nbytes, 0, 0, size, size


def shade_input(n: int):
    data, mk, _, _ = _shade_case(n)
    pad = np.zeros(-len(data) % 16, np.uint8)
    return np.concatenate([data, pad, mk.blob]), mk.params.tobytes()


# ------------------------------------------------------------------- hair
@lru_cache(maxsize=1)
def _hair_view():
    from .hair import render_view
    return render_view("bob", 0.0, 0.0)


def blend_layout(n: int):
    return 4 * 4 * n + 4 * n, 0, 16 * n, 16 * n, 4


def blend_input(n: int):
    v = _hair_view().reshape(-1, 4)
    rows = v[len(v) // 3:len(v) // 3 + 4 * n]          # rows through the hair, not the clear border
    chunks = [rows[j * n:(j + 1) * n] for j in range(4)]
    w = np.array([0.4, 0.3, 0.2, 0.1], np.float32)
    return np.concatenate([c.reshape(-1) for c in chunks] + [np.zeros(4 * n, np.uint8)]), w.tobytes()


_BOX = 32                    # the box of blended texels the composite harness's row samples


def composite_layout(n: int):
    band = 32 + 4 * n
    return band + _BOX * _BOX * 4, 0, 0, band, band


def composite_input(n: int):
    """One tile row of n frame pixels, all of them over the hair, and the 32 x 32 texel box it samples
    (the descriptor's second int4) at the end of the row."""
    import cv2
    from .hair import HS, hair_params
    _, _, _, _, frame = _scene()
    hair = cv2.resize(_hair_view(), (_BOX, _BOX), interpolation=cv2.INTER_AREA)
    x0, y0 = 200, 150
    bx0, by0 = 300, 200                              # the box's place in the HS x HS view
    row = np.concatenate([frame[y0, x0:x0 + n], np.full((n, 1), 255, np.uint8)], 1)
    desc = np.array([x0, y0, n, 1, bx0, by0, _BOX, _BOX], np.int32).view(np.uint8)
    # frame pixel -> texel: the row lands across the box's upper third
    k = 30.0 / n
    A = np.array([[k, 0, bx0 + 1 - k * x0], [0, 0, by0 + 10.5]], np.float32)
    assert HS >= bx0 + _BOX and HS >= by0 + _BOX
    return np.concatenate([desc, row.reshape(-1), hair.reshape(-1)]), hair_params(np.zeros(4), A).tobytes()
