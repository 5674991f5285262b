"""Virtual make-up on the SPEs: the face mesh, posed by the tracker, rasterised with RGBA make-up layers
in screen tiles (``kernels/raster.cl``), and a numpy reference that gives the same pixels.

* **Make-up layers** (``makeup_layers``): three RGBA textures, blush on the cheeks, eye shadow on the
  upper lids and lipstick, each covering only its region's box in texture space (about 40 KB in all).
  A layer's alpha is the style's opacity times its region's per-vertex weight (``model.REGIONS``),
  rasterised in texture space and blurred. The shade pass blends them in that order. Styles: ``natural``,
  ``glam``, ``bold`` (``STYLES``). The app keeps the lipstick to the lips its first frame shows inside
  the model's region (``fit_lips``: not the teeth of a smile, nor the skin the region reaches over).
* **Frame layout.** The frame is RGBA in main memory, tile-major (32 x 32 tiles of 4 KB, ``to_tiles``):
  a tile is one DMA transfer, and tasks that own different tiles own disjoint memory (the PPE converts
  the camera's rows in its frame-prep step).
* **Tiles.** The PPE projects the mesh (``records``: per triangle its vertices' screen position, 1/z
  and texture coordinates, 64 bytes), culls back faces and the eyeballs (``drawn``), and bins the rest
  into the TS x TS screen tiles their boxes meet.
  Each SPE takes frame tiles in turn. A task fetches the make-up layers once, then per tile gathers with one DMA list the tile's descriptor, its pixels and its triangles' records,
  double-buffered; runs setup, visibility and shade in place; and puts the pixels back.
  A tile is a whole 32 x 32 frame tile, or, where two such buffers would not fit beside the layers in the
  local store (around the eyes and nostrils, or with a smaller local store), its 16 x 16 or 8 x 8
  quarters.
* **Cost.** The work is measured when the graph is built (triangles per tile, 4-pixel groups tested,
  tile pixels) and charged to the three compute steps.
* **The PPE's part** (``kernels/host.cl``): the projection of the mesh (fn 14: a 3 x 4 transform, a divide,
  the viewport, per vertex), then the binning (fn 15: per triangle its record, the cull, its box and the
  tiles it meets). The step reads the mesh and writes the records and the tile descriptors, so the raster
  tasks that read them come after it.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine
from cellsim.plan import Computes, Gather, Scatter, item_numbers, pipelines

from .model import FaceModel, load_model
from .render import Camera, bilinear_rgba, bin_bytes, project, rasterise

REC = 64
SETUP = 32
STYLES = {
    # region: (RGB, opacity)
    "natural": {"lips": ((190, 70, 80), 0.45), "eyelids": ((150, 110, 90), 0.35), "cheeks": ((230, 120, 120), 0.18)},
    "glam": {"lips": ((200, 20, 60), 0.75), "eyelids": ((120, 60, 160), 0.6), "cheeks": ((240, 100, 130), 0.3)},
    "bold": {"lips": ((120, 0, 40), 0.85), "eyelids": ((30, 40, 90), 0.7), "cheeks": ((220, 80, 80), 0.35)},
}
FT = 32                       # the frame's tile side in main memory (tile-major RGBA)


@dataclass(frozen=True)
class Layer:
    region: str
    rgba: np.ndarray          # h x w x 4 uint8: the style's colour, alpha = opacity x the region's weight
    x0: int                   # where the layer sits in texture space, in texels of 1 / res
    y0: int
    res: int                  # texels per unit of texture coordinate


class LipFit(NamedTuple):
    """``fit_lips``' record: whether the lips layer was kept to the frame's lips, the a* threshold, how
    much redder the lips were than the rest of the region (a* units), and the share of the layer's
    alpha kept."""
    fitted: bool
    threshold: float
    separation: float
    kept: float


@dataclass(frozen=True)
class Makeup:
    """A style's layers packed as the SPE reads them: ``blob`` (each layer's texels, 16-byte aligned) and
    ``params`` (the layer table the shade function reads: int count, then per layer u0, v0, texels per
    unit u and v, width, height, byte offset in the blob, pad; floats)."""
    style: str
    layers: tuple
    blob: np.ndarray
    params: np.ndarray
    fit: LipFit | None = None  # how the lipstick was kept to a frame's lips (``fit_lips``); None: not fitted

    @property
    def nbytes(self) -> int:
        return int(self.blob.nbytes)


LAYER_RES = {"cheeks": 96, "eyelids": 192, "lips": 192}    # blush is soft; lids and lips need detail
ORDER = ("cheeks", "eyelids", "lips")                       # drawn bottom to top


def texture_raster(model: FaceModel, res: int, x0: int = 0, y0: int = 0, w: int | None = None,
                   h: int | None = None):
    """``render.rasterise`` over the model's texture space at ``res`` texels a unit (the window x0, y0, w, h
    of it): per texel its triangle (-1 where none) and barycentrics. Texture space is a camera image here:
    (u - 0.5, v - 0.5, 1) projects to pixel (u, v) * res."""
    P = np.stack([model.uv[:, 0] - 0.5, model.uv[:, 1] - 0.5, np.ones(len(model.uv))], axis=1)
    return rasterise(P, model.faces, Camera(res, res, float(res)), x0, y0, w, h)


@lru_cache(maxsize=None)
def makeup_layers(style: str = "glam", scale: float = 1.0, regions: tuple = ORDER) -> Makeup:
    """The style's three RGBA layers (blush on the cheeks, eye shadow on the upper lids, lipstick), each
    over its region's box in texture space. ``scale`` shrinks the resolution (the cost harness's small
    local memory). ``regions``: the layers to make (the lipstick alone, say), in drawing order."""
    if style not in STYLES:
        raise CellsimError(f"no make-up style {style!r}: one of {', '.join(STYLES)}")
    if not regions or any(r not in ORDER for r in regions):
        raise CellsimError(f"make-up regions {regions!r}: some of {', '.join(ORDER)}")
    m = load_model("neutral")
    layers = []
    for region in (r for r in ORDER if r in regions):
        rgb, opacity = STYLES[style][region]
        res = max(16, int(LAYER_RES[region] * scale))
        tri, bary = texture_raster(m, res)
        hit = tri >= 0
        wv = m.regions[region]
        # lips: only the strongly rolled vertices (the roll reaches a little past the lips' edge)
        wv = np.clip((wv - 0.4) / 0.4, 0, 1) if region == "lips" else wv
        w = np.zeros((res, res), np.float32)
        w[hit] = (wv[m.faces[tri[hit]]] * bary[hit]).sum(1)
        w = cv2.GaussianBlur(w, (0, 0), res / 128)
        a = opacity * np.clip(w, 0, 1)
        ys, xs = np.nonzero(a >= 1.5 / 255)             # texels that round to a nonzero alpha
        x0, x1 = max(0, xs.min() - 1), min(res, xs.max() + 2)
        y0, y1 = max(0, ys.min() - 1), min(res, ys.max() + 2)
        rgba = np.zeros((y1 - y0, x1 - x0, 4), np.uint8)
        rgba[..., :3] = rgb
        rgba[..., 3] = np.clip(a[y0:y1, x0:x1] * 255 + 0.5, 0, 255).astype(np.uint8)
        layers.append(Layer(region, rgba, int(x0), int(y0), res))
    return _pack(style, layers)


def _pack(style: str, layers, fit: LipFit | None = None) -> Makeup:
    """The layers packed as the SPE reads them (``Makeup``)."""
    parts, table, off = [], [], 0
    for L in layers:
        h, w = L.rgba.shape[:2]
        raw = L.rgba.reshape(-1)
        parts += [raw, np.zeros(-len(raw) % 16, np.uint8)]
        table += [L.x0 / L.res, L.y0 / L.res, L.res, L.res, w, h, off, 0]
        off += len(raw) + (-len(raw) % 16)
    params = np.concatenate([np.array([len(layers), 0, 0, 0], np.int32).view(np.float32),
                             np.array(table, np.float32)])
    return Makeup(style, tuple(layers), np.concatenate(parts), params, fit)


LIP_SEPARATION = 4.0          # CIELAB a* units (OpenCV's 8-bit scale): lips at least this much redder than
                              # the rest of the lip region, or the region is kept as it is
LIP_RAMP = 3.0                # a* units either side of the threshold over which a texel fades in


def fit_lips(mk: Makeup, frame_rgb: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera) -> Makeup:
    """``mk`` with its lipstick kept to the photographed lips: the lips layer's texels are looked up in
    ``frame_rgb`` at the posed vertices ``P`` (the tracker's first frame and its located pose), and those
    the frame shows as lip (redder than the rest of the model's lip region: a weighted Otsu split of
    CIELAB a*, the classic lip-versus-skin cue) keep their alpha; teeth, the mouth's inside and the skin
    the region reaches over fade out. The layer's box, so its bytes and the SPE's work, are unchanged;
    the lipstick never leaves the model's lip region, and it moves with the mesh as before. A region whose
    lips are not at least ``LIP_SEPARATION`` redder than the rest (a pale mouth, a grey frame) is kept as
    it is (``Makeup.fit.fitted`` False). Set-up, once per clip, like the layers themselves."""
    idx = [i for i, L in enumerate(mk.layers) if L.region == "lips"]
    if not idx:
        return mk
    L = mk.layers[idx[0]]
    h, w = L.rgba.shape[:2]
    tri, bary = texture_raster(model, L.res, L.x0, L.y0, w, h)
    alpha = L.rgba[..., 3]
    on = (tri >= 0) & (alpha > 0)
    xy = project((P[model.faces[tri[on]]] * bary[on][..., None]).sum(1), cam).astype(np.float32) - 0.5
    inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] <= cam.width - 1) & (xy[:, 1] <= cam.height - 1)
    if inside.sum() < 16:
        return replace(mk, fit=LipFit(False, 0.0, 0.0, 1.0))
    rgb = cv2.remap(np.ascontiguousarray(frame_rgb), xy[None, :, 0], xy[None, :, 1], cv2.INTER_LINEAR)
    a = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)[0, :, 1].astype(np.float64)
    wt = alpha[on].astype(np.float64) * inside
    t, lo, hi = _otsu(a, wt)
    if hi - lo < LIP_SEPARATION:
        return replace(mk, fit=LipFit(False, t, hi - lo, 1.0))
    keep = np.zeros((h, w), np.float32)
    keep[on] = np.clip((a - (t - LIP_RAMP)) / (2 * LIP_RAMP), 0, 1) * inside
    # specks of lip colour off the lips (a flushed fold, the nostril's edge) go; the lips' edges stay soft
    core = cv2.morphologyEx((keep >= 0.5).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    keep = np.minimum(keep, cv2.dilate(core, np.ones((3, 3), np.uint8)).astype(np.float32))
    keep = cv2.GaussianBlur(keep, (0, 0), L.res / 192)
    rgba = L.rgba.copy()
    rgba[..., 3] = np.clip(alpha * keep + 0.5, 0, 255).astype(np.uint8)
    share = float((rgba[..., 3].astype(np.float64).sum()) / max(1.0, alpha.astype(np.float64).sum()))
    layers = list(mk.layers)
    layers[idx[0]] = replace(L, rgba=rgba)
    return _pack(mk.style, layers, LipFit(True, t, hi - lo, share))


def _otsu(v: np.ndarray, wt: np.ndarray) -> tuple[float, float, float]:
    """The weighted two-class split of ``v`` (Otsu's between-class variance over integer thresholds):
    (threshold, the lower class's mean, the upper class's)."""
    best = (-1.0, float(v.mean()), float(v.mean()), float(v.mean()))
    for t in range(int(np.floor(v.min())) + 1, int(np.ceil(v.max())) + 1):
        up = v >= t
        w1, w0 = wt[up].sum(), wt[~up].sum()
        if w0 <= 0 or w1 <= 0:
            continue
        m0, m1 = (v[~up] * wt[~up]).sum() / w0, (v[up] * wt[up]).sum() / w1
        s = w0 * w1 * (m1 - m0) ** 2
        if s > best[0]:
            best = (s, float(t), float(m0), float(m1))
    return best[1:]


def to_tiles(rgba: np.ndarray) -> np.ndarray:
    """H x W x 4 -> the tile-major layout (FT x FT tiles, row-major inside, tiles row by row)."""
    H, W = rgba.shape[:2]
    q = np.ascontiguousarray(rgba).view(np.uint32).reshape(H // FT, FT, W // FT, FT)   # a pixel a word
    return np.ascontiguousarray(q.transpose(0, 2, 1, 3)).view(np.uint8).reshape(-1)


def rgb_to_tiles(rgb: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """An H x W x 3 frame straight into the tile-major RGBA layout (opaque): what ``to_tiles`` gives for
    the frame with an alpha of 255 added. ``out``: H W 4 bytes (uint8, contiguous) to write it into."""
    rgba = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2RGBA)
    if out is None:
        return to_tiles(rgba)
    H, W = rgba.shape[:2]
    np.copyto(out.view(np.uint32).reshape(H // FT, W // FT, FT, FT),
              rgba.view(np.uint32).reshape(H // FT, FT, W // FT, FT).transpose(0, 2, 1, 3))
    return out


def from_tiles(flat: np.ndarray, W: int, H: int, out: np.ndarray | None = None) -> np.ndarray:
    """The tile-major layout back to H x W x 4 rows (into ``out``, H x W x 4 uint8, when given)."""
    q = np.ascontiguousarray(flat).view(np.uint32).reshape(H // FT, W // FT, FT, FT)
    if out is None:
        return np.ascontiguousarray(q.transpose(0, 2, 1, 3)).view(np.uint8).reshape(H, W, 4)
    np.copyto(out.view(np.uint32).reshape(H // FT, FT, W // FT, FT), q.transpose(0, 2, 1, 3))
    return out


def tile_rows(W: int, x: np.ndarray, y: np.ndarray, ts: np.ndarray):
    """The rows of the ts x ts tiles at (x, y) (arrays, a tile each) in the tile-major frame: one element
    for a whole frame tile, else one per row. Returns (each row's tile, offset, bytes) and the rows a tile."""
    whole = ts == FT
    nr = np.where(whole, 1, ts)
    base = ((y // FT) * (W // FT) + x // FT) * (FT * FT * 4)
    item = np.repeat(np.arange(len(x)), nr)
    k = np.arange(len(item)) - np.repeat(np.cumsum(nr) - nr, nr)              # the row within its tile
    off = base[item] + np.where(whole[item], 0, ((y[item] % FT + k) * FT + x[item] % FT) * 4)
    return item, off, np.where(whole[item], FT * FT * 4, 4 * ts[item]), nr


def frame_tile_slice(fr, W: int, x: int, y: int):
    """The frame tile holding pixel (x, y), as a region slice (what a task declares it reads and writes)."""
    base = ((y // FT) * (W // FT) + x // FT) * FT * FT * 4
    return fr.slice(base, FT * FT * 4)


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


def drawn(R: np.ndarray, model: FaceModel) -> np.ndarray:
    """The triangles the make-up pass draws: skin (not the eyeballs, which take no make-up and sit behind
    the lids) facing the camera (negative screen area in this camera's y-down pixels). The PPE culls the
    rest when it bins, as any rasteriser would."""
    ax, ay, bx, by, cx, cy = (R[:, k] for k in (0, 1, 5, 6, 10, 11))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return np.nonzero(~model.eye_faces & (area < 0))[0]


def bin_tiles(R: np.ndarray, cam: Camera, ts: int):
    """{(tx, ty): triangle indices (ascending)} for the tiles any valid triangle's box meets, and the
    aligned 4-pixel quads each tile's visibility pass tests."""
    x0, x1, y0, y1 = _boxes(R)
    ok = _valid(R) & (x1 >= 0) & (y1 >= 0) & (x0 < cam.width) & (y0 < cam.height)
    t = np.nonzero(ok)[0]
    tx0, tx1 = np.maximum(0, x0[t]) // ts, np.minimum(cam.width - 1, x1[t]) // ts
    ty0, ty1 = np.maximum(0, y0[t]) // ts, np.minimum(cam.height - 1, y1[t]) // ts
    nx, ny = tx1 - tx0 + 1, ty1 - ty0 + 1
    n = nx * ny
    rep = np.repeat(np.arange(len(t)), n)
    k = np.arange(len(rep)) - np.repeat(np.cumsum(n) - n, n)
    tx = tx0[rep] + k % nx[rep]
    ty = ty0[rep] + k // nx[rep]
    tri = t[rep]
    cx0, cx1 = np.maximum(x0[tri], tx * ts), np.minimum(x1[tri], tx * ts + ts - 1)
    cy0, cy1 = np.maximum(y0[tri], ty * ts), np.minimum(y1[tri], ty * ts + ts - 1)
    g = (cy1 - cy0 + 1) * ((cx1 - tx * ts) // 4 - (cx0 - tx * ts) // 4 + 1)     # aligned quads a row
    key = ty * (cam.width // ts + 1) + tx
    order = np.lexsort((tri, key))
    key, tri, g, tx, ty = key[order], tri[order], g[order], tx[order], ty[order]
    starts = np.nonzero(np.r_[True, key[1:] != key[:-1]])[0] if len(key) else np.zeros(0, np.int64)
    ends = np.r_[starts[1:], len(key)]
    keys = list(zip(tx[starts].tolist(), ty[starts].tolist()))
    tiles = _Bins(tri, dict(zip(keys, zip(starts.tolist(), ends.tolist()))))
    groups = dict(zip(keys, np.add.reduceat(g, starts).tolist() if len(g) else []))
    return tiles, groups


class _Bins(Mapping):
    """``bin_tiles``' {(tx, ty): triangle indices}: each tile's run of one sorted array, cut when asked
    for (a frame has thousands of small tiles, few of which a plan uses)."""

    def __init__(self, tri: np.ndarray, spans: dict):
        self._tri, self._spans = tri, spans

    def __getitem__(self, key):
        a, b = self._spans[key]
        return self._tri[a:b]

    def __contains__(self, key) -> bool:
        return key in self._spans

    def __iter__(self):
        return iter(self._spans)

    def __len__(self) -> int:
        return len(self._spans)

    @property
    def entries(self) -> int:
        """The (tile, triangle) entries over all tiles."""
        return len(self._tri)


def _tile_bytes(ts, n):
    """A tile buffer's bytes for side ``ts`` and ``n`` triangles (ints, or arrays of them)."""
    return 16 + 4 * ts * ts + (REC + SETUP) * n + 8 * ts * ts


def _buffer_bytes(ts: int, n: int) -> int:
    """One tile buffer and its DMA list (descriptor, rows, triangles), with alignment slack."""
    return _tile_bytes(ts, n) + 8 * (1 + ts + n) + 256


def plan_tiles(R: np.ndarray, cam: Camera, max_bytes: int | None = None, binned: list | None = None):
    """The tiles to draw: every frame tile (FT = 32) whose buffer fits ``max_bytes``, else its 16 x 16
    quarters, else their 8 x 8 quarters (dense meshes around the eyes and nostrils, or a small local
    store). Returns [(x, y, ts, triangles, quads)] ordered by frame tile. ``binned`` gets, per tile side
    the triangles were binned at (``bin_tiles``, the PPE's BIN: ``kernels/host.cl`` fn 15), (side, its
    (tile, triangle) entries)."""
    levels: dict = {FT: bin_tiles(R, cam, FT)}
    out = []

    def place(tx, ty, ts):
        if ts not in levels:                    # the finer levels binned only when a tile needs them
            levels[ts] = bin_tiles(R, cam, ts)
        tiles, groups = levels[ts]
        if (tx, ty) not in tiles:
            return
        n = len(tiles[(tx, ty)])
        if max_bytes is not None and _buffer_bytes(ts, n) > max_bytes and ts > FT // 4:
            for qy in (2 * ty, 2 * ty + 1):
                for qx in (2 * tx, 2 * tx + 1):
                    place(qx, qy, ts // 2)
            return
        out.append((tx * ts, ty * ts, ts, tiles[(tx, ty)], groups[(tx, ty)]))

    for (tx, ty) in sorted(levels[FT][0], key=lambda k: (k[1], k[0])):
        place(tx, ty, FT)
    if binned is not None:
        binned.extend((ts, tiles.entries) for ts, (tiles, _) in sorted(levels.items(), reverse=True))
    return out


class MakeupPlan(NamedTuple):
    """What the make-up graph draws at a pose, laid out for its tasks (``makeup_plan``): plain arrays, so
    that it is made in one process and crosses to another cheaply."""
    R: np.ndarray            # [T, 16] float32: the drawn triangles' records (``records``)
    desc: np.ndarray         # [n, 4] int32: per tile x, y, its triangle count, its side
    parents: list            # per task: the frame tiles (qx, qy) it owns, sorted
    counts: np.ndarray       # per task: its tiles
    buf_bytes: np.ndarray    # per task: a tile buffer's bytes (its largest tile's), a DMA list's bytes
    list_bytes: np.ndarray
    gather: tuple            # (item, which, offset, size): per tile its descriptor, rows and records
    scatter: tuple           # (item, parity, buffer offset, frame offset, size): per tile its rows
    computes: tuple          # (item, fn, parity, task, size, units): per tile setup, visibility, shade
    binned: tuple = ()       # per tile side binned at: (side, (tile, triangle) entries), for the PPE's BIN

    @property
    def tiles(self) -> int:
        """The tiles drawn."""
        return int(self.counts.sum())


def makeup_plan(m: Machine, P: np.ndarray, model: FaceModel, cam: Camera, mk: Makeup) -> MakeupPlan:
    """What the make-up graph draws at the posed vertices ``P``: the drawn triangles' records and the tiles
    (``plan_tiles``, each tile's buffer sized to fit ``m``'s local store beside the layers), dealt to the
    tasks and laid out as the graph's DMA lists and computes. Needs only the pose, so the face app makes
    it in the tracker's process while the render of the frame before runs.

    Frame tiles are dealt to the SPEs in turn, and a task takes every tile (or quarter) of its frame
    tiles; per tile one DMA list gathers its descriptor, its pixels' rows and its triangles' records."""
    W, H = cam.width, cam.height
    if W % FT or H % FT:
        raise CellsimError(f"makeup: frame {W}x{H} is not a whole number of {FT}-pixel tiles")
    R = records(P, model, cam)
    R = R[drawn(R, model)]
    # two tile buffers must fit beside the layers in what the task's local store leaves free
    free = m.spe.local_store_bytes - m.spe.reserved_bytes - mk.nbytes - 256
    binned: list = []
    tiles = plan_tiles(R, cam, free // 2, binned)
    i64 = np.int64
    desc = np.array([(x, y, len(t), ts) for x, y, ts, t, _ in tiles] or [(0, 0, 0, FT)], np.int32)
    spes = m.spe.count
    x, y, nt, ts = (desc[:len(tiles), k].astype(i64) for k in range(4))
    # each tile's frame tile, numbered row by row; the frame tiles drawn are dealt to the tasks in turn
    parent = (y // FT) * (W // FT) + x // FT
    keys = np.unique(parent)
    task = np.searchsorted(keys, parent) % spes
    ntask = min(spes, len(keys))
    mi = np.argsort(task, kind="stable")                                     # the tiles, task by task
    counts = np.bincount(task, minlength=ntask)
    sz = _tile_bytes(ts, nt)
    nr = np.where(ts == FT, 1, ts)                                           # the rows a tile's list fetches
    esz = m.mfc.list_element_bytes
    own_parents = [sorted(zip((keys[s::spes] % (W // FT)).tolist(), (keys[s::spes] // (W // FT)).tolist()))
                   for s in range(ntask)]
    if not len(mi):
        e = np.zeros(0, i64)
        return MakeupPlan(R, desc, own_parents, counts, e, e, (e,) * 4, (e,) * 5, (e,) * 6, tuple(binned))
    buf_bytes = np.maximum.reduceat(sz[mi], np.cumsum(counts) - counts)
    list_bytes = esz * np.maximum.reduceat((1 + nr + nt)[mi], np.cumsum(counts) - counts)
    n = len(mi)
    local = item_numbers(counts)                                             # a tile's number in its task
    x, y, ts, nt, sz = x[mi], y[mi], ts[mi], nt[mi], sz[mi]
    r_item, r_off, r_size, nr = tile_rows(W, x, y, ts)
    t_item = np.repeat(np.arange(n), nt)
    tri = np.concatenate([np.asarray(tiles[i][3], i64) for i in mi.tolist()])
    # each tile's elements in order: descriptor, rows, triangles
    item = np.concatenate([np.arange(n), r_item, t_item])
    order = np.argsort(item, kind="stable")
    g_which = np.concatenate([np.zeros(n, i64), np.ones(len(r_item), i64), np.full(len(t_item), 2, i64)])[order]
    g_off = np.concatenate([16 * mi, r_off, REC * tri])[order]
    g_size = np.concatenate([np.full(n, 16, i64), r_size, np.full(len(t_item), REC, i64)])[order]
    s_off = 16 + np.cumsum(r_size) - r_size
    s_off -= np.repeat(s_off[np.cumsum(nr) - nr] - 16, nr)                    # from each tile's pixels
    # per tile, in place in its buffer: setup (fn 0), visibility (fn 1), shade (fn 2)
    three = np.repeat(np.arange(n), 3)
    f3 = np.tile([0, 1, 2], n)
    vis = np.maximum(1, np.array([tiles[i][4] for i in mi.tolist()], i64))
    return MakeupPlan(R, desc, own_parents, counts, buf_bytes, list_bytes,
                      (item[order], g_which, g_off, g_size), (r_item, local[r_item] % 2, s_off, r_off, r_size),
                      (three, f3, local[three] % 2, np.repeat(np.arange(ntask), counts)[three],
                       np.repeat(sz + -sz % 16, 3), np.stack([nt, vis, ts * ts], 1).ravel()), tuple(binned))


def makeup_graph(m: Machine, frame_rgba: np.ndarray | None, P: np.ndarray, model: FaceModel, cam: Camera,
                 mk: Makeup, name: str = "makeup", plan: MakeupPlan | None = None):
    """The make-up graph over the frame (``to_tiles`` layout of an H x W x 4 uint8 frame; None to time
    only). ``plan``: ``makeup_plan(m, P, model, cam, mk)``, when the caller has made it. Returns (graph,
    frame region, tiles drawn)."""
    W, H = cam.width, cam.height
    L = plan if plan is not None else makeup_plan(m, P, model, cam, mk)
    g = TaskGraph(m, name)
    fr = g.region("frame", frame_rgba, nbytes=4 * W * H)
    rec = g.region("records", L.R.view(np.uint8).reshape(-1))
    dr = g.region("tiles", L.desc.view(np.uint8).reshape(-1))
    nv, nt = len(P), len(model.faces)
    # the vertices with their three blend offsets, texture coordinates, triangles
    mesh = g.region("mesh", nbytes=48 * nv + 8 * nv + 16 * nt)
    g.ppe_step("project and bin", None, reads=[mesh], writes=[rec, dr],
               calls=[HostCall("host", 19, nv, 64 * nv),
                      HostCall("host", 14, nv, 64 + 32 * nv),
                      *(HostCall("host", 15, nt, sum(bin_bytes(nv, nt, entries, W, H, ts)))
                        for ts, entries in L.binned)])
    tr = g.region("makeup layers", mk.blob)
    # the tasks' plans and buffers, then every task's tiles at once from the plan's arrays: per tile, its
    # descriptor, its pixels' rows and its triangles' records gathered by one list; setup, visibility and
    # shade in place; the rows put back (a list would scatter from the buffer's start)
    plans, owns, bufs, lists, layers = [], [], [], [], []
    for s, mine in enumerate(L.parents):
        p = g.plan(f"{name}{s}")
        tb = p.ls.alloc("layers", mk.nbytes)
        p.get_span(tb, tr, mk.nbytes, 0)
        bufs.append(tuple(p.ls.alloc(f"tile{k}", int(L.buf_bytes[s])) for k in range(2)))
        lists.append(tuple(p.ls.alloc(f"list{k}", int(L.list_bytes[s]), align=8) for k in range(2)))
        p.wait(0)
        plans.append(p)
        layers.append(tb)
        owns.append([frame_tile_slice(fr, W, qx * FT, qy * FT) for qx, qy in mine])
    if plans:
        three, f3, b_of, task, size, units = L.computes
        to_layers = np.array([[tb.offset - b.offset for b in bb] for bb, tb in zip(bufs, layers)], np.int64)
        computes = Computes(int(L.counts.sum()), bufs, three, f3, b_of, b_of, size,
                            units=units, arg=np.where(f3 == 2, to_layers[task, b_of], 0),
                            names=("setup", "visibility", "shade"), name=f3)
        pipelines(plans, L.counts, bufs, lists, Gather((dr, fr, rec), *L.gather), computes,
                  Scatter(fr, bufs, *L.scatter))
    for p in plans:
        p.wait_all()
    g.spe_tasks([dict(name=f"{name}{s}", kernel="raster", plan=p, reads=[*own, rec, dr, tr], writes=own,
                      params=mk.params) for s, (p, own) in enumerate(zip(plans, owns))])
    return g, fr, L.tiles


def apply_makeup(m: Machine, frame_rgb: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera,
                 mk: Makeup, device=None, variant: str = "spu"):
    """Run the make-up graph for real (PoCL): (RGB frame with make-up, graph). ``variant``: the build of
    the kernels that runs (``cellsim.runtime.ocl.VARIANTS``); the graph, and what the models time, is
    the same."""
    tiles, g = apply_makeup_tiles(m, rgb_to_tiles(frame_rgb), P, model, cam, mk, device, variant)
    return np.ascontiguousarray(from_tiles(tiles, cam.width, cam.height)[..., :3]), g


def apply_makeup_tiles(m: Machine, frame_tiles: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera,
                       mk: Makeup, device=None, variant: str = "spu", plan: MakeupPlan | None = None):
    """``apply_makeup`` on a frame already in the tile-major RGBA layout (``rgb_to_tiles``), which it
    returns in that layout: the app's frame stays tile-major from the camera's frame to the hair's.
    ``plan``: ``makeup_plan``'s, when the caller has it."""
    from cellsim.runtime import run_functional
    g, fr, _ = makeup_graph(m, frame_tiles, P, model, cam, mk, plan=plan)
    return run_functional(g, device, variant=variant).read(fr, np.uint8), g


def makeup_reference(frame_rgb: np.ndarray, P: np.ndarray, model: FaceModel, cam: Camera,
                     mk: Makeup) -> np.ndarray:
    """The same make-up in numpy: the same triangles (``drawn``), rasterised (nearest triangle,
    perspective-correct barycentrics), each layer sampled and blended in turn, in the kernel's float32
    order."""
    f32 = np.float32
    F = model.faces[drawn(records(P, model, cam), model)]
    tri, bary = rasterise(P, F, cam)
    out = frame_rgb.copy()
    hit = tri >= 0
    b = bary[hit]
    uv = model.uv.astype(f32)[F[tri[hit]]]
    u = uv[:, 0, 0] * b[:, 0] + uv[:, 1, 0] * b[:, 1] + uv[:, 2, 0] * b[:, 2]
    v = uv[:, 0, 1] * b[:, 0] + uv[:, 1, 1] * b[:, 1] + uv[:, 2, 1] * b[:, 2]
    one = f32(1)
    f = np.concatenate([frame_rgb[hit], np.full((int(hit.sum()), 1), 255, np.uint8)], 1).astype(f32)
    table = mk.params[4:].reshape(-1, 8)
    for L, row in zip(mk.layers, table):
        u0, v0, su, sv, wf, hf = (f32(x) for x in row[:6])
        lx, ly = (u - u0) * su, (v - v0) * sv
        inside = (lx >= 0) & (ly >= 0) & (lx < wf) & (ly < hf)
        xf = np.clip(lx[inside] - f32(0.5), f32(0), wf - one)
        yf = np.clip(ly[inside] - f32(0.5), f32(0), hf - one)
        c = bilinear_rgba(L.rgba, xf, yf)
        a = (c[:, 3] / f32(255))[:, None]
        f[inside] = f[inside] * (one - a) + c * a
    out[hit] = np.clip(f[:, :3] + f32(0.5), 0, 255).astype(np.uint8)
    return out
