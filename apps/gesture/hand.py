"""Hands posed from MakeHuman's CC0 default rig (finger bones) and rendered as grey images.

The right hand of MakeHuman's base mesh (from the ``anny==0.6.2`` wheel's data, as the motion capture
uses) is cut out by its skin weights (wrist, metacarpals, three bones per finger), posed by bending
finger joints about the hand's lateral axis (linear blend skinning with the rig's weights), and
rendered orthographically from the palm side: triangles painted far to near (``cv2.fillConvexPoly``)
with Lambert shading under a random light, a random skin albedo, over a real photograph. The shapes:

- ``palm``: open hand, fingers straight and spread, thumb out;
- ``fist``: every finger curled, thumb folded over them;
- ``vsign``: index and middle straight and spread, ring and little finger curled, thumb folded.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cellsim.apps.mocap.assets import makehuman_dir
from cellsim.apps.mocap.body import _base, _point, triangles

SHAPES = ("palm", "fist", "vsign")
CURL = (80.0, 95.0, 60.0)            # a curled finger's three joint bends, degrees
# per shape: finger 2..5 bends (per joint) and spread (degrees about the palm normal), thumb bends
POSES = {
    "palm": {"bend": {f: (5.0, 5.0, 3.0) for f in (2, 3, 4, 5)}, "spread": {2: -8, 3: -2, 4: 4, 5: 10},
             "thumb": (0.0, 0.0, 0.0)},
    "fist": {"bend": {f: CURL for f in (2, 3, 4, 5)}, "spread": {}, "thumb": (35.0, 45.0, 40.0)},
    "vsign": {"bend": {2: (0.0, 0.0, 0.0), 3: (0.0, 0.0, 0.0), 4: CURL, 5: CURL}, "spread": {2: -12, 3: 6},
              "thumb": (35.0, 45.0, 40.0)},
}


@dataclass
class Hand:
    V: np.ndarray           # [N, 3] rest vertices of the hand
    F: np.ndarray           # [M, 3] triangles
    W: np.ndarray           # [N, B] skin weights over BONES (rows sum to 1)
    bones: list
    heads: dict             # bone -> rest head position
    u: np.ndarray           # wrist -> fingertips
    a: np.ndarray           # lateral: little finger -> index finger
    n: np.ndarray           # palm normal (out of the palm)
    core: np.ndarray        # [N] the hand's own vertices (not the forearm's): what a render frames


HAND_BONES = ["wrist.R"] + [f"metacarpal{i}.R" for i in range(1, 5)] + \
             [f"finger{f}-{j}.R" for f in range(1, 6) for j in range(1, 4)]
ARM_BONES = ["lowerarm01.R", "lowerarm02.R"]


@lru_cache(maxsize=None)
def load_hand(body: tuple | None = None, forearm: bool = False) -> Hand:
    """The right hand of MakeHuman's base mesh, or of the body ``(gender, weight)`` (0..1 each: MakeHuman's
    macro targets, as the motion capture's bodies; young, average height and muscle), with the forearm
    when ``forearm`` (it stays as it is; a render frames the hand alone, so the forearm leaves the frame)."""
    V, groups = _base()
    if body is not None:
        from cellsim.apps.mocap.body import shape as body_shape
        V = body_shape(float(body[0]), float(body[1]), 0.5, 0.0)
    root = makehuman_dir() / "rigs/standard"
    rig = json.loads((root / "rig.default.json").read_text())
    wts = json.loads((root / "weights.default.json").read_text())["weights"]
    bones = HAND_BONES + (ARM_BONES if forearm else [])
    Wfull = np.zeros((len(V), len(bones)))
    for k, b in enumerate(bones):
        for vi, w in wts.get(b, []):
            Wfull[vi, k] = w
    total = Wfull.sum(1)
    own = Wfull[:, :len(HAND_BONES)].sum(1) >= 0.5
    keep = total >= 0.5
    tri = triangles(groups["body"])
    tri = tri[keep[tri].all(axis=1)]
    used = np.unique(tri)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    heads = {b: _point(V, groups, rig[b]["head"]) for b in HAND_BONES}
    tails = {b: _point(V, groups, rig[b]["tail"]) for b in HAND_BONES}
    W = Wfull[used] / total[used, None]
    u = tails["finger3-3.R"] - heads["wrist.R"]
    u /= np.linalg.norm(u)
    a = heads["finger2-1.R"] - heads["finger5-1.R"]
    a -= (a @ u) * u
    a /= np.linalg.norm(a)
    n = np.cross(u, a)   # out of the palm: fingers curled about -a move this way (checked by rendering)
    return Hand(V[used], remap[tri], W, bones, heads, u, a, n / np.linalg.norm(n), own[used])


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    return cv2.Rodrigues((axis / np.linalg.norm(axis) * np.radians(deg)).reshape(3, 1))[0]


def pose(hand: Hand, shape: str, rng: np.random.Generator | None = None, jitter: float = 0.0) -> np.ndarray:
    """Posed vertices of ``shape`` (bends and spreads jittered by +-``jitter`` degrees)."""
    if shape not in POSES:
        raise ValueError(f"hand shape {shape!r}: shapes are {SHAPES}")
    spec = POSES[shape]
    j = (lambda: rng.uniform(-jitter, jitter)) if rng is not None and jitter else (lambda: 0.0)
    T = {b: (np.eye(3), np.zeros(3)) for b in hand.bones}   # world transform p -> R p + t
    curl_axis = -hand.a      # bending toward the palm (see load_hand)
    for f in range(1, 6):
        if f == 1:
            bends = spec["thumb"]
            axis = -(hand.u + 0.6 * hand.a)       # the thumb folds across the palm
        else:
            bends = spec["bend"][f]
            axis = curl_axis
        Rp, tp = np.eye(3), np.zeros(3)
        for k in range(1, 4):
            b = f"finger{f}-{k}.R"
            h = hand.heads[b]
            R = _rot(axis, bends[k - 1] + j())
            if k == 1 and f > 1:
                R = _rot(hand.n, spec["spread"].get(f, 0.0) + j()) @ R
            hw = Rp @ h + tp                     # the joint where the parent left it
            Rn = R @ Rp
            tn = hw - Rn @ h
            T[b] = (Rn, tn)
            Rp, tp = Rn, tn
    out = np.zeros_like(hand.V)
    for k, b in enumerate(hand.bones):
        R, t = T[b]
        out += hand.W[:, k:k + 1] * (hand.V @ R.T + t)
    return out


def render(hand: Hand, P: np.ndarray, size: int, *, albedo: float, light: np.ndarray, ambient: float,
           roll_deg: float = 0.0, background: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(grey image, mask) of posed vertices ``P`` seen from the palm side, the hand's bounding square
    filling ``size`` x ``size`` with a 6% margin; ``roll_deg`` turns it in the image plane. A forearm, if
    the hand has one, is drawn too but not framed: it leaves the image below the wrist."""
    c = P[hand.core].mean(0)
    rot = _rot(hand.n, roll_deg)
    ax, up = rot @ hand.a, rot @ hand.u
    x = (P - c) @ ax
    y = -(P - c) @ up
    z = (P - c) @ hand.n
    xc, yc = x[hand.core], y[hand.core]
    half = max(np.ptp(xc), np.ptp(yc)) / 2 / 0.88
    cx, cy = (xc.max() + xc.min()) / 2, (yc.max() + yc.min()) / 2
    px = ((x - cx) / half * 0.5 + 0.5) * size
    py = ((y - cy) / half * 0.5 + 0.5) * size
    tri = P[hand.F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
    lw = light / np.linalg.norm(light)
    lam = np.abs(nrm @ (lw[0] * ax + lw[1] * up + lw[2] * hand.n))
    shade = np.clip(albedo * (ambient + (1 - ambient) * lam), 0, 255)
    depth = z[hand.F].mean(1)
    img = np.zeros((size, size), np.uint8) if background is None else background.copy()
    mask = np.zeros((size, size), np.uint8)
    pts = np.stack([px, py], 1)[hand.F] * 16
    for i in np.argsort(depth):           # far first: the palm side (largest z) painted last
        q = pts[i].round().astype(np.int32)
        cv2.fillConvexPoly(img, q, int(shade[i]), lineType=cv2.LINE_AA, shift=4)
        cv2.fillConvexPoly(mask, q, 255, shift=4)
    return img, mask
