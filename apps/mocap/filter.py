"""Tree-based filtering (Stenger et al. 2003, as the paper uses it) with the occlusion-aware random walk.

Per frame, given the observation's packed silhouette and the previous frame's posterior particles:

* **Motion model.** p(x_t | x_{t-1}) = N(x_{t-1}, Sigma), Sigma = diag(sigma_j^2) over the 16 joints'
  positions (pose vectors); sigma_j is the joint's RMS displacement between consecutive tracked frames in
  the motion library; a joint on part j with visible area A_j < T_A in the previous estimate's rendering is
  occluded and uses m * sigma_j, m = 5. The prior of a candidate x is sum_m w_m N(x; x_m, Sigma) over the
  previous particles (x_m, w_m): propagating the previous posterior to the new frame's node priors.
* **Likelihood.** L = exp(-lambda d) with d the normalised centre-weighted XOR distance, lambda = 30.
* **Tree.** All level-1 nodes are evaluated (prior x likelihood, normalised); the children of every node
  whose posterior exceeds ``node_threshold`` are evaluated at the next level; at the bottom level, every
  pose sample inside a leaf whose posterior exceeds it gets posterior L(leaf) x prior(sample); the best
  sample is the frame's pose, and the top ``particles`` samples are the next frame's particles.
* **Start.** A normal distribution (sigma_0 = 0.25 m per joint) around an upright frontal pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .body import BONE_PART
from .dictionary import Dictionary
from .poses import MAIN_JOINTS, PoseSpace
from .silhouette import numerators_packed
from .tree import Tree

# the part whose visibility decides a joint's occlusion: the segment the joint hangs from
JOINT_PART = {j: BONE_PART[j] for j in MAIN_JOINTS}
JOINT_PART.update({"LeftForeArm": 3, "RightForeArm": 4, "LeftHand": 5, "RightHand": 6, "LeftLeg": 9,
                   "RightLeg": 10, "LeftFoot": 11, "RightFoot": 12, "LeftArm": 2, "RightArm": 2})


@dataclass
class FilterParams:
    lam: float = 30.0
    occlusion_area: int = 4          # T_A, pixels at the template scale
    occlusion_factor: float = 5.0    # m
    node_threshold: float = 1e-3
    particles: int = 64
    sigma0: float = 0.25
    sigma_floor: float = 0.01


@dataclass
class FrameResult:
    best: int
    evaluations: list                 # distance evaluations per level (+ leaf samples last)
    prior_pairs: list                 # candidate x particle Gaussian evaluations per level
    posterior_nodes: list             # nodes kept per level
    occluded: list = field(default_factory=list)
    candidates: list = field(default_factory=list)   # sample indices evaluated, per level (+ leaf samples)


def joint_sigmas(body, files: list, step_frames: int) -> np.ndarray:
    """RMS displacement (metres) of each main joint between frames ``step_frames`` apart, over the library."""
    from .bvh import read_bvh
    from .poses import pose_vectors
    from .skin import Rig
    sq = np.zeros(len(MAIN_JOINTS))
    n = 0
    for f in files:
        m = read_bvh(f)
        frames = np.arange(1, len(m.frames), step_frames)
        if len(frames) < 2:
            continue
        R, _ = m.world(frames)
        v = pose_vectors(Rig(body, m), R, np.zeros(len(frames)))
        d = np.linalg.norm(np.diff(v, axis=0), axis=2)
        sq += (d ** 2).sum(axis=0)
        n += len(d)
    return np.sqrt(sq / max(1, n))


class TreeFilter:
    def __init__(self, tree: Tree, space: PoseSpace, D: Dictionary, sigmas: np.ndarray,
                 params: FilterParams | None = None, init_vector: np.ndarray | None = None):
        self.tree, self.space, self.D = tree, space, D
        self.p = params or FilterParams()
        self.sigmas = np.maximum(sigmas, self.p.sigma_floor).astype(np.float64)
        self.children = [tree.children(l) for l in range(1, len(tree.rep))]
        self.init = init_vector
        self.particles = None   # (pose vectors [M, 16, 3], log weights [M])
        self.occluded = np.zeros(len(MAIN_JOINTS), bool)

    def _logprior(self, cand: np.ndarray) -> np.ndarray:
        x = self.space.vectors[cand].astype(np.float64)              # [K, 16, 3]
        if self.particles is None:
            d2 = ((x - self.init[None]) ** 2).sum(axis=2) / self.p.sigma0 ** 2
            return -0.5 * d2.sum(axis=1)
        px, lw = self.particles
        s = self.sigmas * np.where(self.occluded, self.p.occlusion_factor, 1.0)
        cs = (x / s[None, :, None]).reshape(len(x), -1)                         # scaled, [K, 48]
        xs = (px / s[None, :, None]).reshape(len(px), -1)                       # [M, 48]
        d2 = (cs ** 2).sum(1)[:, None] + (xs ** 2).sum(1)[None] - 2 * cs @ xs.T   # [K, M], by one product
        a = lw[None] - 0.5 * d2
        mx = a.max(axis=1, keepdims=True)
        return (mx + np.log(np.exp(a - mx).sum(axis=1, keepdims=True)))[:, 0]

    def _loglik(self, obs, obs_area, samples: np.ndarray) -> np.ndarray:
        P, A = self.D.packed[samples], self.D.area[samples]
        d = numerators_packed(P, obs[None]) / np.maximum(1, A + obs_area)
        return -self.p.lam * d

    def step(self, obs_packed: np.ndarray, obs_area: int) -> FrameResult:
        t, p = self.tree, self.p
        evals, pairs, kept = [], [], []
        M = 1 if self.particles is None else len(self.particles[0])
        nodes = np.arange(len(t.rep[0]))
        cands = []
        for level in range(len(t.rep)):
            reps = t.rep[level][nodes]
            cands.append(reps)
            lp = self._loglik(obs_packed, obs_area, reps) + self._logprior(reps)
            evals.append(len(reps))
            pairs.append(len(reps) * M)
            post = np.exp(lp - lp.max())
            post /= post.sum()
            keep = nodes[post > p.node_threshold]
            if len(keep) == 0:
                keep = nodes[[int(np.argmax(post))]]
            kept.append(len(keep))
            if level + 1 < len(t.rep):
                nodes = np.concatenate([self.children[level][k] for k in keep])
        # leaf samples: likelihood of their leaf, prior of their own pose
        leaf_ll = self._loglik(obs_packed, obs_area, t.rep[-1][keep])
        samples = np.concatenate([t.members[-1][k] for k in keep])
        owner = np.concatenate([np.full(len(t.members[-1][k]), i) for i, k in enumerate(keep)])
        lp = leaf_ll[owner] + self._logprior(samples)
        cands.append(samples)
        evals.append(len(samples))
        pairs.append(len(samples) * M)
        order = np.argsort(-lp)[: p.particles]
        best = int(samples[order[0]])
        w = lp[order] - lp[order].max()
        w -= np.log(np.exp(w).sum())
        self.particles = (self.space.vectors[samples[order]].astype(np.float64), w)
        area = self.D.part_area[best]
        self.occluded = np.array([area[JOINT_PART[j]] < p.occlusion_area for j in MAIN_JOINTS])
        return FrameResult(best, evals, pairs, kept, [MAIN_JOINTS[i] for i in np.nonzero(self.occluded)[0]], cands)
