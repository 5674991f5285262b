"""The tree-based filter on a pose space built around a known sequence: it must track a sequence drawn from
its own dictionary exactly, recover from a flipped start, and carry region priors that are the sums of
their members' priors."""
from pathlib import Path

import numpy as np
import pytest

from cellsim.apps.mocap.filter import FilterParams, TreeFilter, joint_sigmas, log_prior

SEQ = 40            # frames of the library turn 69_18 at 15 fps


@pytest.fixture(scope="module")
def seq(cell):
    """A pose space: 69_18's frames 161, 169, ..., at yaw 0 (samples 0..39), the same frames turned 180
    degrees (samples 40..79) and 900 other library samples at 15-degree yaws; its dictionary and tree."""
    from cellsim.apps.mocap.body import load_body
    from cellsim.apps.mocap.dictionary import build_dictionary
    from cellsim.apps.mocap.poses import library, make_space
    from cellsim.apps.mocap.bvh import read_bvh
    from cellsim.apps.mocap.tree import build_tree
    body = load_body("M170-92")
    files = library(["63_07", "69_17"])
    c = [Path(f).stem for f in files].index("69_18")
    rng = np.random.default_rng(7)
    frames = 1 + 8 * (20 + np.arange(SEQ))      # the turn itself: about 4 degrees a frame
    lengths = [len(read_bvh(f).frames) for f in files]
    oc = rng.integers(0, len(files), 900)
    of = np.array([rng.integers(1, lengths[k]) for k in oc])
    clip = np.concatenate([[c] * SEQ, [c] * SEQ, oc])
    frame = np.concatenate([frames, frames, of])
    yaw = np.concatenate([np.zeros(SEQ), np.full(SEQ, np.pi), rng.integers(0, 24, 900) * np.pi / 12])
    space = make_space(body, files, clip, frame, yaw)
    D = build_dictionary(cell, body, space, 48, progress=False)
    tree = build_tree(space, D, (0.25, 0.1, 0.02), progress=False)   # fine leaves: the turn's frames apart
    return space, D, tree, joint_sigmas(body, space.files, 8)


def _track(seq, init: int, params=None):
    space, D, tree, sig = seq
    f = TreeFilter(tree, space, D, sig, params, space.vectors[init])
    return [f.step(D.packed[t], int(D.area[t])) for t in range(SEQ)], f


def test_a_sequence_from_the_dictionary_is_tracked_exactly(seq):
    """Observations that are the dictionary's own templates of a 15 fps turn give back those samples: each
    frame's estimate is the true sample, or (by the paper's design, samples of one leaf share its
    likelihood) a sample of the same leaf within 10 mm of it, at least 90% of them the true sample."""
    space, D, tree, _ = seq
    results, _ = _track(seq, 0)
    leaf = tree.node_of(len(tree.members) - 1, len(space))
    best = np.array([r.best for r in results])
    t = np.arange(SEQ)
    err = np.linalg.norm(space.vectors[best] - space.vectors[t], axis=2).mean(axis=1) * 1000
    assert ((best == t) | ((leaf[best] == leaf[t]) & (err < 10))).all(), list(zip(best, t, err.round(1)))
    assert (best == t).mean() >= 0.9


def test_a_blind_filter_fails_the_exact_test(seq):
    """The exact test can fail: with the likelihood switched off the estimate follows the prior alone and
    loses the sequence."""
    results, _ = _track(seq, 0, FilterParams(lam=0.0))
    assert sum(r.best == t for t, r in enumerate(results)) < SEQ // 2
    results, _ = _track(seq, 0, FilterParams(lam=3.0))      # a likelihood ten times too weak lags behind
    assert sum(r.best == t for t, r in enumerate(results)) < 0.9 * SEQ


def test_a_flipped_start_recovers(seq):
    """Started on the same pose turned 180 degrees (the front/back ambiguity), the estimate is back on the
    true sequence within 10 frames and stays there."""
    results, _ = _track(seq, SEQ)
    on = [r.best < SEQ for r in results]
    first = on.index(True)
    assert first <= 10 and all(on[first:])


def test_region_priors_are_the_sums_of_their_members(seq):
    space, D, tree, sig = seq
    f = TreeFilter(tree, space, D, sig, None, space.vectors[0])
    f.step(D.packed[0], int(D.area[0]))
    px, inv, lw = f.particle_arrays()
    lp = log_prior(space.vectors.reshape(len(space), -1), px, inv, lw)
    for level in range(len(tree.rep)):
        got = f.region_log_prior(level, lp)
        want = np.array([np.logaddexp.reduce(lp[m]) for m in tree.members[level]])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
        some = np.arange(0, len(tree.rep[level]), 3)
        np.testing.assert_allclose(f.region_log_prior(level, lp, some), want[some], rtol=1e-9, atol=1e-9)


def test_the_fast_prior_equals_the_kernel_form(seq):
    """The filter's float32 prior of every sample equals the direct float64 sum (what the kernel computes)
    wherever it can matter: within 100 nats of the best sample."""
    from cellsim.apps.mocap.filter import log_prior_fast
    space, D, tree, sig = seq
    f = TreeFilter(tree, space, D, sig, None, space.vectors[0])
    idx = np.concatenate([np.arange(0, 2 * SEQ, 5), [100, 300, 700]])   # both orientations, other samples
    f.particles = (idx, np.log(np.full(len(idx), 1 / len(idx))))
    px, inv, lw = f.particle_arrays()
    assert len({tuple(r) for r in inv}) > 1          # the particles' own occlusions give different sigmas
    want = log_prior(space.vectors.reshape(len(space), -1), px, inv, lw)
    got = log_prior_fast(f.table, px, inv, lw)
    near = want > want.max() - 100
    assert near.sum() > 10
    np.testing.assert_allclose(got[near], want[near], atol=5e-3)


def test_the_timed_graphs_compute_the_filters_numbers(seq, cell, device):
    """The prior and likelihood phases that the machine models time, run for real on PoCL, give the
    filter's own priors and silhouette numerators: the timed work is the tracked work."""
    from cellsim.apps.mocap.silhouette import numerators_packed, planes_bytes
    from cellsim.apps.mocap.timing import _split, level_graph, prior_graph, prior_head
    from cellsim.runtime import run_functional
    space, D, tree, sig = seq
    N = len(space)
    f = TreeFilter(tree, space, D, sig, None, space.vectors[0])
    idx = np.arange(0, 2 * SEQ, 7)
    f.particles = (idx, np.log(np.full(len(idx), 1 / len(idx))))
    px, inv, lw = f.particle_arrays()

    def per_task(res, n, slot):
        return np.concatenate([res[s * slot // 4: s * slot // 4 + (b - a)]
                               for s, (a, b) in enumerate(_split(n, cell.spe.count))])
    vec = np.ascontiguousarray(space.vectors.reshape(N, 48), np.float32)
    g, out, slot = prior_graph(cell, N, len(px), vectors=vec, head=prior_head(px, inv, lw))
    got = per_task(run_functional(g, device).read(out, np.float32), N, slot)
    want = log_prior(vec, px, inv, lw)
    near = want > want.max() - 100
    np.testing.assert_allclose(got[near], want[near], atol=0.05)       # float32 on the device

    obs = D.packed[5]
    cands = tree.rep[0]
    g = level_graph(cell, "level1", cands, 48, N, N, templates=planes_bytes(D.packed), obs=planes_bytes(obs),
                    select=False)
    nums = g.memory.regions["numerators"]
    res = run_functional(g, device).read(nums, np.uint32)
    K = len(cands)
    slot = -(-4 * max(b - a for a, b in _split(K, cell.spe.count)) // 16) * 16
    assert np.array_equal(per_task(res, K, slot), numerators_packed(D.packed[cands], obs[None]))
