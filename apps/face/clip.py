"""The built-in face clip with ground truth: a textured face model rendered with known head motion and
expressions over a real photograph.

* **Texture.** scikit-image's ``astronaut`` photograph (a real face), projected frontally onto the head:
  the affine map that takes the model's eyes and mouth to the photograph's (found by OpenCV's eye and
  smile cascades inside its frontal-face detection) sends every texture coordinate to the photograph.
  This is asset preparation, not the tracked work, so it uses OpenCV's cascades directly.
* **Motion** (90 frames at 30 fps, 3 s): yaw 25 sin(2 pi t / 3 s), pitch 10 sin(2 pi t / 2 s), roll
  8 sin(2 pi t / 2.5 s) degrees, a sideways and vertical drift of up to 3 and 1.5 cm, starting frontal
  at 0.6 m; the jaw opens (to 0.5) around 1.5 s, the eyes blink at 1 s and 2.3 s, a smile (0.8) from 2 s.
* **Shading**: 0.75 + 0.25 max(0, n . l), a light from the upper left of the camera; the eyeballs are the
  photograph's eyes too; back faces (the inside of the lips) are darkened.
* **Background**: scikit-image's ``coffee`` photograph, resized to the frame.

Frames are cached under ``~/.cache/cellsim/face/`` (``clip-<key>.npz``).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cellsim.paths import cache_dir, cache_file
from cellsim.errors import CellsimError

from .model import FaceModel, chin_contour, load_model
from .render import (LIGHT, Camera, project, rasterise, rotation, sample_bilinear, surface_at, to_camera,
                     vertex_normals)

TEX = 256
FPS = 30
CLIP_FRAMES = 90


# The clips: the built-in one, and a second made from another photograph on another model over another
# background (``--second-clip``), to check that the tracker's figures are not the first clip's alone.
CLIPS = {
    "builtin": {"photo": "astronaut", "model": "round", "background": "coffee"},
    "second": {"photo": "grace_hopper", "model": "oval", "background": "rocket"},
}
PHOTOS = {"astronaut": "scikit-image's data.astronaut() (Eileen Collins)",
          "grace_hopper": "matplotlib's sample_data/grace_hopper.jpg (Grace Hopper)"}


def photograph(name: str) -> np.ndarray:
    """A face photograph shipped in an installed wheel (RGB uint8)."""
    if name == "astronaut":
        from skimage import data
        return data.astronaut()
    if name == "grace_hopper":
        import matplotlib.cbook as cbook
        with cbook.get_sample_data("grace_hopper.jpg") as f:
            return cv2.cvtColor(cv2.imdecode(np.frombuffer(f.read(), np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    raise CellsimError(f"no face photograph {name!r}: one of {', '.join(PHOTOS)}")


@lru_cache(maxsize=None)
def face_texture(photo: str = "astronaut") -> np.ndarray:
    """The TEX x TEX RGB texture over the models' planar texture coordinates (uint8), from ``photo``."""
    rgb = photograph(photo)
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    casc = lambda n: cv2.CascadeClassifier(cv2.data.haarcascades + n)   # noqa: E731
    faces = casc("haarcascade_frontalface_default.xml").detectMultiScale(g, 1.1, 5)
    if not len(faces):
        raise CellsimError(f"face texture: no face found in the {photo} photograph")
    x, y, w, h = max(faces, key=lambda r: r[2] * r[3])
    upper = g[y:y + h // 2 + h // 10, x:x + w]

    def one_each_side(found):
        """The largest eye box in each half of the face (a cascade may find one eye twice)."""
        sides = [[e for e in found if (e[0] + e[2] / 2 < w / 2) == left] for left in (True, False)]
        return [max(side, key=lambda r: r[2] * r[3]) for side in sides if side]
    eyes = one_each_side(casc("haarcascade_eye.xml").detectMultiScale(upper, 1.05, 5))
    if len(eyes) < 2:                 # behind spectacles
        eyes = one_each_side(casc("haarcascade_eye_tree_eyeglasses.xml").detectMultiScale(upper, 1.05, 3))
    mouths = casc("haarcascade_smile.xml").detectMultiScale(g[y + h // 2:y + h, x:x + w], 1.1, 10)
    if len(eyes) < 2 or not len(mouths):
        raise CellsimError(f"face texture: the {photo} photograph's eyes or mouth were not found")
    ec = sorted([(x + ex + ew / 2, y + ey + eh / 2) for ex, ey, ew, eh in eyes])   # image left first
    mx, my, mw, mh = max(mouths, key=lambda r: r[2] * r[3])
    mc = (x + mx + mw / 2, y + h // 2 + my + mh / 2)
    m = load_model("neutral")
    # model plane (x, -y): the model's right eye (x < 0) is on the image's left
    src = np.float32([m.landmarks["eye_r"][:2] * [1, -1], m.landmarks["eye_l"][:2] * [1, -1],
                      m.landmarks["mouth"][:2] * [1, -1]])
    A = cv2.getAffineTransform(src, np.float32([ec[0], ec[1], mc]))
    # texture pixel (i, j) -> uv -> neutral plane point -> photograph
    from .model import _base, _topology, cube_centre, UNIT   # the planar map's bounding box
    V0, groups = _base()
    used, _, _ = _topology()
    ref = np.array([cube_centre(V0, groups, "joint-l-eye"), cube_centre(V0, groups, "joint-r-eye")]).mean(0)
    Q = (V0[used] - ref) * UNIT
    lo, hi = Q[:, :2].min(0), Q[:, :2].max(0)
    j, i = np.meshgrid(np.arange(TEX) + 0.5, np.arange(TEX) + 0.5)
    px = lo[0] + j / TEX * (hi[0] - lo[0])
    py = -(hi[1] - i / TEX * (hi[1] - lo[1]))
    mx_ = (A[0, 0] * px + A[0, 1] * py + A[0, 2]).astype(np.float32)
    my_ = (A[1, 0] * px + A[1, 1] * py + A[1, 2]).astype(np.float32)
    return cv2.remap(rgb, mx_, my_, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def background(cam: Camera, name: str = "coffee") -> np.ndarray:
    """One of scikit-image's photographs, resized to the frame."""
    from skimage import data
    return cv2.resize(getattr(data, name)(), (cam.width, cam.height), interpolation=cv2.INTER_AREA)


@dataclass
class Truth:
    model: str
    R: np.ndarray          # [T, 3, 3]
    t: np.ndarray          # [T, 3]
    angles: np.ndarray     # [T, 3] yaw, pitch, roll degrees
    expr: np.ndarray       # [T, 3] jaw, blink, smile


def motion(n: int = CLIP_FRAMES, fps: int = FPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / fps
    ang = np.stack([25 * np.sin(2 * np.pi * t / 3), 10 * np.sin(2 * np.pi * t / 2),
                    8 * np.sin(2 * np.pi * t / 2.5)], 1)
    tr = np.stack([0.03 * np.sin(2 * np.pi * t / 3.5), 0.015 * np.sin(2 * np.pi * t / 2.8),
                   0.6 + 0.03 * np.sin(2 * np.pi * t / 3)], 1)
    jaw = 0.5 * np.exp(-((t - 1.5) / 0.25) ** 2)
    blink = np.exp(-((t - 1.0) / 0.05) ** 2) + np.exp(-((t - 2.3) / 0.05) ** 2)
    smile = 0.8 * np.clip((t - 2.0) / 0.3, 0, 1)
    return ang, tr, np.stack([jaw, np.clip(blink, 0, 1), smile], 1)


def render_face(model: FaceModel, R, t, expr, cam: Camera, bg: np.ndarray, tex: np.ndarray) -> np.ndarray:
    """One frame: the textured, shaded model over ``bg`` (uint8 RGB)."""
    V = model.shape(dict(zip(("jaw", "blink", "smile"), expr)))
    P = to_camera(V, R, t)
    tri, bary = rasterise(P, model.faces, cam)
    out = bg.astype(np.float32).copy()
    hit = tri >= 0
    T = tri[hit]
    b = bary[hit]
    Fv = model.faces[T]
    uv = (model.uv[Fv] * b[..., None]).sum(1)
    col = sample_bilinear(tex, uv[:, 0], uv[:, 1])
    N = vertex_normals(P, model.faces)
    n = (N[Fv] * b[..., None]).sum(1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    light = LIGHT
    facing = n[:, 2] < 0                     # normal toward the camera (camera looks down +z)
    shade = np.where(facing, 0.75 + 0.25 * np.maximum(0, n @ light), 0.25)
    out[hit] = col * shade[:, None]
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def clip_key(model: str, n: int, cam: Camera, photo: str = "astronaut", bg: str = "coffee") -> str:
    """The cache key: the code that renders it (this module, the model's and the renderer's source), the
    frame count, the camera, and the bytes of what is rendered
    (the model's vertices, blend shapes, texture coordinates and the texture), so a change to the models
    re-renders the clip instead of scoring the tracker against a stale one."""
    m = load_model(model)
    from cellsim.paths import code_key
    from . import model as model_mod, render as render_mod
    h = hashlib.sha1(f"{code_key(__file__, model_mod.__file__, render_mod.__file__)} {model} {n} {cam} {photo} "
                     f"{bg}".encode())
    for a in (m.vertices, m.faces, m.uv, *m.blend.values(), face_texture(photo)):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def builtin_clip(model: str | None = None, n: int = CLIP_FRAMES, cam: Camera = Camera(), progress: bool = True,
                 clip: str = "builtin"):
    """(frames [T, H, W, 3] uint8 RGB, Truth, Camera), rendered once and cached; the first ``n`` frames
    (the motion is a function of time, so a shorter clip is the longer one's start). ``clip``: which of
    ``CLIPS`` (its photograph, model and background); ``model`` overrides its model."""
    if clip not in CLIPS:
        raise CellsimError(f"no face clip {clip!r}: one of {', '.join(CLIPS)}")
    spec = CLIPS[clip]
    model = model or spec["model"]
    ang, tr, expr = motion(n)
    Rs = np.array([rotation(*a) for a in ang])
    truth = Truth(model, Rs, tr, ang, expr)
    path = cache_dir() / "face" / f"clip-{clip_key(model, n, cam, spec['photo'], spec['background'])}.npz"
    if path.exists():
        return np.load(path)["frames"], truth, cam
    m = load_model(model)
    tex, bg = face_texture(spec["photo"]), background(cam, spec["background"])
    it = range(n)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"rendering the {clip} face clip", unit="frame", leave=False)
    frames = np.stack([render_face(m, Rs[i], tr[i], expr[i], cam, bg, tex) for i in it])
    with cache_file(path) as tmp:
        np.savez_compressed(tmp, frames=frames)
    return frames, truth, cam


def first_chin(truth, cam: Camera) -> np.ndarray:
    """The chin-contour points an operator would enter on a built-in clip's first frame (the paper's model
    selection takes them as input): the clip's own model at its first pose, as ``model.chin_contour``."""
    tm = load_model(truth.model)
    P0 = project(to_camera(tm.vertices, truth.R[0], truth.t[0]), cam)
    mouth0 = project(to_camera(tm.landmarks["mouth"][None], truth.R[0], truth.t[0]), cam)[0]
    return chin_contour(P0, mouth0, tm)


class Anchors:
    """Ground truth for tracked points: a point seeded at image position p on frame i is the surface
    point of the true face under p's pixel centre's triangle (its barycentrics at p itself) on that frame;
    its true position on any later frame is that surface point's projection under the true pose and
    expression. Points seeded off the true face have no ground truth and are not scored."""

    def __init__(self, truth: Truth, cam: Camera):
        self.truth, self.cam = truth, cam
        self.model = load_model(truth.model)
        self.tri: dict[int, int] = {}
        self.bary: dict[int, np.ndarray] = {}

    def _P(self, i: int) -> np.ndarray:
        tr = self.truth
        V = self.model.shape(dict(zip(("jaw", "blink", "smile"), tr.expr[i])))
        return to_camera(V, tr.R[i], tr.t[i])

    def add(self, i: int, ids: np.ndarray, pos: np.ndarray) -> None:
        if not len(ids):
            return
        P = self._P(i)
        S = project(P, self.cam)
        xi = np.clip(pos[:, 0].astype(int), 0, self.cam.width - 1)
        yi = np.clip(pos[:, 1].astype(int), 0, self.cam.height - 1)
        tri, _ = surface_at(P, self.model.faces, self.cam, xi, yi)     # the true surface at the seeds' pixels
        for k, p, t in zip(ids, pos, tri):
            if t < 0 or self.model.eye_faces[t]:
                continue
            a, b, c = S[self.model.faces[t]]
            # screen barycentrics at p, turned perspective-correct into the surface point's weights
            M = np.array([[a[0] - c[0], b[0] - c[0]], [a[1] - c[1], b[1] - c[1]]])
            w01 = np.linalg.solve(M, p - c)
            w = np.array([w01[0], w01[1], 1 - w01.sum()])
            iz = 1 / P[self.model.faces[t], 2]
            q = w * iz
            self.tri[int(k)] = int(t)
            self.bary[int(k)] = q / q.sum()

    def where(self, i: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True positions on frame i of the anchored ids: (positions [M, 2], mask of ids anchored)."""
        have = np.array([int(k) in self.tri for k in ids], bool)
        if not have.any():
            return np.zeros((0, 2)), have
        P = self._P(i)
        T = np.array([self.tri[int(k)] for k in ids[have]])
        B = np.array([self.bary[int(k)] for k in ids[have]])
        X = (P[self.model.faces[T]] * B[..., None]).sum(1)
        return project(X, self.cam), have
