"""How discriminating the silhouette features are: `python perf/mocap_features.py`.

For the held-out clips in the paper's scene (320 x 240, the observation through background subtraction):

1. **Alignment and anti-aliasing.** The distance from each frame's observation to the template of its
   *exact true pose*, and the cost of a half-pixel misplacement (the same template rendered half a
   template pixel to the side), for the first round's features (point-sampled at the template scale,
   cropped at the integer centroid) and for this round's (rendered at 4x, sub-pixel centred, block
   averaged), both at 48 x 48. Lower is better for both: neither is a property of the pose.
2. **Per tree level** (this round's features, the paper-scale tree): the distance from the observation to
   the representative of the node holding the dictionary sample nearest the truth (the true node),
   against the nearest representative of a *wrong* node (one whose representative is more than 100 mm
   MPJPE from the truth) and of any other node; how often the true node beats every wrong node.
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.apps.mocap import silhouette as sil  # noqa: E402
from cellsim.apps.mocap.assets import bvh_path  # noqa: E402
from cellsim.apps.mocap.body import load_body  # noqa: E402
from cellsim.apps.mocap.bvh import read_bvh  # noqa: E402
from cellsim.apps.mocap.dictionary import build_dictionary  # noqa: E402
from cellsim.apps.mocap.render import camera_for, fine_camera  # noqa: E402
from cellsim.apps.mocap.poses import build_space  # noqa: E402
from cellsim.apps.mocap.render import Camera, pack_mesh, render_graph  # noqa: E402
from cellsim.apps.mocap.skin import Rig, yaw  # noqa: E402
from cellsim.apps.mocap.tree import build_tree  # noqa: E402
from cellsim.apps.mocap.video import facing_yaw, subtract_background, synthesize, template_scale  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402
from cellsim.runtime import run_functional  # noqa: E402

S = 48
THRESHOLDS = (0.165, 0.058, 0.013)


def first_round(labels_or_mask: np.ndarray, observed: bool):
    """The first round's features: integer-centroid crop at the template scale, thickness from the part
    labels (templates) or the dilated distance transform (observations)."""
    m = labels_or_mask > 0
    ys, xs = np.nonzero(m)
    cy, cx = int(round(ys.mean())), int(round(xs.mean()))
    M = np.float32([[1, 0, S // 2 - cx], [0, 1, S // 2 - cy]])
    lab = cv2.warpAffine(labels_or_mask.astype(np.uint8), M, (S, S), flags=cv2.INTER_NEAREST)
    mk = lab > 0
    tau = np.ones((S, S))
    if observed:
        dt = cv2.distanceTransform(np.pad(mk.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        tau = np.maximum(1.0, 2 * cv2.dilate(dt, np.ones((5, 5), np.uint8)))
    else:
        for part in np.unique(lab[lab > 0]):
            pm = (lab == part).astype(np.uint8)
            dt = cv2.distanceTransform(np.pad(pm, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
            tau[lab == part] = max(1.0, 2 * float(dt.max()))
    w = sil.centre_weights(S) * np.minimum(sil.MAX_RATIO, (6.0 * S / 64) / tau)
    return sil.pack((mk * 255).astype(np.uint8), sil._quantise(w) * mk)


def render(cell, body, V, roots, cam):
    meshes = [pack_mesh(cam.to_camera(V[k], roots[k]), body.faces, body.face_part) for k in range(len(V))]
    g, region = render_graph(cell, meshes, len(body.vertices), len(body.faces), cam, name="feat")
    return run_functional(g).read(region).reshape(len(V), cam.height, cam.width)


def d(a, b):
    return float(sil.distance_packed(a[None], b[None])[0])


def main() -> int:
    cell = load_machine("cell-be")
    body = load_body("M170-92")
    for clip in ("63_07", "69_17"):
        motion = read_bvh(bvh_path(clip))
        c = synthesize(cell, body, motion)
        rig = Rig(body, motion)
        R, _ = motion.world(c.source_frames)
        R = np.einsum("ij,fkjl->fkil", yaw(facing_yaw(rig, R[0])), R)
        Q, p = rig.bone_transforms(R)
        V = rig.pose_vertices(Q, p)
        scale = template_scale(c.camera, S)
        rows = {"first round": [], "this round": []}
        shift = {"first round": [], "this round": []}
        coarse = render(cell, body, V, p[:, 0], camera_for(S))
        fine = render(cell, body, V, p[:, 0], fine_camera(S))
        half = Camera(S, S, focal=camera_for(S).focal)
        for k in range(len(V)):
            mask = subtract_background(c.frames[k], c.background)
            small = cv2.resize(mask.astype(np.float32), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) > 0.5
            o1, t1 = first_round(small.astype(np.uint8), True), first_round(coarse[k], False)
            f = sil.observed_features(mask, S, scale)
            tf = sil.template_features(fine[k], S)
            o2, t2 = sil.pack(f.mask, f.weight), sil.pack(tf.mask, tf.weight)
            rows["first round"].append(d(o1, t1))
            rows["this round"].append(d(o2, t2))
            # the same pose half a template pixel to the right: shift the 3D body by half a pixel's width
            dx = 0.5 * half.distance / half.focal
            Vs = V[k] + np.array([dx, 0, 0])
            cs = render(cell, body, Vs[None], p[k:k + 1, 0], camera_for(S))[0]
            fs = render(cell, body, Vs[None], p[k:k + 1, 0], fine_camera(S))[0]
            shift["first round"].append(d(first_round(cs, False), t1))
            tfs = sil.template_features(fs, S)
            shift["this round"].append(d(sil.pack(tfs.mask, tfs.weight), t2))
        print(f"{clip} ({len(V)} frames):")
        for name in rows:
            a, b = np.array(rows[name]), np.array(shift[name])
            print(f"  {name:11s}: d(observation, true pose's template) median {np.median(a):.3f}, p90 "
                  f"{np.percentile(a, 90):.3f}; half-pixel misplacement costs median {np.median(b):.3f}")
        # per level, this round's features on the paper-scale tree
        space = build_space(body, [clip])
        D = build_dictionary(cell, body, space, S, progress=False)
        tree = build_tree(space, D, THRESHOLDS, progress=False)
        node_of = [tree.node_of(lvl, len(space)) for lvl in range(len(tree.members))]
        stats = [[] for _ in tree.rep]
        for k in range(len(V)):
            f = sil.observed_features(subtract_background(c.frames[k], c.background), S, scale)
            o = sil.pack(f.mask, f.weight)
            near = int(np.argmin(np.linalg.norm(space.vectors - c.true_vectors[k][None], axis=2).mean(axis=1)))
            for lvl, reps in enumerate(tree.rep):
                dist = sil.distance_packed(D.packed[reps], o[None], D.area[reps])
                tn = node_of[lvl][near]
                err = np.linalg.norm(space.vectors[reps] - c.true_vectors[k][None], axis=2).mean(axis=1) * 1000
                wrong = dist[err > 100]
                stats[lvl].append((dist[tn], wrong.min() if len(wrong) else np.inf, np.delete(dist, tn).min()))
        for lvl, st in enumerate(stats):
            st = np.array(st)
            print(f"  level {lvl + 1} ({len(tree.rep[lvl]):,} nodes): true node median {np.median(st[:, 0]):.3f}, "
                  f"nearest wrong node (> 100 mm) {np.median(st[:, 1]):.3f}, nearest other node "
                  f"{np.median(st[:, 2]):.3f}; the true node beats every wrong node in "
                  f"{np.mean(st[:, 0] < st[:, 1]) * 100:.0f}% of frames, every other node in "
                  f"{np.mean(st[:, 0] < st[:, 2]) * 100:.0f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
