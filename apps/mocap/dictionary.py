"""The silhouette dictionary: every pose of the pose space rendered by the SPE render kernel (run for real
on PoCL) at ``SUPERSAMPLE`` times the template scale, turned into centred, anti-aliased, centre-weighted,
thickness-normalised templates (``silhouette.template_features``) and packed into bit planes. Cached on
disk, keyed by everything it depends on."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from cellsim.paths import cache_dir, cache_file
from cellsim.machine import Machine

from .body import BodyModel
from .bvh import read_bvh
from .poses import PoseSpace
from .render import Camera, camera_for, fine_camera, pack_mesh, render_graph
from .silhouette import SUPERSAMPLE, pack, template_features, weighted_area
from .skin import Rig, yaw



@dataclass
class Dictionary:
    S: int
    packed: np.ndarray      # [N, 5, words] uint64
    area: np.ndarray        # [N] weighted areas (the distance's denominator parts)
    part_area: np.ndarray   # [N, 15] pixels per part label (A_j), at the template scale
    root_px: np.ndarray     # [N, 2] (x, y) of the root's projection in the centred crop, template pixels

    def template_bytes(self, i: np.ndarray) -> np.ndarray:
        """Templates as the SPE kernel reads them: mask bytes (0/255) then weight bytes, ``[k, 2 * S^2]``."""
        p = self.packed[i]
        bits = np.unpackbits(p.view(np.uint8).reshape(len(i), 5, -1), axis=-1)
        mask = bits[:, 0] * 255
        w = sum(bits[:, 1 + k].astype(np.uint8) << k for k in range(4))
        return np.concatenate([mask, w], axis=1).astype(np.uint8)


def _key(body: BodyModel, space: PoseSpace, S: int) -> str:
    h = hashlib.sha256()
    from cellsim.paths import code_key
    from . import body as body_mod, render, silhouette, skin
    code = code_key(__file__, body_mod.__file__, render.__file__, silhouette.__file__, skin.__file__, "kernel:render")
    h.update(json.dumps([code, body.id, [f.rsplit("/", 1)[-1] for f in space.files], len(space), S]).encode())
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
        return Dictionary(S, z["packed"], z["area"], z["part_area"], z["root_px"])
    cam = fine_camera(S)
    k = SUPERSAMPLE
    N = len(space)
    words = S * S // 64
    packed = np.zeros((N, 5, words), np.uint64)
    part_area = np.zeros((N, 15), np.int32)
    root_px = np.zeros((N, 2), np.float32)
    from tqdm import tqdm
    bar = tqdm(total=N, desc=f"dictionary {body.id} {S}x{S}", unit="pose", disable=not progress)
    for a in range(0, N, batch):
        idx = np.arange(a, min(N, a + batch))
        labels = render_labels(machine, body, space, idx, cam)
        for j, i in enumerate(idx):
            f = template_features(labels[j], S)
            packed[i] = pack(f.mask, f.weight)
            part_area[i] = np.rint(np.bincount(labels[j].ravel(), minlength=15)[:15] / (k * k))
            root_px[i] = [(k * S / 2 + f.shift[0]) / k, (k * S / 2 + f.shift[1]) / k]
        bar.update(len(idx))
    bar.close()
    area = weighted_area(packed)
    with cache_file(path) as tmp:
        np.savez(tmp, packed=packed, area=area, part_area=part_area, root_px=root_px)
    return Dictionary(S, packed, area, part_area, root_px)
