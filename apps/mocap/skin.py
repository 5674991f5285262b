"""Posing a body model by motion-capture frames: retargeting the CMU skeleton onto the MakeHuman rig and
linear-blend skinning.

For each MakeHuman bone, ``C_b`` is the smallest rotation taking its rest direction (head to tail) onto the
rest direction of the same bone in the BVH skeleton (its first child's offset). A frame's world rotation
of BVH joint ``b``, ``R_b``, then drives the bone as ``Q_b = R_b C_b``; bone heads follow by forward
kinematics over the MakeHuman rest offsets, and each vertex is ``sum_b w_vb (Q_b (v - h_b) + p_b)``.
"""
from __future__ import annotations

import numpy as np

from .body import BodyModel
from .bvh import Motion

CMU_UNIT_M = (1.0 / 0.45) * 2.54 / 100.0   # CMU's amc units to metres (mocap.cs.cmu.edu FAQ)
ALIASES = {"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"}


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` onto ``b``."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return np.eye(3)
    a, b = a / na, b / nb
    v, c = np.cross(a, b), float(a @ b)
    if c < -0.999999:
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


class Rig:
    """A body model bound to a BVH skeleton."""

    def __init__(self, body: BodyModel, motion: Motion):
        self.body, self.motion = body, motion
        names = [ALIASES.get(b, b) for b in body.bones]
        missing = [n for n in names if n not in motion.index]
        if missing:
            from .bvh import BvhError
            raise BvhError(f"{motion.path}: skeleton lacks joints the body rig needs: {missing} (a CMU "
                           f"MotionBuilder-named skeleton is expected)")
        self.joint = np.array([motion.index[n] for n in names])
        children: dict[int, list[int]] = {}
        for i, j in enumerate(motion.joints):
            children.setdefault(j.parent, []).append(i)
        C = []
        for k, b in enumerate(body.bones):
            j = self.joint[k]
            kids = [c for c in children.get(j, []) if np.linalg.norm(motion.joints[c].offset) > 1e-6]
            d_bvh = motion.joints[kids[0]].offset if kids else motion.joints[j].end_site
            d_mh = body.tails[k] - body.heads[k]
            C.append(np.eye(3) if d_bvh is None or body.parents[k] < 0 else _align(d_mh, d_bvh))
        self.C = np.array(C)

    def bone_transforms(self, R_world: np.ndarray, root: np.ndarray | None = None):
        """Per-bone rotations ``Q [F, B, 3, 3]`` and posed heads ``p [F, B, 3]`` for BVH world rotations
        ``[F, J, 3, 3]``; the root bone's head goes to ``root [F, 3]`` (default: where it rests)."""
        b = self.body
        Q = R_world[:, self.joint] @ self.C[None]
        F = len(Q)
        p = np.empty((F, len(b.bones), 3))
        for k, par in enumerate(b.parents):
            if par < 0:
                p[:, k] = b.heads[k] if root is None else root
            else:
                p[:, k] = p[:, par] + np.einsum("fij,j->fi", Q[:, par], b.heads[k] - b.heads[par])
        return Q, p

    def pose_vertices(self, Q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Skinned vertices ``[F, V, 3]``: each vertex's blended affine map ``sum_b w_vb [Q_b | p_b - Q_b h_b]``
        (one matrix product over the bones for all frames) applied to its rest position."""
        b = self.body
        F, B = Q.shape[:2]
        t = p - np.einsum("fbij,bj->fbi", Q, b.heads)
        T = np.concatenate([Q.reshape(F, B, 9), t], axis=2)                     # [F, B, 12]
        M = (b.weights.astype(np.float64) @ T.transpose(1, 0, 2).reshape(B, F * 12)).reshape(-1, F, 12)
        M = M.transpose(1, 0, 2)                                                # [F, V, 12]
        v = b.vertices.astype(np.float64)
        return np.einsum("fvij,vj->fvi", M[..., :9].reshape(F, -1, 3, 3), v) + M[..., 9:]


def yaw(theta) -> np.ndarray:
    """Rotations about the vertical (y) axis, ``[..., 3, 3]``."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    R = np.zeros(t.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R
