"""The pose tree (the paper's four-step construction, recursive to a fixed depth).

For each node's sample set S at level l-1 (level 0 is one node holding the whole pose space):

1. a new node's representative is the sample nearest the mean of S (pose-vector space);
2. among samples whose silhouette distance to *every* representative so far exceeds T_l, the one with the
   largest mean distance to the representatives becomes the next representative; repeat until none exceeds;
3. every other sample joins the representative nearest to it (silhouette distance): the partitions S^j;
4. each node's representative is redefined as the sample of S^j nearest the mean of S^j.

Distances are ``silhouette.distance_packed`` on the dictionary's bit planes, one new representative
against all of S at a time (the running minimum and sum give steps 2 and 3). The build is cached on disk
keyed by its inputs, checkpointed every few seconds (between parent nodes, and inside the big level-1
split) so an interrupted build resumes where it stopped, shows progress, and can split the parent nodes of a level over a Dask cluster.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field

import numpy as np

from cellsim.paths import cache_dir, cache_file

from .dictionary import Dictionary
from .poses import PoseSpace
from .silhouette import numerators_packed



@dataclass
class Tree:
    """Nodes level by level: ``rep[l][k]`` the representative sample of node k of level l (l = 1..L),
    ``parent[l][k]`` its parent node at level l-1, ``members[l][k]`` its samples."""
    thresholds: list
    rep: list = field(default_factory=list)
    parent: list = field(default_factory=list)
    members: list = field(default_factory=list)

    @property
    def counts(self) -> list[int]:
        return [len(r) for r in self.rep]

    def node_of(self, level: int, n_samples: int) -> np.ndarray:
        """For each of the ``n_samples`` samples, its node at ``level`` (0-based, as ``members``)."""
        out = np.empty(n_samples, np.int64)
        for k, m in enumerate(self.members[level]):
            out[m] = k
        return out

    def children(self, level: int) -> list[np.ndarray]:
        """For each node of ``level``, the indices of its children at ``level + 1``."""
        kids = [[] for _ in self.rep[level - 1]]
        for k, p in enumerate(self.parent[level]):
            kids[p].append(k)
        return [np.array(c, dtype=np.int64) for c in kids]


CHECKPOINT_SECONDS = 10
LARGE = 4000  # nodes with more samples than this use the PoCL kernels (kernels/treedist.cl)


def split(samples: np.ndarray, space: PoseSpace, D: Dictionary, T: float, gpu=None, checkpoint=None):
    """Steps 1-4 for one node's samples; returns (representatives, partition of each sample)."""
    if gpu is not None and len(samples) > LARGE:
        return split_large(samples, space, D, T, gpu, checkpoint=checkpoint)
    S = samples
    P, A = D.packed[S], D.area[S]
    first = space.mean_index(S)
    reps = [first]
    is_rep = np.zeros(len(S), bool)
    pos = {int(s): k for k, s in enumerate(S)}
    is_rep[pos[first]] = True

    def dist_to(i):
        j = pos[i]
        return numerators_packed(P, P[j][None]) / np.maximum(1, A + A[j])
    d = dist_to(first)
    mind, sumd = d.copy(), d.copy()
    nearest = np.zeros(len(S), np.int64)
    while True:
        cand = (mind > T) & ~is_rep
        if not cand.any():
            break
        score = np.where(cand, sumd, -np.inf)
        j = int(np.argmax(score))
        i = int(S[j])
        reps.append(i)
        is_rep[j] = True
        d = dist_to(i)
        better = d < mind
        nearest[better] = len(reps) - 1
        mind = np.minimum(mind, d)
        sumd += d
    for k, i in enumerate(reps):        # a representative belongs to its own partition
        nearest[pos[i]] = k
    parts = [S[nearest == k] for k in range(len(reps))]
    reps = [space.mean_index(p) for p in parts]  # step 4
    return reps, parts


def split_large(samples, space, D, T, gpu, progress=None, checkpoint=None):
    """The same steps for a big node: step 2 follows only the samples still beyond T of every
    representative (their number only falls), step 3 assigns all samples to the final representatives in
    one pass; distances on PoCL. Same result as ``split``: a sample's nearest representative and its
    candidacy depend only on the distances, which the kernels compute with the same integers."""
    S = samples
    if checkpoint is not None and checkpoint.exists():   # resume step 2 where an interrupted build stopped
        z = np.load(checkpoint)
        reps, cand, mind, sumd = list(z["reps"]), z["cand"], z["mind"], z["sumd"]
    else:
        first = space.mean_index(S)
        reps = [first]
        cand = S[S != first]
        idx = gpu.upload_index(cand)
        d = gpu.dist_one(idx, cand, first, D.area)
        keep = d > T
        cand, mind, sumd = cand[keep], d[keep], d[keep].copy()
    last = time.monotonic()
    while len(cand):
        j = int(np.argmax(sumd))
        i = int(cand[j])
        reps.append(i)
        cand = np.delete(cand, j)
        mind, sumd = np.delete(mind, j), np.delete(sumd, j)
        if not len(cand):
            break
        idx = gpu.upload_index(cand)
        d = gpu.dist_one(idx, cand, i, D.area)
        mind = np.minimum(mind, d)
        sumd += d
        keep = mind > T
        cand, mind, sumd = cand[keep], mind[keep], sumd[keep]
        if progress:
            progress(len(reps), len(cand))
        if checkpoint is not None and time.monotonic() - last > CHECKPOINT_SECONDS:
            with cache_file(checkpoint) as tmp:
                np.savez(tmp, reps=np.array(reps, np.int64), cand=cand, mind=mind, sumd=sumd)
            last = time.monotonic()
    if checkpoint is not None:
        checkpoint.unlink(missing_ok=True)
    nearest, _ = gpu.nearest(S, np.array(reps))
    for k, i in enumerate(reps):
        nearest[S == i] = k
    parts = [S[nearest == k] for k in range(len(reps))]
    parts = [p for p in parts if len(p)]
    return [space.mean_index(p) for p in parts], parts


def _key(space: PoseSpace, D: Dictionary, thresholds) -> str:
    from cellsim.paths import code_key
    from . import silhouette, treedist
    code = code_key(__file__, silhouette.__file__, treedist.__file__, "kernel:treedist")
    h = hashlib.sha256(json.dumps([code, [f.rsplit("/", 1)[-1] for f in space.files], len(space), D.S,
                                   list(map(float, thresholds))]).encode())
    h.update(D.packed[:: max(1, len(space) // 64)].tobytes())
    return h.hexdigest()[:16]


def build_tree(space: PoseSpace, D: Dictionary, thresholds, *, progress: bool = True, client=None,
               cache: bool = True) -> Tree:
    """Build (or load, or resume) the tree. ``client``: a dask.distributed Client to split parents over."""
    key = _key(space, D, thresholds)
    path = cache_dir() / "trees" / f"tree-{key}.npz"
    ckpt = path.with_suffix(".partial.npz")
    tree = Tree(list(map(float, thresholds)))
    if cache and path.exists():
        return _load(path, tree)
    state = _load_partial(ckpt) if cache and ckpt.exists() else None
    from tqdm import tqdm
    from .treedist import TreeDistances
    gpu = TreeDistances(D.packed, D.area) if len(space) > LARGE else None
    parents_members = [np.arange(len(space))]
    for level, T in enumerate(thresholds, start=1):
        reps, parent, members = [], [], []
        done = 0
        if state and state["level"] == level:
            reps, parent, members, done = state["reps"], state["parent"], state["members"], state["done"]
        elif state and state["level"] > level:
            tree.rep.append(state["levels"][level - 1]["rep"])
            tree.parent.append(state["levels"][level - 1]["parent"])
            tree.members.append(state["levels"][level - 1]["members"])
            parents_members = tree.members[-1]
            continue
        bar = tqdm(total=len(parents_members), initial=done, desc=f"tree level {level} (T={T:g})", unit="node",
                   disable=not progress)
        todo = list(range(done, len(parents_members)))
        if client is not None and len(todo) > 1:
            sp_f, d_f = client.scatter([space, D], broadcast=True)   # sent once, not with every task
            futs = client.map(split, [parents_members[k] for k in todo], space=sp_f, D=d_f, T=T, pure=False)
            results = client.gather(futs)
            for k, (r, parts) in zip(todo, results):
                reps += r
                parent += [k] * len(r)
                members += parts
                bar.update()
        else:
            last = time.monotonic()
            for k in todo:
                pm = parents_members[k]
                if len(pm) == 1:
                    r, parts = [int(pm[0])], [pm]
                else:
                    node_ckpt = ckpt.with_name(f"{ckpt.stem}.l{level}n{k}.npz") if cache else None
                    r, parts = split(pm, space, D, T, gpu, checkpoint=node_ckpt)
                reps += r
                parent += [k] * len(r)
                members += parts
                bar.update()
                if cache and time.monotonic() - last > 5:   # checkpoint: resumable after an interruption
                    _save_partial(ckpt, tree, level, reps, parent, members, k + 1)
                    last = time.monotonic()
        bar.close()
        tree.rep.append(np.array(reps, np.int64))
        tree.parent.append(np.array(parent, np.int64))
        tree.members.append(members)
        parents_members = members
        state = None
        if cache:
            _save_partial(ckpt, tree, level + 1, [], [], [], 0)
    if cache:
        _save(path, tree)
        ckpt.unlink(missing_ok=True)
    return tree


def _flat(members):
    sizes = np.array([len(m) for m in members], np.int64)
    return np.concatenate(members) if members else np.zeros(0, np.int64), sizes


def _unflat(flat, sizes):
    return np.split(flat, np.cumsum(sizes)[:-1]) if len(sizes) else []


def _write(path, tree: Tree, **extra):
    """The built levels of ``tree`` (plus ``extra`` arrays) to ``path``, atomically."""
    arrays = dict(extra)
    for l, (r, p, m) in enumerate(zip(tree.rep, tree.parent, tree.members), start=1):
        flat, sizes = _flat(m)
        arrays.update({f"rep{l}": r, f"parent{l}": p, f"members{l}": flat, f"sizes{l}": sizes})
    with cache_file(path) as tmp:
        np.savez(tmp, **arrays)


def _levels(z) -> list[dict]:
    out, l = [], 1
    while f"rep{l}" in z:
        out.append({"rep": z[f"rep{l}"], "parent": z[f"parent{l}"],
                    "members": _unflat(z[f"members{l}"], z[f"sizes{l}"])})
        l += 1
    return out


def _save(path, tree: Tree):
    _write(path, tree, thresholds=np.array(tree.thresholds))


def _load(path, tree: Tree) -> Tree:
    for lv in _levels(np.load(path)):
        tree.rep.append(lv["rep"])
        tree.parent.append(lv["parent"])
        tree.members.append(lv["members"])
    return tree


def _save_partial(path, tree, level, reps, parent, members, done):
    flat, sizes = _flat(members)
    _write(path, tree, level=level, done=done, reps=np.array(reps, np.int64), parent=np.array(parent, np.int64),
           members=flat, sizes=sizes)


def _load_partial(path):
    z = np.load(path)
    levels = _levels(z)
    return {"level": int(z["level"]), "done": int(z["done"]), "reps": list(z["reps"]), "parent": list(z["parent"]),
            "members": _unflat(z["members"], z["sizes"]), "levels": levels}
