"""Silhouettes and their distance.

**Normalisation.** Silhouettes are compared as ``S x S`` crops centred on their centroid, so the distance
compares shapes, not positions; the camera's scale is fixed (the person stands at the camera's working
distance). Both sides are resampled the same way, so equal shapes give equal crops (docs/MOCAP.md has the
measurements that chose this):

* a template is rendered at ``SUPERSAMPLE`` (k = 4) times the template scale, ``kS x kS`` pixels with the
  root at the centre; an observed mask is resized to k times the template scale (area averaging when it
  shrinks, then > 1/2);
* the fine mask is shifted by its **sub-pixel centroid** (a bilinear warp of the coverage) so the centroid
  lands on the crop's centre, then block-averaged k x k to the ``S x S`` coverage; a pixel is foreground
  where its coverage is at least 1/2 (anti-aliased, not point-sampled).

**Weights.** Each foreground pixel ``p`` of a silhouette gets ``w(p) = c(p) * min(4, tau_ref / tau(p))``:

* ``c(p) = 0.5 + exp(-r^2 / (2 (S/4)^2))``, ``r`` the distance from the crop centre: pixels near the centre
  of the silhouette count more (the paper's centre weighting);
* ``tau(p)`` the thickness of the body part at ``p`` (template pixels, the coverage-weighted mean over the
  fine pixels of ``p``): for a rendered template, twice the largest distance to the part's boundary within
  the part containing the fine pixel (its part label says which); for an observed silhouette, which has no
  labels, twice the largest distance-to-boundary within 2 template pixels (a grey dilation of the distance
  transform), which is the same quantity for limbs; ``tau_ref`` = 6 pixels at S = 64 (scaled with S). Thin
  parts (arms) therefore count as much as thick ones (the torso).

Weights are quantised to 16 levels (``round(2.5 w)``, 0..15, one byte per pixel for the SPE kernel, four
bit planes for the host's tree construction: both give the same integers).

**Distance.** With masks ``m`` and weights ``w`` of a template ``x`` and the observation ``o``::

    d(o, x) = sum_p [m_x & ~m_o] w_x + [m_o & ~m_x] w_o   /   (sum_p m_x w_x + sum_p m_o w_o)

the weighted XOR over the weighted union, in [0, 1]. The SPE kernel (``kernels/silhouette.cl``) computes
the numerator; the two sums of the denominator are per-silhouette constants computed once.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .render import SUPERSAMPLE  # noqa: F401  (re-exported: the silhouette code's scale)

QUANT = 2.5
LEVELS = 15
MAX_RATIO = 4.0
PLANES = 4


@dataclass
class Aligned:
    """One silhouette's features: mask bytes (0/255) and weight bytes, ``S x S``, and ``shift``, the
    (x, y) offset in fine pixels that moved its centroid onto the crop centre."""
    mask: np.ndarray
    weight: np.ndarray
    shift: tuple


def centre_weights(S: int) -> np.ndarray:
    yy, xx = np.mgrid[0:S, 0:S] + 0.5
    r2 = (yy - S / 2) ** 2 + (xx - S / 2) ** 2
    return 0.5 + np.exp(-r2 / (2 * (S / 4) ** 2))


def _quantise(w: np.ndarray) -> np.ndarray:
    return np.clip(np.round(w * QUANT), 0, LEVELS).astype(np.uint8)


def align(fine: np.ndarray, tau_fine: np.ndarray, S: int, k: int = SUPERSAMPLE) -> Aligned:
    """A fine binary mask (k times the template scale, any size) and its part thickness (fine pixels) to
    the centred, anti-aliased ``S x S`` features."""
    ys, xs = np.nonzero(fine)
    if len(ys) == 0:
        z = np.zeros((S, S), np.uint8)
        return Aligned(z, z.copy(), (0.0, 0.0))
    dx, dy = k * S / 2 - (xs.mean() + 0.5), k * S / 2 - (ys.mean() + 0.5)
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    cov = cv2.warpAffine(fine.astype(np.float32), M, (k * S, k * S), flags=cv2.INTER_LINEAR)
    tw = cv2.warpAffine(np.where(fine, tau_fine, 0).astype(np.float32), M, (k * S, k * S), flags=cv2.INTER_LINEAR)
    csum = cov.reshape(S, k, S, k).sum(axis=(1, 3))
    m = csum >= k * k / 2
    tau = np.maximum(1.0, tw.reshape(S, k, S, k).sum(axis=(1, 3)) / np.maximum(1e-6, csum) / k)
    w = centre_weights(S) * np.minimum(MAX_RATIO, (6.0 * S / 64) / tau)
    return Aligned((m * 255).astype(np.uint8), _quantise(w) * m, (float(dx), float(dy)))


def template_features(labels: np.ndarray, S: int) -> Aligned:
    """Features of a part-labelled rendering at ``SUPERSAMPLE`` times the template scale (``kS x kS``).
    A part's thickness is twice (1 + the largest distance from its pixels to its boundary ring): one
    distance transform to the pixels whose 4-neighbours are not all of their own part."""
    lab = np.pad(labels, 1)
    c = lab[1:-1, 1:-1]
    inner = (c > 0) & (lab[:-2, 1:-1] == c) & (lab[2:, 1:-1] == c) & (lab[1:-1, :-2] == c) & (lab[1:-1, 2:] == c)
    dt = cv2.distanceTransform(inner.astype(np.uint8), cv2.DIST_L2, 3)
    top = np.zeros(256, np.float32)
    np.maximum.at(top, labels.ravel(), dt.ravel())
    return align(labels > 0, np.maximum(1.0, 2 * (top[labels] + 1)), S)


def observed_fine(mask: np.ndarray, scale: float, k: int = SUPERSAMPLE) -> np.ndarray:
    """An observed binary mask resampled to ``k`` times the template scale (``scale``: template pixels per
    frame pixel)."""
    f = k * scale
    interp = cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
    return cv2.resize(mask.astype(np.float32), None, fx=f, fy=f, interpolation=interp) >= 0.5


def observed_features(mask: np.ndarray, S: int, scale: float) -> Aligned:
    """Features of an observed binary silhouette (frame pixels; ``scale`` template pixels per frame pixel)."""
    fine = observed_fine(mask, scale)
    dt = cv2.distanceTransform(np.pad(fine.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    r = 4 * SUPERSAMPLE + 1                        # within 2 template pixels
    local = cv2.dilate(dt, np.ones((r, r), np.uint8))
    a = align(fine, np.maximum(1.0, 2 * local), S)
    f = SUPERSAMPLE * scale
    a.centroid = ((SUPERSAMPLE * S / 2 - a.shift[0]) / f, (SUPERSAMPLE * S / 2 - a.shift[1]) / f)
    return a


def numerators_reference(obs, templates) -> np.ndarray:
    """Exact integer numerators (what the kernel computes) for templates ``[K, 2, S*S]`` (uint8)."""
    mo, wo = obs[0].astype(np.uint8).ravel(), obs[1].astype(np.uint8).ravel()
    mx, wx = templates[:, 0].reshape(len(templates), -1), templates[:, 1].reshape(len(templates), -1)
    a = wx & mx & ~mo[None]
    b = wo[None] & mo[None] & ~mx
    return (a.astype(np.uint32) + b).sum(axis=1)


def denominator_part(feat) -> int:
    m, w = feat
    return int((w.astype(np.uint32) * (m > 0)).sum())


def distances(num: np.ndarray, den_obs: int, den_templates: np.ndarray) -> np.ndarray:
    return num / np.maximum(1, den_obs + den_templates)


def _cost_templates(frames: list, S: int) -> list:
    """Features of golf-swing frames rendered by the numpy reference at the dictionary's fine scale (real
    silhouettes for the cost harness)."""
    from .assets import bvh_path
    from .body import load_body
    from .bvh import read_bvh
    from .render import fine_camera, render_reference
    from .skin import Rig
    body = load_body("M170-92")
    motion = read_bvh(bvh_path("63_07"))
    rig = Rig(body, motion)
    R, _ = motion.world(frames)
    Q, p = rig.bone_transforms(R)
    V = rig.pose_vertices(Q, p)
    cam = fine_camera(S)
    return [template_features(render_reference(cam.to_camera(V[i], p[i, 0]), body.faces, body.face_part, cam), S)
            for i in range(len(frames))]


def cost_input(n: int):
    """Real silhouettes for the cost harness: a rendered golf-swing frame as the observation and other
    frames as templates, ``n`` pixels in all (``kernels.registry.XORDIST_SHAPES``)."""
    from cellsim.kernels.registry import XORDIST_SHAPES
    k, S = XORDIST_SHAPES[n]
    feats = _cost_templates([200] + [60 + 40 * i for i in range(k)], S)
    return np.concatenate([np.concatenate([f.mask.ravel(), f.weight.ravel()]) for f in feats]), bytes(16)


# ---------------------------------------------------------------------------- bit planes (host side)
def pack(mask_bytes: np.ndarray, weight_bytes: np.ndarray) -> np.ndarray:
    """One silhouette as ``[1 + PLANES, words]`` uint64: its mask bits, then weight bit-planes 0..3."""
    m = np.packbits(mask_bytes.ravel() > 0)
    planes = [np.packbits(((weight_bytes.ravel() >> k) & 1).astype(bool)) for k in range(PLANES)]
    return np.stack([m, *planes]).view(np.uint64)


def weighted_area(packed: np.ndarray) -> np.ndarray:
    """sum_p m(p) w(p) of packed silhouettes ``[..., 1 + PLANES, words]``."""
    planes = packed[..., 1:, :]
    counts = np.bitwise_count(planes).sum(axis=-1).astype(np.int64)
    return (counts * (1 << np.arange(PLANES))).sum(axis=-1)


def numerators_packed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Weighted XOR numerators between packed ``a [..., 5, W]`` and ``b [..., 5, W]`` (broadcasting), equal
    to the kernel's: sum w_a [m_a & ~m_b] + w_b [m_b & ~m_a]."""
    ma, mb = a[..., :1, :], b[..., :1, :]
    ta = np.bitwise_count(a[..., 1:, :] & ~mb).sum(axis=-1).astype(np.int64)
    tb = np.bitwise_count(b[..., 1:, :] & ~ma).sum(axis=-1).astype(np.int64)
    return ((ta + tb) * (1 << np.arange(PLANES))).sum(axis=-1)


def distance_packed(a, b, area_a=None, area_b=None) -> np.ndarray:
    area_a = weighted_area(a) if area_a is None else area_a
    area_b = weighted_area(b) if area_b is None else area_b
    return numerators_packed(a, b) / np.maximum(1, area_a + area_b)


def planes_bytes(packed: np.ndarray) -> np.ndarray:
    """Packed silhouettes ``[..., 5, words]`` as the bit-plane bytes the SPE kernel reads (plane-major)."""
    return np.ascontiguousarray(packed).view(np.uint8).reshape(packed.shape[:-2] + (-1,))


def cost_input_bits(k: int):
    """Real bit-plane silhouettes for the cost harness: observation + k templates at 48 x 48."""
    from cellsim.kernels.registry import XORBITS_SHAPES
    n, S = XORBITS_SHAPES[k]
    feats = _cost_templates([200] + list(np.linspace(20, 370, n).astype(int)), S)
    return np.concatenate([planes_bytes(pack(f.mask, f.weight)) for f in feats]), bytes(16)
