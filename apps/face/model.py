"""The 11 face models: MakeHuman's CC0 head (``base.obj``) with its head-shape targets, the CC0 facial blend
shapes of ``faceunits01`` (jaw open, blink, smile), landmarks, make-up regions and texture coordinates.

* **Mesh.** The body group's quads whose centre lies above the neck joint and in front of a plane 5 cm
  behind the eyes (the face, forehead, cheeks, jaw and chin; the ears and the back of the head are left
  out), triangulated, plus the two eyeball helpers: about 6,300 triangles, the same topology for every
  model.
* **Models.** The neutral head and ten head-shape targets at full weight (oval, round, square, ...; two
  are MakeHuman's horizontal scale targets: thin and wide). Each is **size-normalised**: scaled so its
  eye-line-to-mouth distance equals the neutral head's, then centred on the mid-point of the eyes.
  Coordinates are metres, x to the model's left (image right when it faces the camera), y up, z out of
  the face toward the camera.
* **Blend shapes** (per-vertex displacements, in the same normalised metres): ``jaw`` (jawOpen),
  ``blink`` (eyeBlinkLeft + eyeBlinkRight), ``smile`` (mouthSmileLeft + mouthSmileRight).
* **Regions** for make-up, from what the blend shapes move (no hand-painted masks): lips (mouthRollLower
  + mouthRollUpper), upper eyelids (what the blink moves above the eyes' centres), cheeks (the cheek
  squints, over the cheekbones); each a per-vertex weight in 0..1.
* **Landmarks**: eye centres (the eye joint cubes), the mouth (the lips' centre), the nose tip (the
  front-most vertex between them), the nostrils (the centre of the nose's base: within 1.8 cm of the
  midline, 0.5 to 1.8 cm below the tip, within 2 cm behind it), the chin
  contour (the frontal outline below the mouth).
* **Texture coordinates**: a frontal planar projection of the neutral head over its bounding box, the same
  for all models (the texture follows the vertices through shape and expression).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from cellsim.apps.mocap.assets import makehuman_dir
from cellsim.apps.mocap.body import _base, _target, cube_centre, triangles
from cellsim.errors import CellsimError

MODELS: dict[str, dict[str, float]] = {
    "neutral": {},
    "oval": {"head/head-oval.target.gz": 1.0},
    "round": {"head/head-round.target.gz": 1.0},
    "square": {"head/head-square.target.gz": 1.0},
    "rectangular": {"head/head-rectangular.target.gz": 1.0},
    "triangular": {"head/head-triangular.target.gz": 1.0},
    "inverted-triangular": {"head/head-invertedtriangular.target.gz": 1.0},
    "diamond": {"head/head-diamond.target.gz": 1.0},
    "full": {"head/head-fat-incr.target.gz": 1.0},
    "thin": {"head/head-scale-horiz-decr.target.gz": 1.0},
    "wide": {"head/head-scale-horiz-incr.target.gz": 1.0},
}
EXPRESSIONS = {"jaw": ("jawOpen",), "blink": ("eyeBlinkLeft", "eyeBlinkRight"),
               "smile": ("mouthSmileLeft", "mouthSmileRight")}
REGIONS = {"lips": ("mouthRollLower", "mouthRollUpper"), "eyelids": ("eyeBlinkLeft", "eyeBlinkRight"),
           "cheeks": ("cheekSquintLeft", "cheekSquintRight")}
UNIT = 0.1                   # MakeHuman's base mesh is in decimetres
BEHIND_EYES = 0.5            # mesh units (5 cm): the face's back plane
CHIN_ANGLES = np.arange(200.0, 341.0, 10.0)   # degrees about the mouth, counter-clockwise on screen: the chin


@dataclass
class FaceModel:
    name: str
    vertices: np.ndarray          # [N, 3] float64, metres, neutral expression
    faces: np.ndarray             # [T, 3] int32
    uv: np.ndarray                # [N, 2] in [0, 1], v down
    blend: dict[str, np.ndarray]  # expression -> [N, 3] displacement at weight 1
    regions: dict[str, np.ndarray]  # region -> [N] weight 0..1
    landmarks: dict[str, np.ndarray] = field(default_factory=dict)   # name -> [3]
    eye_faces: np.ndarray = None  # [T] bool: the eyeball triangles
    origin: np.ndarray = None     # base-mesh point at the model's origin (the eyes' mid-point)
    scale: float = 1.0            # metres per base-mesh unit after size normalisation

    def from_base(self, V_base: np.ndarray) -> np.ndarray:
        """Base-mesh coordinates (the same shape targets applied) into this model's frame."""
        return (V_base - self.origin) * self.scale

    @property
    def triangles(self) -> int:
        return len(self.faces)

    @cached_property
    def eye_vertices(self) -> np.ndarray:
        """The eyeballs' vertices (indices)."""
        return np.unique(self.faces[self.eye_faces])

    def shape(self, expr: dict[str, float] | None = None) -> np.ndarray:
        V = self.vertices.copy()
        for k, w in (expr or {}).items():
            if w:
                V += w * self.blend[k]
        return V


def _faceunit(name: str) -> tuple[np.ndarray, np.ndarray]:
    p = makehuman_dir() / "faceunits" / f"{name}.target"
    if not p.exists():
        raise CellsimError(f"face unit {name!r} missing from {p.parent}")
    rows = np.array(p.read_text().split(), dtype=np.float64).reshape(-1, 4)
    return rows[:, 0].astype(np.int64), rows[:, 1:]


def _dense(n: int, names) -> np.ndarray:
    D = np.zeros((n, 3))
    for nm in names:
        idx, d = _faceunit(nm)
        D[idx] += d
    return D


@lru_cache(maxsize=1)
def _topology():
    """The face's triangles (base-mesh vertex indices), which are eyeballs, and the vertices used."""
    V0, groups = _base()
    eye_z = cube_centre(V0, groups, "joint-l-eye")[2]
    neck_y = cube_centre(V0, groups, "joint-neck")[1]
    body = groups["body"]
    centre = V0[body].mean(axis=1)
    face = triangles(body[(centre[:, 1] > neck_y) & (centre[:, 2] > eye_z - BEHIND_EYES)])
    eyes = triangles(np.concatenate([groups["helper-l-eye"], groups["helper-r-eye"]]))
    T = np.concatenate([face, eyes])
    is_eye = np.arange(len(T)) >= len(face)
    used = np.unique(T)
    remap = np.full(len(V0), -1, np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[T].astype(np.int32), is_eye


@lru_cache(maxsize=None)
def _raw(name: str) -> np.ndarray:
    """The whole base mesh with model ``name``'s targets (cached: callers must not write to it)."""
    V0, _ = _base()
    if name not in MODELS:
        raise CellsimError(f"no face model {name!r}: one of {', '.join(MODELS)}")
    V = V0.copy()
    for rel, w in MODELS[name].items():
        idx, d = _target(rel)
        if not len(idx):
            raise CellsimError(f"face model {name!r}: target {rel} missing from {makehuman_dir()}")
        V[idx] += w * d
    return V


def _lips_centre(V, lips_w, used):
    w = lips_w
    return (V[used] * w[:, None]).sum(0) / w.sum()


@lru_cache(maxsize=None)
def load_model(name: str = "neutral") -> FaceModel:
    V0, groups = _base()
    used, F, is_eye = _topology()
    n = len(V0)
    regions = {}
    for r, names in REGIONS.items():
        mag = np.linalg.norm(_dense(n, names), axis=1)[used]
        regions[r] = np.clip(mag / np.percentile(mag[mag > 0], 90), 0, 1)
    V = _raw(name)
    eye_y = cube_centre(V0, groups, "joint-l-eye")[1]
    regions["eyelids"] = regions["eyelids"] * (V0[used, 1] > eye_y)      # upper lids only
    eyes = np.array([cube_centre(V, groups, "joint-l-eye"), cube_centre(V, groups, "joint-r-eye")])
    mid = eyes.mean(axis=0)
    mouth = _lips_centre(V, regions["lips"], used)
    # size normalisation against the neutral head's eye-line-to-mouth distance
    N0 = _raw("neutral")
    ref = np.array([cube_centre(N0, groups, "joint-l-eye"), cube_centre(N0, groups, "joint-r-eye")]).mean(0)
    ref_d = ref[1] - _lips_centre(N0, regions["lips"], used)[1]
    s = UNIT * ref_d / (mid[1] - mouth[1])
    P = (V[used] - mid) * s
    blend = {k: _dense(n, names)[used] * s for k, names in EXPRESSIONS.items()}
    # planar texture coordinates from the neutral head (shared by all models)
    Q = (N0[used] - ref) * UNIT
    lo, hi = Q[:, :2].min(0), Q[:, :2].max(0)
    uv = np.stack([(Q[:, 0] - lo[0]) / (hi[0] - lo[0]), (hi[1] - Q[:, 1]) / (hi[1] - lo[1])], axis=1)
    m = FaceModel(name, P, F, uv, blend, regions, eye_faces=is_eye, origin=mid, scale=s)
    mouth_n = (mouth - mid) * s
    between = (P[:, 1] < 0) & (P[:, 1] > mouth_n[1]) & (np.abs(P[:, 0]) < 0.01)
    tip = P[np.argmax(np.where(between, P[:, 2], -np.inf))]
    base = (np.abs(P[:, 0]) < 0.018) & (P[:, 1] < tip[1] - 0.005) & (P[:, 1] > tip[1] - 0.018) & \
        (P[:, 2] > tip[2] - 0.02)                                    # the nose's base, above the lip
    m.landmarks = {"eye_l": (eyes[0] - mid) * s, "eye_r": (eyes[1] - mid) * s, "mouth": mouth_n,
                   "nose": tip, "nostrils": P[base].mean(axis=0)}
    return m


def shaped_base(name: str) -> np.ndarray:
    """The whole base mesh with model ``name``'s shape targets (for geometry beyond the face: scalp, skull)."""
    return _raw(name)


@lru_cache(maxsize=1)
def head_faces() -> np.ndarray:
    """Triangles (base-mesh indices) of the whole head above the neck, back and ears included."""
    V0, groups = _base()
    neck_y = cube_centre(V0, groups, "joint-neck")[1]
    body = groups["body"]
    return triangles(body[V0[body, 1].mean(axis=1) > neck_y])


@lru_cache(maxsize=1)
def scalp_faces() -> np.ndarray:
    """Triangles (base-mesh indices) of MakeHuman's hair helper, a cap over the scalp."""
    return triangles(_base()[1]["helper-hair"])


def all_models() -> list[FaceModel]:
    return [load_model(n) for n in MODELS]


# ------------------------------------------------------------------------------- selection
def outline(points_2d: np.ndarray, step: float = 0.5) -> np.ndarray:
    """The silhouette of a projected face mask as its convex hull (the mesh stops in front of the ears,
    so the outline is convex), resampled every ``step`` units along it: [K, 2]."""
    import cv2
    scale = 1024.0 / max(1e-9, np.ptp(points_2d, axis=0).max())
    hull = cv2.convexHull((points_2d * scale).astype(np.float32)).reshape(-1, 2) / scale
    loop = np.vstack([hull, hull[:1]])
    out = []
    for a, b in zip(loop[:-1], loop[1:]):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * (np.arange(k) / k)[:, None])
    return np.vstack(out)


def _skin(model: FaceModel) -> np.ndarray:
    skin = np.ones(len(model.vertices), bool)
    skin[np.unique(model.faces[model.eye_faces])] = False
    return skin


def chin_contour(projected: np.ndarray, mouth_2d: np.ndarray, model: FaceModel) -> np.ndarray:
    """Chin-contour image points of a projected model: where the rays from the mouth at ``CHIN_ANGLES``
    (degrees, counter-clockwise on screen from image right) leave its outline."""
    ol = outline(projected[_skin(model)], step=0.25)
    d = ol - mouth_2d
    ang = np.degrees(np.arctan2(-d[:, 1], d[:, 0])) % 360
    return np.array([ol[np.argmin(np.abs((ang - a + 180) % 360 - 180))] for a in CHIN_ANGLES])


def _umeyama2(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares 2-D similarity (2 x 3) taking ``src`` points onto ``dst``."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    zs = a[:, 0] + 1j * a[:, 1]
    zd = b[:, 0] + 1j * b[:, 1]
    z = (np.conj(zs) * zd).sum() / (np.abs(zs) ** 2).sum()
    R = np.array([[z.real, -z.imag], [z.imag, z.real]])
    return np.hstack([R, (md - R @ ms)[:, None]])


def fit_frontal(m: FaceModel, eyes_2d, mouth_2d, chin_2d, focal: float, iters: int = 8):
    """The 2-D similarity that best maps ``m``'s frontal view onto the detected eyes' mid-point and mouth
    and the given chin points (each chin point matched to the nearest point of the model's outline,
    re-matched every iteration), and the chin points' RMS distance to the outline after it. The frontal
    view is a pinhole projection at the distance the similarity's scale implies (``focal`` pixels): an
    orthographic one misplaces the jaw, 5 cm behind the chin, by several pixels at arm's length."""
    V = m.vertices[_skin(m)]
    # the eyes' mid-point, not each eye: a Haar eye box's centre is off by a few pixels sideways, and the
    # errors cancel in the mid-point
    mz = m.landmarks["mouth"]
    img = np.vstack([np.mean(eyes_2d, axis=0), mouth_2d])
    S = _similarity(np.array([[0.0, 0.0], mz[:2] * [1, -1]]), img)
    for _ in range(iters):
        Z = focal / np.hypot(*S[:, 0])              # metres to the eyes' plane
        k = Z / (Z - V[:, 2])
        plane = V[:, :2] * [1, -1] * k[:, None]
        lm = np.array([[0.0, 0.0], mz[:2] * [1, -1] * Z / (Z - mz[2])])
        ol = outline(plane, step=0.0005)
        contour = ol[ol[:, 1] > lm[1, 1] - 0.01]    # the outline below the mouth (plane y down)
        C = contour @ S[:, :2].T + S[:, 2]
        near = np.argmin(((C[None] - chin_2d[:, None]) ** 2).sum(-1), axis=1)
        S = _umeyama2(np.vstack([lm, contour[near]]), np.vstack([img, chin_2d]))
    C = contour @ S[:, :2].T + S[:, 2]
    d = np.sqrt(((C[None] - chin_2d[:, None]) ** 2).sum(-1).min(1))
    return S, float(np.sqrt((d ** 2).mean()))


def select_model(eyes_2d: np.ndarray, mouth_2d: np.ndarray, chin_2d: np.ndarray, focal: float,
                 models: list[FaceModel] | None = None) -> tuple[FaceModel, dict[str, float]]:
    """The model whose frontal view best fits the detected eyes and mouth and the chin-contour points
    given as input (the paper's selection). Each model is placed by the least-squares 2-D similarity
    onto the eyes' mid-point, the mouth and the chin points (``fit_frontal``); its score is the chin points' RMS
    distance to its silhouette, in units of the image's eye-to-mouth distance. Haar eye boxes are too
    coarse to set the scale alone; the chin points, given exactly, take part in placing each model."""
    models = models or all_models()
    eyes_2d, mouth_2d = np.asarray(eyes_2d, float), np.asarray(mouth_2d, float)
    chin_2d = np.asarray(chin_2d, float)
    span = np.linalg.norm(mouth_2d - eyes_2d.mean(axis=0))
    scores = {m.name: fit_frontal(m, eyes_2d, mouth_2d, chin_2d, focal)[1] / span for m in models}
    best = min(scores, key=scores.get)
    return next(m for m in models if m.name == best), scores


def _similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 2 x 3 similarity taking two points ``src`` to ``dst``."""
    a = complex(*(src[1] - src[0]))
    b = complex(*(dst[1] - dst[0]))
    z = b / a
    R = np.array([[z.real, -z.imag], [z.imag, z.real]])
    t = dst[0] - R @ src[0]
    return np.hstack([R, t[:, None]])
