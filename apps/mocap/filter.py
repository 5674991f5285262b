"""Tree-based filtering (Stenger et al., ICCV 2003, as the paper's section 4.3 uses it) with the
occlusion-aware random walk of section 4.2.

The posterior is a distribution over the pose samples of the pose space R, carried from frame to frame as
weighted samples (the particles). Per frame, given the observation's packed silhouette:

* **Prior of every sample.** ``pi(s) = sum_m w_m N(x_s; x_m, Sigma_m)`` over the particles ``(x_m, w_m)``,
  ``Sigma_m = diag(sigma_mj^2)`` over the 16 joints' positions (pose vectors): ``sigma_j`` is joint j's RMS
  displacement between frames 1/15 s apart in the motion library, and ``m * sigma_j`` (m = 5) where the
  joint's part is occluded *in that particle's pose*: its visible area ``A_j`` in the particle's template
  is below ``T_A``. One evaluation per sample and particle (``kernels/motion.cl``).
* **Region priors.** A node's prior is the prior mass of its region: the sum of ``pi`` over its members
  (``region_log_prior``), not the prior at its representative.
* **Levels.** All level-1 nodes are evaluated: posterior = likelihood of the representative x region prior,
  normalised. A node is refined (its children evaluated at the next level) when its log posterior is
  within ``lam * T_l`` of the level's best: a member of a node lies up to ``T_l`` (silhouette distance) from
  its representative, so its own likelihood can be up to ``exp(lam T_l)`` better than the node's, and only a
  node further behind than that cannot hold the best sample. The same rule selects the leaves.
* **Leaf samples.** Every sample of a selected leaf gets posterior ``L(leaf) x pi(s)`` (section 4.3: samples in
  one leaf share its likelihood, and the motion model decides between them); the best is the frame's pose.
* **Carried posterior.** The leaf samples' posterior, normalised; the next frame's particles are the
  fewest samples holding ``carry_mass`` of it, at most ``max_particles`` (docs/MOCAP.md measures the cut
  against carrying more).
* **Likelihood.** ``L = exp(-lam d)`` with ``d`` the normalised centre-weighted XOR distance.
* **Start.** The known initial distribution (section 4.3): a normal distribution (``sigma0`` per joint)
  around a given pose.
"""
from __future__ import annotations

import time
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
PARTS = np.array([JOINT_PART[j] for j in MAIN_JOINTS])


@dataclass
class FilterParams:
    lam: float = 100.0               # chosen on validation clips (perf/mocap_tune.py, docs/MOCAP.md)
    occlusion_area: float = 4.0      # T_A, template pixels
    occlusion_factor: float = 5.0    # m
    carry_mass: float = 0.999
    max_particles: int = 64
    sigma0: float = 0.1              # the initial distribution's spread per joint, metres
    sigma_scale: float = 3.0         # multiplies each joint's library RMS displacement (chosen with lam)
    sigma_floor: float = 0.01


@dataclass
class FrameResult:
    best: int
    evaluations: list                 # likelihood (distance) evaluations per level
    prior_pairs: int                  # sample x particle Gaussian evaluations (every sample's prior)
    posterior_nodes: list             # nodes kept per level
    occluded: list = field(default_factory=list)   # joints occluded in the best estimate
    candidates: list = field(default_factory=list)  # representatives evaluated, per level
    region_members: list = field(default_factory=list)  # samples summed into the evaluated nodes' region priors
    leaf_samples: int = 0             # samples scored in the selected leaves
    particles: int = 0                # particles the prior was propagated from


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


def log_prior(samples: np.ndarray, px: np.ndarray, inv: np.ndarray, lw: np.ndarray) -> np.ndarray:
    """``log sum_m exp(lw_m + sum_d inv_md (c_d - x_md)^2)`` for candidate vectors ``samples [K, 48]``,
    particles ``px [M, 48]``, ``inv [M, 48]`` (= -1 / (2 sigma^2)) and log-weights ``lw [M]`` (which hold
    each Gaussian's normalisation): what ``kernels/motion.cl`` computes, by three matrix products."""
    c = samples.astype(np.float64)
    a = (c * c) @ inv.T - 2 * c @ (inv * px).T + ((px * px) * inv).sum(axis=1)[None] + lw[None]
    mx = a.max(axis=1, keepdims=True)
    return (mx + np.log(np.exp(a - mx).sum(axis=1, keepdims=True)))[:, 0]


def pose_table(vectors: np.ndarray) -> np.ndarray:
    """``[64, N]`` float32: each sample's 16 per-joint squared norms, then its 48 coordinates, one column a
    sample (what ``log_prior_fast`` multiplies)."""
    v = vectors.astype(np.float32)
    return np.ascontiguousarray(np.concatenate([(v ** 2).sum(axis=2), v.reshape(len(v), -1)], axis=1).T)


def log_prior_fast(table: np.ndarray, px: np.ndarray, inv: np.ndarray, lw: np.ndarray) -> np.ndarray:
    """``log_prior`` for the whole pose space (``table = pose_table(vectors)``) with per-joint variances, by
    one float32 matrix product and an in-place log-sum-exp over the particles (terms more than 80 nats
    below a sample's largest are dropped: they change its sum by less than exp(-80) of it)."""
    W = np.concatenate([inv[:, ::3], -2 * inv * px], axis=1).astype(np.float32)      # [M, 64]
    const = (((px * px) * inv).sum(axis=1) + lw).astype(np.float32)
    a = W @ table
    a += const[:, None]
    mx = a.max(axis=0)
    a -= mx
    np.maximum(a, -80.0, out=a)
    np.exp(a, out=a)
    return mx.astype(np.float64) + np.log(a.sum(axis=0, dtype=np.float64))


def _segment_logsumexp(values: np.ndarray, order: np.ndarray, starts: np.ndarray,
                       seg: np.ndarray | None = None) -> np.ndarray:
    """log sum exp of ``values`` over segments: ``values[order]`` cut at ``starts`` (``seg``: each element's
    segment, if known)."""
    v = values[order]
    mx = np.maximum.reduceat(v, starts)
    if seg is None:
        seg = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(v))))
    return mx + np.log(np.add.reduceat(np.exp(np.maximum(v - mx[seg], -80.0)), starts))


class TreeFilter:
    def __init__(self, tree: Tree, space: PoseSpace, D: Dictionary, sigmas: np.ndarray,
                 params: FilterParams | None = None, init_vector: np.ndarray | None = None):
        self.tree, self.space, self.D = tree, space, D
        self.p = params or FilterParams()
        self.sigmas = np.maximum(sigmas * self.p.sigma_scale, self.p.sigma_floor).astype(np.float64)
        self.children = [tree.children(l) for l in range(1, len(tree.rep))]
        self.init = init_vector
        self.flat = space.vectors.reshape(len(space), -1)
        self.table = pose_table(space.vectors)
        self.P1, self.A1 = D.packed[tree.rep[0]], D.area[tree.rep[0]]         # level 1: every frame, all nodes
        # level 1's members laid out node by node, for its region priors (all its nodes are evaluated)
        self.sizes = [np.array([len(m) for m in members]) for members in tree.members]
        self.level1 = np.concatenate(tree.members[0])
        self.level1_starts = np.concatenate([[0], np.cumsum(self.sizes[0])[:-1]])
        self.level1_seg = np.repeat(np.arange(len(self.sizes[0])), self.sizes[0])
        self.particles = None   # (sample indices [M], log weights [M])
        self.seconds = dict.fromkeys(("prior and level 1 likelihoods", "levels", "leaves"), 0.0)   # host time per part, all frames
        self._pool = None

    # -- the motion model
    def occluded(self, samples: np.ndarray) -> np.ndarray:
        """[M, 16] occlusion flags of the joints in each sample's own template (A_j < T_A)."""
        return self.D.part_area[samples][:, PARTS] < self.p.occlusion_area

    def particle_arrays(self):
        """(positions [M, 48], -1/(2 sigma^2) [M, 48], log-weights with the normalisation [M]) of the
        current particles: the head of the prior kernel's input."""
        if self.particles is None:
            x = self.init.reshape(1, -1).astype(np.float64)
            s = np.full((1, len(MAIN_JOINTS)), self.p.sigma0)
            lw = np.zeros(1)
        else:
            idx, lw = self.particles
            x = self.flat[idx].astype(np.float64)
            s = self.sigmas[None] * np.where(self.occluded(idx), self.p.occlusion_factor, 1.0)
        lw = lw - 3 * np.log(s).sum(axis=1)
        inv = np.repeat(-0.5 / s ** 2, 3, axis=1)
        return x, inv, lw

    def region_log_prior(self, level: int, lp: np.ndarray, nodes: np.ndarray | None = None) -> np.ndarray:
        """log of the prior mass of ``nodes`` (all when None) of ``level`` (0-based): the sum of their
        members' priors ``exp(lp)``."""
        members = self.tree.members[level]
        if nodes is None and level == 0:
            return _segment_logsumexp(lp, self.level1, self.level1_starts, self.level1_seg)
        if nodes is None:
            order, sizes = np.concatenate(members), self.sizes[level]
        else:
            order, sizes = np.concatenate([members[k] for k in nodes]), self.sizes[level][nodes]
        return _segment_logsumexp(lp, order, np.concatenate([[0], np.cumsum(sizes)[:-1]]))

    def _loglik(self, obs, obs_area, samples: np.ndarray | None) -> np.ndarray:
        """-lam d of ``samples`` (None: the level-1 representatives)."""
        P, A = (self.P1, self.A1) if samples is None else (self.D.packed[samples], self.D.area[samples])
        d = numerators_packed(P, obs[None]) / np.maximum(1, A + obs_area)
        return -self.p.lam * d

    def step(self, obs_packed: np.ndarray, obs_area: int) -> FrameResult:
        t, p = self.tree, self.p
        t0 = time.perf_counter()
        # level 1's likelihoods do not depend on the prior: on a second thread, beside the prior (both
        # numpy loops release the GIL; this host has two cores, like the PPE's two threads)
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="level1")
        level1 = self._pool.submit(self._loglik, obs_packed, obs_area, None)
        px, inv, lw = self.particle_arrays()
        lp = log_prior_fast(self.table, px, inv, lw)                # every sample's prior
        ll1 = level1.result()
        t1 = time.perf_counter()
        evals, kept, cands, summed = [], [], [], []
        nodes = np.arange(len(t.rep[0]))
        for level in range(len(t.rep)):
            reps = t.rep[level][nodes]
            cands.append(reps)
            ll = ll1 if level == 0 else self._loglik(obs_packed, obs_area, reps)
            post = ll + self.region_log_prior(level, lp, None if level == 0 else nodes)
            evals.append(len(reps))
            summed.append(int(self.sizes[level][nodes].sum()))
            keep_i = np.nonzero(post >= post.max() - p.lam * t.thresholds[level])[0]
            keep, keep_ll = nodes[keep_i], ll[keep_i]
            kept.append(len(keep))
            if level + 1 < len(t.rep):
                nodes = np.concatenate([self.children[level][k] for k in keep])
        t2 = time.perf_counter()
        # leaf samples: likelihood of their leaf, prior of their own pose
        members = [t.members[-1][k] for k in keep]
        samples = np.concatenate(members)
        owner_ll = np.repeat(keep_ll, [len(m) for m in members])
        post = owner_ll + lp[samples]
        post -= post.max()
        post -= np.log(np.exp(post).sum())
        order = np.argsort(-post, kind="stable")
        cum = np.cumsum(np.exp(post[order]))
        n = min(p.max_particles, int(np.searchsorted(cum, p.carry_mass)) + 1, len(order))
        best = int(samples[order[0]])
        w = post[order[:n]]
        w = w - np.log(np.exp(w).sum())
        self.particles = (samples[order[:n]], w)
        occ = self.occluded(np.array([best]))[0]
        t3 = time.perf_counter()
        for name, dt in (("prior and level 1 likelihoods", t1 - t0), ("levels", t2 - t1), ("leaves", t3 - t2)):
            self.seconds[name] += dt
        return FrameResult(best, evals, len(self.flat) * len(px), kept,
                           [MAIN_JOINTS[i] for i in np.nonzero(occ)[0]], cands, summed, len(samples), len(px))
