"""The 24 standard body models, built from MakeHuman's CC0 base mesh, macro targets and CMU-named rig.

A model is the base mesh with MakeHuman's gender, weight, height and bust-circumference targets applied so
that its stature and chest girth match one size of the Japanese clothing-size standards, reduced by quadric
decimation to a few thousand triangles, with the ``cmu_mb`` skeleton (joint positions from the rig's joint
cubes, which the targets move too), linear-blend skinning weights, and every triangle labelled with one of
14 body parts. Units: metres, y up, the body facing +z.

Sizes (``SIZES``): a representative grid in the designations of JIS L 4004 (men: height in 5 cm classes
155-185, chest in 4 cm classes 84-100) and JIS L 4005 (women: heights 150 (PP), 154 (P), 158 (R) and 166 cm
(T), bust in 3 cm classes 77-89), 10 men and 14 women as in the paper.

The mesh work is trimesh's: its OBJ reader (groups split, vertex order kept), its plane sections for the
chest girth, and quadric decimation through its backend, fast-simplification.
"""
from __future__ import annotations

import gzip
import hashlib
import json
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

from cellsim.paths import cache_dir, cache_file
from cellsim.errors import CellsimError

from .assets import makehuman_dir

DM = 0.1  # MakeHuman's base mesh is in decimetres

# (id, gender, height cm, chest cm); gender 1 = male, 0 = female
SIZES = [
    ("M155-84", 1, 155, 84), ("M160-84", 1, 160, 84), ("M160-88", 1, 160, 88), ("M165-88", 1, 165, 88),
    ("M165-92", 1, 165, 92), ("M170-88", 1, 170, 88), ("M170-92", 1, 170, 92), ("M175-92", 1, 175, 92),
    ("M175-96", 1, 175, 96), ("M180-96", 1, 180, 96),
    ("F150-77", 0, 150, 77), ("F150-83", 0, 150, 83), ("F154-80", 0, 154, 80), ("F154-86", 0, 154, 86),
    ("F158-77", 0, 158, 77), ("F158-80", 0, 158, 80), ("F158-83", 0, 158, 83), ("F158-86", 0, 158, 86),
    ("F158-89", 0, 158, 89), ("F162-83", 0, 162, 83), ("F162-86", 0, 162, 86), ("F166-80", 0, 166, 80),
    ("F166-83", 0, 166, 83), ("F166-86", 0, 166, 86),
]

PARTS = ["background", "head", "torso", "upper arm L", "upper arm R", "lower arm L", "lower arm R",
         "hand L", "hand R", "upper leg L", "upper leg R", "lower leg L", "lower leg R", "foot L", "foot R"]
BONE_PART = {
    "Head": 1, "Neck": 1, "Neck1": 1,
    "Hips": 2, "LowerBack": 2, "Spine": 2, "Spine1": 2, "LHipJoint": 2, "RHipJoint": 2,
    "LeftShoulder": 2, "RightShoulder": 2,
    "LeftArm": 3, "RightArm": 4, "LeftForeArm": 5, "RightForeArm": 6,
    "LeftHand": 7, "LeftFingerBase": 7, "LeftHandFinger1": 7, "LThumb": 7,
    "RightHand": 8, "RightFingerBase": 8, "RightHandFinger1": 8, "RThumb": 8,
    "LeftUpLeg": 9, "RightUpLeg": 10, "LeftLeg": 11, "RightLeg": 12,
    "LeftFoot": 13, "LeftToeBase": 13, "RightFoot": 14, "RightToeBase": 14,
}


@dataclass
class BodyModel:
    id: str
    gender: int
    height_cm: float
    chest_cm: float
    vertices: np.ndarray       # [V, 3] rest pose, metres
    faces: np.ndarray          # [T, 3] int32
    face_part: np.ndarray      # [T] uint8, 1..14
    weights: np.ndarray        # [V, B] float32, rows sum to 1
    bones: list                # names, parents before children
    parents: np.ndarray        # [B] int, -1 for the root
    heads: np.ndarray          # [B, 3] rest joint positions, metres
    tails: np.ndarray          # [B, 3]
    measured: dict             # stature and chest girth of the built mesh, cm

    @property
    def triangles(self) -> int:
        return len(self.faces)


# ---------------------------------------------------------------------------- MakeHuman files
@lru_cache(maxsize=1)
def _base():
    """Vertices [N, 3] of base.obj and its groups, {name: quads [Q, 4]} in base.obj's own vertex numbering and
    face order (MakeHuman's targets and rig index those vertices; every group of the file is quads).

    Read by trimesh's OBJ reader with the groups split and the vertex order kept (each group's mesh then
    holds base.obj's vertices up to the highest it uses, so its faces keep their numbering); its triangles
    are paired back into the file's quads (``_quads``). In that mode the reader spends about 8 s on the
    texture coordinates, so the result is cached on disk."""
    from cellsim.paths import code_key
    obj = makehuman_dir() / "3dobjs/base.obj"
    path = cache_dir() / "makehuman" / f"base-{code_key(__file__, obj)}.npz"
    if path.exists():
        z = np.load(path, allow_pickle=False)
        return z["vertices"], {str(n): z[f"g{k}"] for k, n in enumerate(z["names"])}
    with open(obj) as f, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # its texture-index median over unused vertices
        scene = trimesh.load(f, file_type="obj", split_groups=True, maintain_order=True, group_material=False,
                             skip_materials=True, process=False)
    meshes = scene.geometry
    V = max((m.vertices for m in meshes.values()), key=len).view(np.ndarray).astype(np.float64)
    groups = {name: _quads(np.asarray(m.faces, np.int64), f"{obj}: group {name}") for name, m in meshes.items()}
    with cache_file(path) as tmp:
        np.savez(tmp, vertices=V, names=np.array(list(groups)), **{f"g{k}": g for k, g in enumerate(groups.values())})
    return V, groups


def _quads(T: np.ndarray, where: str) -> np.ndarray:
    """The quads trimesh's triangles ``T`` came from, in the file's order. trimesh splits a quad (a, b, c, d)
    into (a, b, c) and (c, d, a), the second halves listed after all the first: the two share the edge from their first
    vertex to their third, which no other triangle of a manifold mesh has."""
    key = np.sort(T[:, [0, 2]], axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    same = (key[order[1:]] == key[order[:-1]]).all(axis=1)
    first, second = np.minimum(order[:-1][same], order[1:][same]), np.maximum(order[:-1][same], order[1:][same])
    if 2 * len(first) != len(T) or not (np.array_equal(T[first, 2], T[second, 0])
                                        and np.array_equal(T[first, 0], T[second, 2])):
        raise CellsimError(f"{where}: not all quads ({len(T)} triangles, {len(first)} quad pairs); "
                           "the MakeHuman data is not the pinned version")
    k = np.argsort(first)
    return np.concatenate([T[first[k]], T[second[k], 1:2]], axis=1)


def triangles(quads: np.ndarray) -> np.ndarray:
    """Quads [Q, 4] as triangles [2Q, 3]: (a, b, c) then (a, c, d) for each, in order."""
    return np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)


@lru_cache(maxsize=None)
def _target(rel: str):
    p = makehuman_dir() / "targets" / rel
    if not p.exists():
        return np.zeros(0, np.int64), np.zeros((0, 3))
    rows = np.array(gzip.open(p, "rt").read().split(), dtype=np.float64).reshape(-1, 4)
    return rows[:, 0].astype(np.int64), rows[:, 1:]


def _lohi(v: float) -> tuple[float, float, float]:
    """MakeHuman's split of a 0..1 macro value into (min, average, max) factors."""
    return max(0.0, 1 - 2 * v), 1 - abs(2 * v - 1), max(0.0, 2 * v - 1)


def shape(gender: float, weight: float, height: float, bust: float) -> np.ndarray:
    """Base vertices with the macro (gender, weight, height at young age, average muscle) and bust targets."""
    V0, _ = _base()
    V = V0.copy()
    genders = ((1 - gender, "female"), (gender, "male"))
    wmin, wavg, wmax = _lohi(weight)
    hmin, _, hmax = _lohi(height)
    for gf, g in genders:
        if gf <= 0:
            continue
        for wf, w in ((wmin, "minweight"), (wavg, "averageweight"), (wmax, "maxweight")):
            if wf <= 0:
                continue
            idx, d = _target(f"macrodetails/universal-{g}-young-averagemuscle-{w}.target.gz")
            V[idx] += gf * wf * d
            for hf, h in ((hmin, "minheight"), (hmax, "maxheight")):
                if hf > 0:
                    idx, d = _target(f"macrodetails/height/{g}-young-averagemuscle-{w}-{h}.target.gz")
                    V[idx] += gf * wf * hf * d
    if bust:
        idx, d = _target(f"torso/measure-bust-circ-{'incr' if bust > 0 else 'decr'}.target.gz")
        V[idx] += abs(bust) * d
    return V


@lru_cache(maxsize=1)
def _rig():
    rig = json.loads((makehuman_dir() / "rigs/standard/rig.cmu_mb.json").read_text())
    order, seen = [], set()

    def visit(b):
        if b in seen:
            return
        p = rig[b]["parent"]
        if p:
            visit(p)
        seen.add(b)
        order.append(b)
    for b in sorted(rig):
        visit(b)
    w = json.loads((makehuman_dir() / "rigs/standard/weights.cmu_mb.json").read_text())["weights"]
    return rig, order, w


def cube_centre(V, groups, name: str) -> np.ndarray:
    """The centre of one of base.obj's joint cubes (a group): the mean of its vertices."""
    return V[np.unique(groups[name])].mean(axis=0)


def _point(V, groups, spec) -> np.ndarray:
    if spec.get("strategy") == "CUBE":
        return cube_centre(V, groups, spec["cube_name"])
    return V[np.array(spec["vertex_indices"])].mean(axis=0)


def skeleton(V):
    _, groups = _base()
    rig, order, _ = _rig()
    heads = np.array([_point(V, groups, rig[b]["head"]) for b in order])
    tails = np.array([_point(V, groups, rig[b]["tail"]) for b in order])
    parents = np.array([order.index(rig[b]["parent"]) if rig[b]["parent"] else -1 for b in order])
    return order, parents, heads, tails


# ---------------------------------------------------------------------------- measuring
def _body_faces():
    return triangles(_base()[1]["body"])


def stature(V) -> float:
    used = np.unique(_body_faces())
    y = V[used, 1]
    return float(y.max() - y.min())


def chest_girth(V, shoulder_x: float) -> float:
    """The largest tape measure (the perimeter of the convex hull of the torso's horizontal section, arms
    excluded) between 68% and 76% of stature: chest girth for men, bust girth for women."""
    from scipy.spatial import ConvexHull     # trimesh's hulls are scipy's Qhull; a 2-D hull's "area" is its perimeter
    F = _body_faces()
    mesh = trimesh.Trimesh(V, F, process=False)
    y0 = V[np.unique(F), 1].min()
    H = stature(V)
    best = 0.0
    for frac in np.linspace(0.68, 0.76, 9):
        section = mesh.section(plane_origin=[0.0, y0 + frac * H, 0.0], plane_normal=[0.0, 1.0, 0.0])
        if section is None:
            continue
        P = section.vertices[np.abs(section.vertices[:, 0]) < 0.95 * shoulder_x][:, [0, 2]]
        if len(np.unique(P.round(6), axis=0)) >= 3:
            best = max(best, float(ConvexHull(P).area))
    return best


def _bisect(f, lo, hi, want, tol, iters=30):
    flo, fhi = f(lo), f(hi)
    if not (min(flo, fhi) <= want <= max(flo, fhi)):
        return (lo if abs(flo - want) < abs(fhi - want) else hi), False
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if abs(fm - want) < tol:
            return mid, True
        if (fm < want) == (flo < want):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi), True


def fit_size(gender: int, height_cm: float, chest_cm: float) -> tuple[np.ndarray, dict]:
    """Macro values that give the size, and the mesh (decimetres) with stature scaled exactly."""
    H = height_cm / 10.0  # decimetres
    h, _ = _bisect(lambda v: stature(shape(gender, 0.5, v, 0.0)), 0.0, 1.0, H, 0.05)
    base = shape(gender, 0.5, h, 0.0)
    shoulder_x = abs(skeleton(base)[2][_rig()[1].index("LeftArm"), 0])

    def girth_at(weight, bust):
        V = shape(gender, weight, h, bust)
        s = H / stature(V)
        return chest_girth(V * s, shoulder_x * s)
    C = chest_cm / 10.0
    weight, bust = 0.5, 0.0
    bust, ok = _bisect(lambda b: girth_at(weight, b), -1.0, 1.0, C, 0.05)
    if not ok:
        weight, ok = _bisect(lambda w: girth_at(w, bust), 0.0, 1.0, C, 0.05)
    V = shape(gender, weight, h, bust)
    V = V * (H / stature(V))
    params = {"gender": gender, "weight": round(weight, 4), "height": round(h, 4), "bust": round(bust, 4),
              "chest_fit": ok}
    return V, params


# ---------------------------------------------------------------------------- reduction and skinning
TRIANGLES = 3000   # "a few thousand polygons"


def decimate(V, F, triangles: int = TRIANGLES):
    """Quadric decimation of the mesh (V, F) to ``triangles``: the new vertices, the faces over them, and the
    map from every vertex of V to the one it collapsed into (-1 for vertices F does not use).

    Through fast-simplification, the backend of trimesh's ``simplify_quadric_decimation``, called directly
    because the map needs its collapses (trimesh's wrapper drops them): replaying them gives the same mesh
    and the vertex map that carries the skinning weights."""
    import fast_simplification
    used = np.unique(F)
    index = np.full(len(V), -1, np.int64)
    index[used] = np.arange(len(used))
    P, T = V[used], index[F]
    _, _, collapses = fast_simplification.simplify(P, T, target_count=triangles, return_collapses=True)
    Pd, Fd, into = fast_simplification.replay_simplification(P, T, collapses)
    vmap = np.full(len(V), -1, np.int64)
    vmap[used] = into
    return Pd, np.asarray(Fd, np.int64), vmap


def build(size_id: str) -> BodyModel:
    try:
        _, gender, height, chest = next(s for s in SIZES if s[0] == size_id)
    except StopIteration:
        raise CellsimError(f"no body model {size_id!r}: models are {[s[0] for s in SIZES]}") from None
    Vdm, params = fit_size(gender, height, chest)
    bones, parents, heads, tails = skeleton(Vdm)
    _, _, wts = _rig()
    Wfull = np.zeros((len(Vdm), len(bones)), np.float64)
    for b, pairs in wts.items():
        if b in bones and pairs:
            idx = np.array([p[0] for p in pairs])
            Wfull[idx, bones.index(b)] = [p[1] for p in pairs]
    F = _body_faces()
    shoulder_x = abs(heads[bones.index("LeftArm"), 0])
    measured = {"stature_cm": stature(Vdm) * 10, "chest_cm": chest_girth(Vdm, shoulder_x) * 10}
    centres, G, cmap = decimate(Vdm, F)
    W = np.zeros((len(centres), len(bones)))
    np.add.at(W, cmap[np.unique(F)], Wfull[np.unique(F)])
    W /= np.maximum(W.sum(axis=1, keepdims=True), 1e-12)
    bone_part = np.array([BONE_PART[b] for b in bones])
    dom = bone_part[W.argmax(axis=1)]
    fp = np.array([np.bincount(dom[t], minlength=len(PARTS)).argmax() for t in G], np.uint8)
    return BodyModel(size_id, gender, height, chest, (centres * DM).astype(np.float32), G.astype(np.int32), fp,
                     W.astype(np.float32), bones, parents, heads * DM, tails * DM,
                     {**measured, **params})


def load_body(size_id: str) -> BodyModel:
    """The model, from the cache when built before (keyed by this module's source, which builds it, and the
    size)."""
    from cellsim.paths import code_key
    key = hashlib.sha256(f"{code_key(__file__)}:{size_id}".encode()).hexdigest()[:10]
    p = cache_dir() / "bodies" / f"{size_id}-{key}.npz"
    if p.exists():
        z = np.load(p, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        return BodyModel(meta["id"], meta["gender"], meta["height_cm"], meta["chest_cm"], z["vertices"],
                         z["faces"], z["face_part"], z["weights"], meta["bones"], z["parents"], z["heads"],
                         z["tails"], meta["measured"])
    m = build(size_id)
    meta = {"id": m.id, "gender": m.gender, "height_cm": m.height_cm, "chest_cm": m.chest_cm, "bones": m.bones,
            "measured": m.measured}
    with cache_file(p) as tmp:
        np.savez_compressed(tmp, vertices=m.vertices, faces=m.faces, face_part=m.face_part, weights=m.weights,
                            parents=m.parents, heads=m.heads, tails=m.tails, meta=json.dumps(meta))
    return m


def closest_size(height_cm: float, chest_cm: float, gender: int | None = None) -> str:
    """The standard model nearest a person's height and chest girth (as the paper selects), measured in
    units of each standard's class step (5 cm of height, 4 cm (men) / 3 cm (women) of chest)."""
    best = None
    for sid, g, h, c in SIZES:
        if gender is not None and g != gender:
            continue
        d = ((h - height_cm) / 5.0) ** 2 + ((c - chest_cm) / (4.0 if g else 3.0)) ** 2
        if best is None or d < best[0]:
            best = (d, sid)
    return best[1]
