"""Face tracking: locate, select a model, then track about 500 points and recover pose and expression.

* **Locate** (first frame): the face with OpenCV's frontal-face cascade on the runtime's SPE detector
  (``apps/gesture/detect.py``), the eyes with OpenCV's eye cascade on the same detector inside the face's
  upper half, the mouth as the darkest row (the lip line) of the face's lower third between the eyes'
  columns (OpenCV's smile cascade uses tilted features, which the evaluator does not support). The nose
  is not detected: it comes from the fitted model.
* **Select** the model (``model.select_model``) from the eyes, the mouth and chin-contour points given as
  input, as in the paper; the initial pose from the frontal fit (``initial_pose``).
* **Track**: every point is a model vertex. Its 8 x 8 template is cut where and when the point was seeded
  (with the point's sub-pixel place in it) and matched each frame over the 20 x 20 window around its
  previous position on the SPEs (``match.py``); the best of the 169 positions, refined to sub-pixel by a
  parabola through its neighbours, places the point. A template is re-cut at the tracked place only when
  its match scores worse than ``REFRESH_MSD`` and ``REFRESH_RATIO`` times its first match (its patch has
  changed: an eyelid closing, a lip stretching), so the points do not drift as a template re-cut every
  frame does (a random walk of the sub-pixel errors).
* **Pose and expression** together, by Gauss-Newton on the SPEs (``pose.py``, ``kernels/pose.cl``):
  rotation, translation and the three expression weights (jaw, blink, smile) from the matched points
  against the model, Huber-weighted, from the previous frame's values; two rounds of two iterations,
  the points more than ``OUTLIER_PX`` (or 2.5 medians) from their reprojection dropped after each.
  (``cv2.solvePnP`` for the pose with a separate expression step did as well: 1.08 px and 0.50 degrees
  on the built-in clip against 1.07 px and 0.44 degrees; the SPE solve gives the phase a counted cost.)
* **Re-seeding**: a point is lost when its best score is poor (mean squared difference over
  ``LOST_MSD``), its match lands on the window's edge, it is an outlier, the fit leaves it more than
  ``KEEP_PX`` from its reprojection (``KEEP_LID_PX`` on an eyelid), its vertex turns away or is hidden,
  or its next window would leave the frame. Each frame the lost points are replaced by the best-textured
  visible vertices (Shi-Tomasi score of their 8 x 8 patch) at their projection, at least ``MIN_GAP``
  pixels from every kept point, whose template lies on the face (its corners ``SUPPORT_PX`` from its
  centre all on the face's skin: ``seed_candidates``).
  The next search window is centred ``PULL`` (10%) of the way from where a point matched to its
  reprojection under the fitted pose and expression (with templates re-cut every frame this pull held
  their drift; a full pull feeds the model's own error back).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine

from .match import OUT, POS, TPL, WIN, match_graph
from .model import FaceModel, select_model
from .render import (MIN_GAP, SUPPORT_PX, Camera, facing, gap_size, project, support_probes,  # noqa: F401
                     surface_at, to_camera)

N_POINTS = 500
LOST_MSD = 600.0            # mean squared grey difference per template pixel
OUTLIER_PX = 3.0
# Gauss-Newton: rounds of iterations, outliers dropped after each round. Two iterations a round track
# as three did (the built-in clip 0.728 / 1.791 px against 0.722 / 1.797, the expression weights' errors
# as low or lower; the second clip and the camera-noise clip within 0.02 px); one lets the blink lag
# (its error 0.016 -> 0.029). docs/FACE.md, round thirteen.
ROUNDS, ITERS = 2, 2
EXPR = ("jaw", "blink", "smile")
HALF = (WIN - TPL) // 2     # 6: the window reaches this far either side of the template
PULL = 0.1                  # kept points move this share of the way to their reprojection
REFRESH_MSD = 150.0         # a template is re-cut where its match scores worse than this (mean squared difference)
REFRESH_RATIO = 3.0         # ... and worse than this many times its first match's score
KEEP_PX = 2.0               # after the fit, a point this far from its reprojection (or 2.5 medians) is re-seeded
KEEP_LID_PX = 2.5           # ... a point on an eyelid (its region weight over 0.05) this far
PROBES = 400                # the best-textured candidates whose templates' support is tested each frame


@dataclass
class Located:
    face: tuple
    eyes: np.ndarray        # [2, 2]: image-left eye first
    mouth: np.ndarray       # [2]
    nose: np.ndarray        # [2]


@lru_cache(maxsize=1)
def _locator_cascades():
    """OpenCV's frontal face and eye cascades, parsed once: ``locate`` only reads them, and the same
    objects let the detector reuse its graphs for them (``detect.cached_graph`` keys a cascade by its
    identity). Parsing the two XML files and building their graphs took about 0.6 s a tracker."""
    from cellsim.apps.gesture.cascade import load_opencv_xml
    return (load_opencv_xml(cv2.data.haarcascades + "haarcascade_frontalface_default.xml"),
            load_opencv_xml(cv2.data.haarcascades + "haarcascade_eye.xml"))


EYE_GAP = (0.28, 0.5)       # the eyes' centres apart, as a share of the face box's width (the clips: 0.36-0.40)
EYE_LEVEL = 0.12            # and at most this share of it apart in height (a frontal start)


def eye_pair(boxes, face_w: int):
    """Of eye boxes (x, y, w, h) in a face box ``face_w`` wide, the two (image-left first) that look like a
    pair of eyes: one each side of the face's middle, level within ``EYE_LEVEL`` of its width, their
    centres ``EYE_GAP`` of it apart, neither more than 1.6 times the other's side; the pair with the most
    area. None when no two qualify."""
    c = [(bx + bw / 2, by + bh / 2, bw, (bx, by, bw, bh)) for bx, by, bw, bh in boxes]
    best, area = None, -1.0
    for lx, ly, lw, lb in c:
        for rx, ry, rw, rb in c:
            if not (lx < face_w / 2 <= rx):
                continue
            if not (EYE_GAP[0] * face_w <= rx - lx <= EYE_GAP[1] * face_w and abs(ry - ly) <= EYE_LEVEL * face_w
                    and max(lw, rw) <= 1.6 * min(lw, rw)):
                continue
            if lw * lb[3] + rw * rb[3] > area:
                best, area = (lb, rb), float(lw * lb[3] + rw * rb[3])
    return best


def locate(m: Machine, gray: np.ndarray, device=None, variant: str = "spu") -> Located:
    """Eyes and mouth in the first frame, on the runtime's detector."""
    from cellsim.apps.gesture.detect import detect, rect_classes, select_groups
    face_c, eye_c = _locator_cascades()
    faces = detect(m, [face_c], gray, min_size=(60, 60), device=device, variant=variant).boxes[face_c.name]
    if not faces:
        raise CellsimError("face: no face found in the first frame")
    x, y, w, h = max(faces, key=lambda r: r[2] * r[3])
    y1 = y + int(h * 0.6)
    roi = np.ascontiguousarray(gray[y:y1, x:x + w])
    raw = detect(m, [eye_c], roi, min_size=(w // 8, w // 8), max_size=(w // 3, w // 3),
                 device=device, variant=variant).raw[eye_c.name]
    # the eyes: a pair of eye boxes that look like two eyes (``eye_pair``) at OpenCV's usual three
    # neighbours, else two, else one (an eye in a compressed frame can have fewer windows); the two
    # largest boxes, as before, were at times one eye twice
    avg, cnt = rect_classes(raw)
    pair, found = None, []
    for need in (3, 2, 1):
        found = select_groups(avg, cnt, need)[0]
        pair = eye_pair(found, w)
        if pair is not None:
            break
    if pair is None and found:
        # one eye found (behind spectacles, in a compressed frame, the other's windows can be missing): the
        # other mirrored across the face box's middle (the start is frontal, and the box centred on the face)
        one = max(found, key=lambda r: r[2] * r[3])
        twin = (w - one[0] - one[2], one[1], one[2], one[3])
        pair = eye_pair([one, twin], w)
    if pair is None:
        raise CellsimError(f"face: found {len(found)} eye box(es) in the face at {(x, y, w, h)}, and no two of "
                           f"them a pair of eyes (one each side of its middle, level, {EYE_GAP[0]} to "
                           f"{EYE_GAP[1]} of its width apart)")
    E = np.array([(x + ex + ew / 2, y + ey + eh / 2) for ex, ey, ew, eh in pair])
    # the lip line: darkest smoothed row of the lower face between the eye columns, 0.6 to 1.5 eye
    # distances below the eyes (every model's mouth is 0.83 to 1.22 below; a face box reaching past the chin
    # gave a collar's shadow instead)
    xa, xb = int(E[0, 0]), int(E[1, 0])
    d = float(np.linalg.norm(E[1] - E[0]))
    ya = int(E[:, 1].mean() + 0.6 * d)
    yb = min(gray.shape[0], y + h, int(E[:, 1].mean() + 1.5 * d))
    prof = cv2.GaussianBlur(gray[ya:yb, xa:xb].astype(np.float32), (0, 0), 2).mean(axis=1)
    mouth = np.array([(E[0, 0] + E[1, 0]) / 2, ya + int(np.argmin(prof)) + 0.5])
    # the nose: the nostrils' line, the darkest row of the middle third between the eyes, from 45% to
    # 85% of the way down from the eye line to the mouth
    ey = E[:, 1].mean()
    na, nb = int(ey + 0.45 * (mouth[1] - ey)), int(ey + 0.85 * (mouth[1] - ey))
    third = (xb - xa) // 3
    nprof = cv2.GaussianBlur(gray[na:nb, xa + third:xb - third].astype(np.float32), (0, 0), 1.5).mean(axis=1)
    nose = np.array([mouth[0], na + int(np.argmin(nprof)) + 0.5])
    return Located((x, y, w, h), E, mouth, nose)


@dataclass
class State:
    model: FaceModel
    R: np.ndarray
    t: np.ndarray
    expr: np.ndarray = field(default_factory=lambda: np.zeros(3))
    idx: np.ndarray = None          # [N] vertex of each point
    pos: np.ndarray = None          # [N, 2] image positions
    ids: np.ndarray = None          # [N] a unique id per point (seeding order)
    next_id: int = 0
    tpl: np.ndarray = None          # [N, 8, 8] each point's template
    toff: np.ndarray = None         # [N, 2] the point's place in its template (from the template's top-left)
    base: np.ndarray = None         # [N] its template's first match score (mean squared difference), NaN before

    def posed(self) -> np.ndarray:
        """The model's vertices at this pose and expression, in the camera's frame."""
        return to_camera(self.model.shape(_expr(self.expr)), self.R, self.t)


def _expr(e) -> dict:
    return dict(zip(EXPR, e))


def initial_pose(model: FaceModel, loc: Located, chin: np.ndarray | None, cam: Camera):
    """The starting pose, facing the camera: distance, roll and position from the frontal fit of the
    model to the eyes' mid-point, the mouth and the chin points (``model.fit_frontal``), or from the eye
    distance when no chin points are given. (A ``cv2.solvePnP`` refinement on the same points tilted the
    head by about 2 degrees: four landmarks, two of them Haar-detected, cannot pin yaw and pitch.)"""
    from .model import fit_frontal
    from .render import C_FLIP
    mid = loc.eyes.mean(0)
    if chin is None:
        el, er = model.landmarks["eye_l"], model.landmarks["eye_r"]
        s = np.linalg.norm(loc.eyes[1] - loc.eyes[0]) / np.linalg.norm(el - er)   # pixels per metre
        roll = np.arctan2(*(loc.eyes[1] - loc.eyes[0])[::-1])
    else:
        S, _ = fit_frontal(model, loc.eyes, loc.mouth, chin, cam.focal)
        s, roll = np.hypot(*S[:, 0]), np.arctan2(S[1, 0], S[0, 0])
        mid = S[:, 2]                               # where the fit puts the model's origin
    z = cam.focal / s
    c, sn = np.cos(roll), np.sin(roll)
    R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]) @ C_FLIP
    t = np.array([(mid[0] - cam.width / 2) * z / cam.focal, (mid[1] - cam.height / 2) * z / cam.focal, z])
    return R, t


def visible(model: FaceModel, V: np.ndarray, R, t, cam: Camera, among: np.ndarray | None = None,
            probes: np.ndarray | None = None, cand: np.ndarray | None = None, device=None,
            work: dict | None = None):
    """Vertices facing the camera and not hidden (z-buffer), eyeballs excluded: bool [N]. ``among``: only
    these vertices can be wanted (the rest come back False); the z-buffer is read only at the candidates'
    pixels (facing, not an eyeball, among those wanted), which gives the same answer for them.

    ``probes`` (pixels [M, 2], integer): also whether the face's own skin is nearest there (a triangle,
    not an eyeball's), read in the same z-buffer pass; then returns (visible, on the face [M]).
    ``cand``: ``facing(model, P, among)``, when the caller has it. ``device``: the z-buffer read as the
    PPE's counted step on the device (``kernels/host.py`` ``surface``), else in numpy
    (``render.surface_at``); ``work``: gets the step's size, (vertices, triangles, distinct pixels
    read), for the models."""
    P = to_camera(V, R, t)
    if cand is None:
        cand = facing(model, P, among)
    out = np.zeros(len(V), bool)
    c = np.nonzero(cand)[0]
    npr = 0 if probes is None else len(probes)
    if not len(c) and not npr:
        return out if probes is None else (out, np.zeros(0, bool))
    x = project(P[c], cam)
    xi = np.clip(x[:, 0].astype(int), 0, cam.width - 1)
    yi = np.clip(x[:, 1].astype(int), 0, cam.height - 1)
    if npr:
        xi = np.concatenate([xi, np.clip(probes[:, 0], 0, cam.width - 1)])
        yi = np.concatenate([yi, np.clip(probes[:, 1], 0, cam.height - 1)])
    if device is None:                                        # the z-buffer at the candidates' pixels
        t_all, b_all = surface_at(P, model.faces, cam, xi, yi)
    else:
        from cellsim.kernels.host import surface
        t_all, b_all = surface(P, model.faces, cam, xi, yi, device)
    if work is not None:
        work["surface"] = (len(V), len(model.faces), len(np.unique(yi * cam.width + xi)))
    t_at, b_at = t_all[:len(c)], b_all[:len(c)]
    ok = t_at >= 0
    Fv = model.faces[np.maximum(t_at, 0)]
    owner = ok & (Fv == c[:, None]).any(1)
    # a vertex is shared by several triangles: also accept when its depth matches the surface there
    zsurf = np.where(ok, (P[Fv, 2] * b_at).sum(1), np.inf)
    near = np.abs(zsurf - P[c, 2]) < 0.004
    out[c] = owner | near
    if probes is None:
        return out
    t_pr = t_all[len(c):]
    return out, (t_pr >= 0) & ~model.eye_faces[np.maximum(t_pr, 0)]


def texture_score(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Shi-Tomasi (min-eigenvalue) score of the 8 x 8 patch centred on each point. Computed over the
    points' box only, with a margin wider than the filters' reach (a 3 x 3 Sobel, then the 8 x 8 block),
    so the scores are those of the whole frame's map (to float rounding: the box filter's running sums
    start elsewhere)."""
    xi = np.clip(pts[:, 0].astype(int), 0, gray.shape[1] - 1)
    yi = np.clip(pts[:, 1].astype(int), 0, gray.shape[0] - 1)
    if not len(xi):
        return np.zeros(0, np.float32)
    x0, y0 = max(0, xi.min() - 16), max(0, yi.min() - 16)
    x1, y1 = min(gray.shape[1], xi.max() + 17), min(gray.shape[0], yi.max() + 17)
    ev = cv2.cornerMinEigenVal(np.ascontiguousarray(gray[y0:y1, x0:x1]), TPL, 3)
    return ev[yi - y0, xi - x0]


def _inside(pts, cam: Camera) -> np.ndarray:
    lo = HALF + TPL
    return (pts[:, 0] >= lo) & (pts[:, 1] >= lo) & (pts[:, 0] < cam.width - lo) & (pts[:, 1] < cam.height - lo)


def _cut_at(gray: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Templates centred at ``pos`` and the points' places in them."""
    tl, _ = windows(pos, cam=None)
    return cut_templates(gray, tl), pos - tl


def _posed(st: State, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """The model at the state's pose and expression: its vertices (model frame) and their projections."""
    V = st.model.shape(_expr(st.expr))
    return V, project(to_camera(V, st.R, st.t), cam)


def seed_candidates(st: State, gray: np.ndarray, cam: Camera, kept_idx: np.ndarray, kept_pos: np.ndarray,
                    limit: int | None, posed: tuple | None = None, device=None,
                    work: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """At the current pose: which of the vertices ``kept_idx`` and the candidates are visible (``visible``:
    bool [N], False for the rest), and the vertices a frame may seed from, best-textured first (Shi-Tomasi
    score of the 8 x 8 patch at each one's projection), at most ``limit`` (None: all): facing, inside the
    frame's margin, not kept, at least ``MIN_GAP`` from every kept point, visible, and with the template's
    four corners on the face's own skin (not the background, an eyeball or the open mouth; read in the
    same z-buffer pass as the visibility). A template that straddles the face's outline or an eye follows
    what is behind it as much as the face. ``posed``: ``_posed(st, cam)``, when the caller has it;
    ``device``: ``visible``'s; ``work`` gets ``visible``'s, the gap test's size (``render.gap_size``) and the
    number of candidates scored."""
    V, P = posed or _posed(st, cam)
    front = facing(st.model, to_camera(V, st.R, st.t), _inside(P, cam))
    cand = np.nonzero(front)[0]
    if work is not None:
        work["exclude"] = (len(kept_idx), len(cand), len(V))
    cand = not_kept(cand, kept_idx)
    if work is not None:
        work["gap"] = gap_size(kept_pos, P[cand], MIN_GAP)
    if len(kept_pos) and len(cand):
        if device is None:
            from scipy.spatial import cKDTree
            cand = cand[cKDTree(kept_pos).query(P[cand])[0] >= MIN_GAP]
        else:                                   # the PPE's counted step (``kernels/host.py`` ``gap``)
            from cellsim.kernels.host import gap
            cand = cand[gap(kept_pos, P[cand], MIN_GAP, device)]
    cand = cand[rank(texture_score(gray, P[cand]))]
    if work is not None:
        work["scored"] = len(cand)
    if limit is not None:
        cand = cand[:limit]
    # the z-buffer read at the vertices whose visibility is asked for: those that may be kept, and the
    # candidates (``visible``'s answer for each is the same as with every facing vertex asked)
    need = np.zeros(len(front), bool)
    need[kept_idx] = True
    need[cand] = True
    vis, on = visible(st.model, V, st.R, st.t, cam, probes=support_probes(P, cand), cand=front & need, device=device,
                      work=work)
    return vis, cand[vis[cand] & on.reshape(-1, 4).all(1)]


def not_kept(cand: np.ndarray, kept_idx: np.ndarray) -> np.ndarray:
    """The candidate vertices that are not kept points, in order (``kernels/host.cl`` fn 22 EXCLUDE, the
    step the models count, gives the same: tests/test_host.py)."""
    return cand[~np.isin(cand, kept_idx)]


def rank(scores: np.ndarray) -> np.ndarray:
    """The candidates' order, best-scored first, ties in their order (fn 23 RANK counts it)."""
    return np.argsort(-scores, kind="stable")


def place(pts: np.ndarray, want: int) -> tuple[np.ndarray, int]:
    """The seeding's greedy placement (fn 24 PLACE counts it): in order, while fewer than ``want`` have
    been added, each candidate (pixels, [n, 2]) that lies at least ``MIN_GAP`` from every one added before
    is added. Returns the added candidates' places in ``pts`` and how many were examined."""
    grid: dict = {}
    new = []
    examined = 0
    for j, q in enumerate(pts):
        if len(new) >= want:
            break
        examined += 1
        gx, gy = int(q[0] // MIN_GAP), int(q[1] // MIN_GAP)
        close = False
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for r in grid.get((gx + dx, gy + dy), ()):
                    if (r[0] - q[0]) ** 2 + (r[1] - q[1]) ** 2 < MIN_GAP ** 2:
                        close = True
                        break
        if close:
            continue
        grid.setdefault((gx, gy), []).append(q)
        new.append(j)
    return np.array(new, int), examined


def seed(st: State, gray: np.ndarray, cam: Camera, keep: np.ndarray | None = None, n: int = N_POINTS,
         order: np.ndarray | None = None, posed: tuple | None = None, work: dict | None = None) -> int:
    """Fill ``st`` up to ``n`` points from the vertices ``seed_candidates`` offers (``order``: what it gave
    the caller at the current pose, and ``posed``, ``_posed(st, cam)``), each new point clear of those
    added before (``place``); returns how many were added. ``work`` gets the candidates ``place``
    examined."""
    posed = posed or _posed(st, cam)
    P = posed[1]
    kept_idx = st.idx[keep] if keep is not None else np.zeros(0, int)
    kept_pos = st.pos[keep] if keep is not None else np.zeros((0, 2))
    if order is None:
        _, order = seed_candidates(st, gray, cam, kept_idx, kept_pos, None, posed)
    at, examined = place(P[order].reshape(-1, 2), n - len(kept_idx))
    if work is not None:
        work["placed"] = examined
    new = np.asarray(order, int)[at]
    kept_ids = st.ids[keep] if keep is not None else np.zeros(0, int)
    st.idx = np.concatenate([kept_idx, new]).astype(int)
    st.pos = np.vstack([kept_pos, P[new]]) if len(new) else kept_pos
    st.ids = np.concatenate([kept_ids, st.next_id + np.arange(len(new))]).astype(int)
    st.next_id += len(new)
    tpl, toff = _cut_at(gray, P[new].reshape(-1, 2))
    base = np.full(len(new), np.nan)
    if keep is not None and st.tpl is not None:
        tpl, toff = np.concatenate([st.tpl[keep], tpl]), np.concatenate([st.toff[keep], toff])
        base = np.concatenate([st.base[keep], base])
    st.tpl, st.toff, st.base = tpl, toff, base
    return len(new)


def _subpix(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Best integer position per point of [N, 13, 13] scores, its parabolic sub-pixel offset, the score."""
    N = len(s)
    flat = s.reshape(N, -1)
    k = np.argmin(flat, axis=1)
    dy, dx = k // POS, k % POS
    best = flat[np.arange(N), k]
    off = np.zeros((N, 2))
    for axis, d in ((0, dx), (1, dy)):
        inner = (d > 0) & (d < POS - 1)
        i = np.nonzero(inner)[0]
        if axis == 0:
            a, c = s[i, dy[i], dx[i] - 1], s[i, dy[i], dx[i] + 1]
        else:
            a, c = s[i, dy[i] - 1, dx[i]], s[i, dy[i] + 1, dx[i]]
        b = best[i]
        den = a - 2 * b + c
        off[i, axis] = np.where(den > 0, 0.5 * (a - c) / np.maximum(den, 1e-9), 0.0)
    edge = (dx == 0) | (dy == 0) | (dx == POS - 1) | (dy == POS - 1)
    return np.stack([dx, dy], 1), off, best, edge


def windows(pos: np.ndarray, cam: Camera | None) -> tuple[np.ndarray, np.ndarray]:
    """Template top-left (the 8 x 8 patch centred at each point) and search-window top-left."""
    tl = np.floor(pos - TPL / 2 + 0.5).astype(int)
    return tl, tl - HALF


def cut_templates(gray: np.ndarray, tl: np.ndarray) -> np.ndarray:
    r = np.arange(TPL)
    return gray[tl[:, 1, None, None] + r[None, :, None], tl[:, 0, None, None] + r[None, None, :]]


@dataclass
class FrameResult:
    tracked: np.ndarray      # [N, 2] matched positions this frame
    idx: np.ndarray          # [N] their vertices
    ids: np.ndarray          # [N] their ids
    ok: np.ndarray           # [N] kept (not lost)
    R: np.ndarray
    t: np.ndarray
    expr: np.ndarray
    reseeded: int
    seeded_ids: np.ndarray   # points seeded on this frame, for the next one: ids and positions
    seeded_pos: np.ndarray
    corners: np.ndarray      # [N, 2] the search windows matched (for timing)
    templates: np.ndarray
    graph: object = None     # the matching graph this frame ran (the same plan the models time)
    pose_points: list = None  # points in each Gauss-Newton round
    visibility: tuple = None  # the z-buffer read's size: (vertices, triangles, distinct pixels), for the models
    scored: int = None        # the candidates whose texture was scored (the re-seeding's Shi-Tomasi scores)
    gap: tuple = None         # the seeds' gap test's size (kept points, candidates, grid cells), for the models
    seeding: tuple = None     # the re-seeding's other sizes: (kept points, facing candidates, mesh vertices,
    #                           candidates the placement examined, points fitted: the keep median's), for the models


def fit(st: State, x: np.ndarray, idx: np.ndarray, cam: Camera, parts_fn, rounds: int = ROUNDS,
        iters: int = ITERS):
    """Pose and expression together by Gauss-Newton (``pose.py``): ``parts_fn(header, records)`` gives the
    normal equations' parts (the SPE tasks, or the numpy reference). ``rounds`` of ``iters`` iterations;
    after each round the points more than ``OUTLIER_PX`` (or 2.5 medians) from their reprojection are
    dropped. Returns the inlier mask and each round's point count."""
    from .pose import header, records, solve_step
    R, t, e = st.R, st.t, st.expr.copy()
    inl = np.ones(len(idx), bool)
    counts = []
    for _ in range(rounds):
        if inl.sum() < 6:
            break
        recs = records(st.model, idx[inl], x[inl])
        counts.append(len(recs))
        for _ in range(iters):
            try:
                R, t, e, _ = solve_step(parts_fn(header(R, t, e, cam), recs), R, t, e)
            except np.linalg.LinAlgError:
                raise CellsimError(f"face: the pose fit is singular with {len(recs)} points") from None
        V = st.model.shape(_expr(e))
        res = np.linalg.norm(project(to_camera(V[idx], R, t), cam) - x, axis=1)
        inl = res < max(OUTLIER_PX, 2.5 * np.median(res))
    st.R, st.t, st.expr = R, t, e
    return inl, counts


class Tracker:
    """Holds the state between frames; ``step`` tracks one frame on the runtime."""

    def __init__(self, m: Machine, first_rgb: np.ndarray, cam: Camera, chin: np.ndarray | None,
                 device=None, models=None, n_points: int = N_POINTS, variant: str = "spu"):
        from .model import load_model
        self.m, self.cam, self.device, self.n = m, cam, device, n_points
        self.variant = variant                   # the kernels' build the host runs (runtime/ocl.py VARIANTS)
        gray = cv2.cvtColor(first_rgb, cv2.COLOR_RGB2GRAY)
        self.loc = locate(m, gray, device, variant)
        if chin is not None and len(chin):
            model, self.selection = select_model(self.loc.eyes, self.loc.mouth, chin, cam.focal, models)
        else:
            model, self.selection, chin = load_model("neutral"), {}, None
        R, t = initial_pose(model, self.loc, chin, cam)
        self.st = State(model, R, t)
        from .pose import SpePose
        self.pose = SpePose(m, device, variant)
        seed(self.st, gray, cam, n=n_points)

    def step(self, rgb: np.ndarray) -> FrameResult:
        st, cam = self.st, self.cam
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        _, corners = windows(st.pos, cam)
        tpl, toff = st.tpl, st.toff
        from cellsim.runtime import run_functional
        g, sc = match_graph(self.m, gray, tpl, corners)
        raw = run_functional(g, self.device, variant=self.variant).read(sc, np.uint32).reshape(len(tpl), OUT)[:, :POS * POS]
        scores = raw.reshape(-1, POS, POS).astype(np.float32)
        d, off, best, edge = _subpix(scores)
        tracked = corners + d + off + toff                   # the point's place in its template moved with it
        ok = (best / (TPL * TPL) < LOST_MSD) & ~edge
        inl = np.zeros(len(ok), bool)
        counts: list = []
        if ok.sum() >= 6:
            inl[ok], counts = fit(st, tracked[ok], st.idx[ok], cam, self.pose)
        ok &= inl
        posed = _posed(st, cam)
        P = posed[1]
        new_pos = (1 - PULL) * tracked + PULL * P[st.idx]
        _, c = windows(new_pos, cam)                         # next frame's window must stay in the frame
        fits = (c[:, 0] >= 0) & (c[:, 1] >= 0) & (c[:, 0] + WIN <= cam.width) & (c[:, 1] + WIN <= cam.height)
        # visibility, and the seeding candidates (those clear of the points that may be kept)
        from cellsim.runtime import get_device
        work: dict = {}
        vis, order = seed_candidates(st, gray, cam, st.idx[ok & fits], new_pos[ok & fits], PROBES, posed,
                                     self.device or get_device(), work)
        # a point the fit leaves more than KEEP_PX from its reprojection (or 2.5 medians of them) is re-seeded;
        # an eyelid's, which the blink's fit follows a frame late, more than KEEP_LID_PX
        off = np.linalg.norm(tracked - P[st.idx], axis=1)
        lim = np.where(st.model.regions["eyelids"][st.idx] > 0.05, KEEP_LID_PX, KEEP_PX)
        near = off < np.maximum(lim, 2.5 * float(np.median(off[ok]))) if ok.any() else ok
        work["fitted"] = int(ok.sum())
        keep = ok & vis[st.idx] & fits & near
        result = (tracked, st.idx.copy(), st.ids.copy(), keep.copy())
        st.pos = new_pos
        msd = best / (TPL * TPL)                             # templates whose appearance has changed
        st.base = np.where(np.isnan(st.base), msd, st.base)  # (an eyelid closing) are re-cut here
        stale = keep & (msd > np.maximum(REFRESH_MSD, REFRESH_RATIO * st.base))
        if stale.any():
            st.tpl, st.toff, st.base = st.tpl.copy(), st.toff.copy(), st.base.copy()
            st.tpl[stale], st.toff[stale] = _cut_at(gray, new_pos[stale])   # (at the match: 0.87 px, worse)
            st.base[stale] = np.nan
        added = seed(st, gray, cam, keep=keep, n=self.n, order=order, posed=posed, work=work)
        return FrameResult(*result, st.R.copy(), st.t.copy(), st.expr.copy(), added,
                           st.ids[-added:] if added else st.ids[:0], st.pos[-added:] if added else st.pos[:0],
                           corners, tpl, g, counts, work["surface"], work["scored"], work["gap"],
                           (*work["exclude"], work["placed"], work["fitted"]))
