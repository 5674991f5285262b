"""The silhouette dictionary: every pose of the pose space rendered by the SPE render kernel (run for real
on PoCL), turned into centre-weighted, thickness-normalised templates and packed into bit planes. Cached
on disk, keyed by everything it depends on."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from cellsim.cost.counter import cache_dir
from cellsim.machine import Machine

from .body import BodyModel
from .bvh import read_bvh
from .poses import PoseSpace
from .render import Camera, pack_mesh, render_graph
from .silhouette import pack, template_features, weighted_area
from .skin import Rig, yaw

VERSION = "1"


def camera_for(S: int) -> Camera:
    """The template camera: a 2.2 m tall window (a body with raised arms) spans the S-pixel crop at 4.5 m."""
    return Camera(S, S, focal=S * 4.5 / 2.2)


@dataclass
class Dictionary:
    S: int
    packed: np.ndarray      # [N, 5, words] uint64
    area: np.ndarray        # [N] weighted areas (the distance's denominator parts)
    part_area: np.ndarray   # [N, 15] pixels per part label (A_j)

    def template_bytes(self, i: np.ndarray) -> np.ndarray:
        """Templates as the SPE kernel reads them: mask bytes (0/255) then weight bytes, ``[k, 2 * S^2]``."""
        p = self.packed[i]
        bits = np.unpackbits(p.view(np.uint8).reshape(len(i), 5, -1), axis=-1)
        mask = bits[:, 0] * 255
        w = sum(bits[:, 1 + k].astype(np.uint8) << k for k in range(4))
        return np.concatenate([mask, w], axis=1).astype(np.uint8)


def _key(body: BodyModel, space: PoseSpace, S: int) -> str:
    h = hashlib.sha256()
    h.update(json.dumps([VERSION, body.id, [f.rsplit("/", 1)[-1] for f in space.files], len(space), S]).encode())
    h.update(space.clip.tobytes() + space.frame.tobytes() + space.yaw.tobytes())
    return h.hexdigest()[:16]


def render_labels(machine: Machine, body: BodyModel, space: PoseSpace, idx: np.ndarray, cam: Camera,
                  device=None) -> np.ndarray:
    """Part-labelled renderings ``[len(idx), S, S]`` of poses, on the runtime (SPE render tasks on PoCL)."""
    from cellsim.runtime import run_functional
    by_clip: dict = {}
    for j, i in enumerate(idx):
        by_clip.setdefault(int(space.clip[i]), []).append(j)
    out = [None] * len(idx)
    for c, js in by_clip.items():
        rig = Rig(body, read_bvh(space.files[c]))
        sel = idx[js]
        R, _ = rig.motion.world(space.frame[sel])
        R = np.einsum("fij,fkjl->fkil", yaw(space.yaw[sel]), R)
        Q, p = rig.bone_transforms(R)
        V = rig.pose_vertices(Q, p)
        for k, j in enumerate(js):
            out[j] = pack_mesh(cam.to_camera(V[k], p[k, 0]), body.faces, body.face_part)
    g, region = render_graph(machine, out, len(body.vertices), len(body.faces), cam, name="dict")
    res = run_functional(g, device)
    return res.read(region).reshape(len(idx), cam.height, cam.width)


def build_dictionary(machine: Machine, body: BodyModel, space: PoseSpace, S: int = 48, *,
                     batch: int = 512, progress: bool = True) -> Dictionary:
    key = _key(body, space, S)
    path = cache_dir() / "dictionaries" / f"{body.id}-S{S}-{key}.npz"
    if path.exists():
        z = np.load(path)
        return Dictionary(S, z["packed"], z["area"], z["part_area"])
    cam = camera_for(S)
    N = len(space)
    words = S * S // 64
    packed = np.zeros((N, 5, words), np.uint64)
    part_area = np.zeros((N, 15), np.int32)
    from tqdm import tqdm
    bar = tqdm(total=N, desc=f"dictionary {body.id} {S}x{S}", unit="pose", disable=not progress)
    for a in range(0, N, batch):
        idx = np.arange(a, min(N, a + batch))
        labels = render_labels(machine, body, space, idx, cam)
        for k, i in enumerate(idx):
            m, w = template_features(labels[k], S)
            packed[i] = pack(m, w)
            part_area[i] = np.bincount(labels[k].ravel(), minlength=15)[:15]
        bar.update(len(idx))
    bar.close()
    area = weighted_area(packed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, packed=packed, area=area, part_area=part_area)
    tmp.replace(path)
    return Dictionary(S, packed, area, part_area)
