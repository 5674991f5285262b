"""Silhouettes and their distance.

**Normalisation.** A silhouette is cropped to ``S x S`` pixels centred on its centroid (integer shift), so
the distance compares shapes, not positions; the camera's scale is fixed.

**Weights.** Each foreground pixel ``p`` of a silhouette gets ``w(p) = c(p) * min(4, tau_ref / tau(p))``:

* ``c(p) = 0.5 + exp(-r^2 / (2 (S/4)^2))``, ``r`` the distance from the crop centre: pixels near the centre
  of the silhouette count more (the paper's centre weighting);
* ``tau(p)`` the thickness of the body part at ``p``: for a rendered template, twice the largest distance
  to the part's boundary within the part containing ``p`` (its part label says which); for an observed
  silhouette, which has no labels, twice the largest distance-to-boundary within 2 pixels of ``p``
  (a grey dilation of the distance transform), which is the same quantity for limbs; ``tau_ref`` = 6
  pixels at S = 64 (scaled with S). Thin parts (arms) therefore count as much as thick ones (the torso).

Weights are quantised to 16 levels (``round(2.5 w)``, 0..15, one byte per pixel for the SPE kernel, four
bit planes for the host's tree construction: both give the same integers).

**Distance.** With masks ``m`` and weights ``w`` of a template ``x`` and the observation ``o``::

    d(o, x) = sum_p [m_x & ~m_o] w_x + [m_o & ~m_x] w_o   /   (sum_p m_x w_x + sum_p m_o w_o)

the weighted XOR over the weighted union, in [0, 1]. The SPE kernel (``kernels/silhouette.cl``) computes
the numerator; the two sums of the denominator are per-silhouette constants computed once.
"""
from __future__ import annotations

import cv2
import numpy as np

QUANT = 2.5
LEVELS = 15
MAX_RATIO = 4.0
PLANES = 4


def crop(mask: np.ndarray, S: int, labels: np.ndarray | None = None):
    """Shift a binary mask (and its labels) so its centroid is at the centre of an ``S x S`` crop."""
    ys, xs = np.nonzero(mask)
    out_m = np.zeros((S, S), bool)
    out_l = np.zeros((S, S), np.uint8) if labels is not None else None
    if len(ys) == 0:
        return out_m, out_l
    cy, cx = int(round(ys.mean())), int(round(xs.mean()))
    dy, dx = S // 2 - cy, S // 2 - cx
    y0, y1 = max(0, -dy), min(mask.shape[0], S - dy)
    x0, x1 = max(0, -dx), min(mask.shape[1], S - dx)
    if y1 > y0 and x1 > x0:
        out_m[y0 + dy:y1 + dy, x0 + dx:x1 + dx] = mask[y0:y1, x0:x1]
        if labels is not None:
            out_l[y0 + dy:y1 + dy, x0 + dx:x1 + dx] = labels[y0:y1, x0:x1]
    return out_m, out_l


def centre_weights(S: int) -> np.ndarray:
    yy, xx = np.mgrid[0:S, 0:S] + 0.5
    r2 = (yy - S / 2) ** 2 + (xx - S / 2) ** 2
    return 0.5 + np.exp(-r2 / (2 * (S / 4) ** 2))


def _quantise(w: np.ndarray) -> np.ndarray:
    return np.clip(np.round(w * QUANT), 0, LEVELS).astype(np.uint8)


def template_features(labels: np.ndarray, S: int):
    """(mask bytes 0/255, weight bytes) of a rendered, part-labelled silhouette."""
    m, lab = crop(labels > 0, S, labels)
    tau = np.ones((S, S))
    for part in np.unique(lab[lab > 0]):
        pm = (lab == part).astype(np.uint8)
        dt = cv2.distanceTransform(np.pad(pm, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        tau[lab == part] = max(1.0, 2 * float(dt.max()))
    w = centre_weights(S) * np.minimum(MAX_RATIO, (6.0 * S / 64) / tau)
    return (m * 255).astype(np.uint8), _quantise(w) * m


def observed_features(mask: np.ndarray, S: int):
    """(mask bytes 0/255, weight bytes) of an observed binary silhouette."""
    m, _ = crop(mask.astype(bool), S)
    dt = cv2.distanceTransform(np.pad(m.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    local = cv2.dilate(dt, np.ones((5, 5), np.uint8))
    tau = np.maximum(1.0, 2 * local)
    w = centre_weights(S) * np.minimum(MAX_RATIO, (6.0 * S / 64) / tau)
    return (m * 255).astype(np.uint8), _quantise(w) * m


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


def cost_input(n: int):
    """Real silhouettes for the cost harness: a rendered golf-swing frame as the observation and other
    frames as templates, ``n`` pixels in all (``kernels.registry.XORDIST_SHAPES``)."""
    from cellsim.kernels.registry import XORDIST_SHAPES
    k, S = XORDIST_SHAPES[n]
    from .render import COST_CAMERA, render_reference
    from .assets import bvh_path
    from .body import load_body
    from .bvh import read_bvh
    from .skin import Rig
    body = load_body("M170-92")
    motion = read_bvh(bvh_path("63_07"))
    rig = Rig(body, motion)
    frames = [200] + [60 + 40 * i for i in range(k)]
    R, _ = motion.world(frames)
    Q, p = rig.bone_transforms(R)
    V = rig.pose_vertices(Q, p)
    feats = []
    for i in range(len(frames)):
        lab = render_reference(COST_CAMERA.to_camera(V[i], p[i, 0]), body.faces, body.face_part, COST_CAMERA)
        feats.append(np.concatenate([f.ravel() for f in template_features(lab, S)]))
    return np.concatenate(feats), bytes(16)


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
    from .render import render_reference
    from .dictionary import camera_for
    from .assets import bvh_path
    from .body import load_body
    from .bvh import read_bvh
    from .skin import Rig
    n, S = XORBITS_SHAPES[k]
    body = load_body("M170-92")
    motion = read_bvh(bvh_path("63_07"))
    rig = Rig(body, motion)
    frames = [200] + list(np.linspace(20, 370, n).astype(int))
    R, _ = motion.world(frames)
    Q, p = rig.bone_transforms(R)
    V = rig.pose_vertices(Q, p)
    cam = camera_for(S)
    out = []
    for i in range(len(frames)):
        lab = render_reference(cam.to_camera(V[i], p[i, 0]), body.faces, body.face_part, cam)
        out.append(planes_bytes(pack(*template_features(lab, S))))
    return np.concatenate(out), bytes(16)
