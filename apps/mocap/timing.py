"""Each tracked frame as task graphs on the runtime, and their cost on the machine models.

A frame's work, phase by phase (each phase a graph; phases run one after another):

1. ``bgsub``: SPE tasks stream the RGB frame and the background through their local stores in row bands
   (16 rows, or fewer when a smaller local store cannot hold two bands) and put the foreground mask
   (``kernels/bgsub.cl``).
2. ``features``: a PPE step (a core's on the PC) of host kernels (``kernels/host.cl``): open and close
   the mask (four 3 x 3 min/max passes, fns 0 and 1), resample it to the fine scale (SUPERSAMPLE times the
   template scale, fn 2), chamfer distance transform (fn 3), the grey dilation of the thickness (fn 4),
   sub-pixel centring, block averaging, weights and quantisation (fn 5), bit planes (fn 6).
3. ``prior``: the motion model's prior of *every* pose sample (the region priors need all of them), SPE
   tasks streaming the pose vectors against the previous frame's particles (``kernels/motion.cl``), each
   particle with its own occlusion-scaled sigmas.
4. for every tree level, ``levelN likelihood``: SPE tasks (``kernels/silhouette.cl`` fn 1) gathering the
   evaluated representatives' bit-plane templates by DMA list, double-buffered, against the observation;
   then a PPE step sums the region priors of the evaluated nodes (a log-sum-exp over their member samples)
   and thresholds their posteriors (host fn 7).
5. ``leaves select``: a PPE step scores every sample of the selected leaves (its leaf's likelihood plus its
   own prior), normalises, picks the best and keeps the carried posterior (host fn 8).

Batches (64 priors, 16 templates) shrink to what two work buffers in the local store can hold. The
representatives, region members, leaf samples and particles per phase are those the filter actually used
on that frame (recorded by ``TreeFilter``), so the timed work is the tracked work.
"""
from __future__ import annotations

import hashlib

import numpy as np

from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine, graph_machine

from .bgsub import _split, bgsub_graph  # noqa: F401  (the frame's first phase)

TEMPLATE_BATCH = 16
PRIOR_BATCH = 64
HARNESS_PARTICLES = 32  # the prior's cost harness (kernels/registry.py; Oclgrind gives it 32 KB of local memory)
VECTOR_BYTES = 192      # a pose vector: 16 joints x 3 floats, padded to 12 float4


def prior_head_bytes(particles: int) -> int:
    """The prior kernel's head: positions and inverse variances of each particle, then the log-weights."""
    return 2 * VECTOR_BYTES * particles + 4 * (-(-particles // 4) * 4)


def fine_size(S: int, width: int, height: int) -> tuple[int, int]:
    """The observation at the fine scale (the frame resampled to SUPERSAMPLE x template scale): (w, h)."""
    from .silhouette import SUPERSAMPLE
    from .video import scene_camera, template_scale
    f = SUPERSAMPLE * template_scale(scene_camera(width, height, 0.0), S)
    return int(round(width * f)), int(round(height * f))


def fine_pixels(S: int, width: int, height: int) -> int:
    w, h = fine_size(S, width, height)
    return w * h


def feature_calls(S: int, width: int, height: int) -> list[HostCall]:
    """The host kernels of one frame's observation features, with each one's working data."""
    from .silhouette import PLANES, SUPERSAMPLE
    n, fine, k = width * height, fine_pixels(S, width, height), SUPERSAMPLE
    calls = [HostCall("host", fn, n, 2 * n) for fn in (0, 1, 1, 0)]          # open, then close
    calls += [HostCall("host", 2, fine, n + fine),                           # resample to the fine scale
              HostCall("host", 3, fine, 5 * fine),                           # chamfer distance (floats)
              HostCall("host", 4, fine, 8 * fine),                           # thickness dilation
              HostCall("host", 5, (k * S) ** 2, 5 * fine + 2 * S * S),       # centre, average, weigh
              HostCall("host", 6, S * S, 2 * S * S + (1 + PLANES) * S * S // 8)]
    return calls


def features_graph(m: Machine, S: int, width: int = 320, height: int = 240):
    from .silhouette import PLANES
    g = TaskGraph(m, "features")
    mask = g.region("mask", nbytes=width * height)
    obs = g.region("observation", nbytes=(1 + PLANES) * S * S // 8)
    g.ppe_step("observation features", None, reads=[mask], writes=[obs], calls=feature_calls(S, width, height))
    return g


def prior_graph(m: Machine, n_samples: int, particles: int, vectors=None, head=None):
    """The prior of all ``n_samples`` pose vectors against ``particles`` particles: the samples split evenly
    over the SPEs, each task streaming its share behind the particles' head."""
    g = TaskGraph(m, "prior")
    vec = g.region("pose_vectors", vectors, nbytes=n_samples * VECTOR_BYTES)
    part = g.region("particles", head, nbytes=prior_head_bytes(particles))
    splits = _split(n_samples, m.spe.count)
    slot = -(-4 * max(b - a for a, b in splits) // 16) * 16
    out = g.region("priors", nbytes=slot * len(splits))
    for s, (a, b) in enumerate(splits):
        _gather_task(g, f"prior{s}", "motion", 0, part, vec, VECTOR_BYTES, (a, b), PRIOR_BATCH, particles,
                     out, s * slot, "prior", units_per_item=particles)
    return g, out, slot


def level_graph(m: Machine, name: str, candidates: np.ndarray, S: int, n_samples: int, region_members: int,
                templates=None, obs=None, select: bool = True):
    """Likelihoods of ``candidates`` (sample indices) on the SPEs, then the PPE's region priors over
    ``region_members`` samples and the nodes' posteriors (``select``)."""
    g = TaskGraph(m, name)
    plane = S * S // 8
    tsize = 5 * plane
    dic = g.region("templates", templates, nbytes=n_samples * tsize)
    priors = g.region("priors", nbytes=4 * n_samples)
    ob = g.region("observation", obs, nbytes=tsize)
    K = len(candidates)
    splits = _split(K, m.spe.count)
    slot = -(-4 * max(b - a for a, b in splits) // 16) * 16   # each task's results in its own aligned slot
    nums = g.region("numerators", nbytes=slot * len(splits))
    for s, (a, b) in enumerate(splits):
        _gather_task(g, f"{name}.lik{s}", "silhouette", 1, ob, dic, tsize, candidates[a:b], TEMPLATE_BATCH,
                     plane, nums, s * slot, "xorbits")
    if select:
        post = g.region("posteriors", nbytes=-(-5 * K // 16) * 16)
        g.ppe_step(f"{name}.select", None, reads=[nums, priors], writes=[post],
                   calls=[HostCall("host", 7, K + region_members, 8 * K + 4 * region_members + 5 * K)])
    return g


def leaves_graph(m: Machine, leaf_samples: int, n_samples: int):
    g = TaskGraph(m, "leaves")
    priors = g.region("priors", nbytes=4 * n_samples)
    parts = g.region("particles", nbytes=8 + 8 * 64)
    g.ppe_step("leaves.select", None, reads=[priors], writes=[parts],
               calls=[HostCall("host", 8, leaf_samples, 8 * leaf_samples + 8 + 8 * 64)])
    return g


def _gather_task(g: TaskGraph, name: str, kernel: str, fn: int, head, items, item_size: int, index,
                 batch: int, arg: int, results, slot_off: int, what: str, units_per_item: int = 1) -> None:
    """One SPE task: ``head`` (a region every compute needs first in its source) into two work buffers,
    then ``item_size``-byte items of ``items`` behind it, ``batch`` at a time and double-buffered, one
    uint/float result per item, put batch by batch (two result buffers) into an aligned slot of
    ``results``. ``index`` is either the items' indices (gathered by DMA list) or a ``(start, stop)`` range
    (streamed by plain gets)."""
    p = g.plan(name)
    stream = isinstance(index, tuple)
    n = index[1] - index[0] if stream else len(index)
    m = g.machine
    esz = m.mfc.list_element_bytes
    # the batch shrinks to what fits: two work buffers, two lists and two result buffers (+ alignment
    # slack); a multiple of 4 items, so each batch's results start on a quadword of the slot
    per_item = 2 * (item_size + 4 + (0 if stream else esz))
    room = m.ls_data_bytes - 2 * head.size - 8 * m.mfc.best_alignment
    nb = max(1, min(batch, n, room // per_item))
    if n > 4:
        nb = max(4, nb // 4 * 4)
    osz = -(-4 * nb // 16) * 16
    work = [p.ls.alloc(f"work{i}", head.size + item_size * nb) for i in range(2)]
    lists = [] if stream else [p.ls.alloc(f"list{i}", esz * nb, align=8) for i in range(2)]
    outs = [p.ls.alloc(f"results{i}", osz) for i in range(2)]
    for w in work:
        p.get_span(w, head, head.size, 0)
    p.wait(0)
    chunks = list(range(0, n, nb))

    def fetch(i):
        c0, c1 = chunks[i], min(n, chunks[i] + nb)
        if stream:
            p.get_span(work[i % 2], items, item_size * (c1 - c0), 1 + i % 2, buf_off=head.size,
                       src_off=(index[0] + c0) * item_size)
        else:
            p.getl(work[i % 2].view(head.size), lists[i % 2],
                   [(items, int(index[j]) * item_size, item_size) for j in range(c0, c1)], 1 + i % 2)
    fetch(0)
    for i, c0 in enumerate(chunks):
        if i + 1 < len(chunks):
            fetch(i + 1)
        p.wait(1 + i % 2)
        c1 = min(n, c0 + nb)
        if i >= 2:
            p.wait(3 + i % 2)                       # that result buffer's last put has left
        p.compute(fn, work[i % 2], outs[i % 2], item_size * (c1 - c0), units=(c1 - c0) * units_per_item,
                  arg=arg, dst_size=4 * (c1 - c0), name=what)
        p.put(outs[i % 2], results, -(-4 * (c1 - c0) // 16) * 16, 3 + i % 2, dst_off=slot_off + 4 * c0)
    p.wait_all()
    reads = [head, items.slice(index[0] * item_size, n * item_size) if stream else items]
    g.spe_task(name, kernel, p, reads=reads, writes=[results.slice(slot_off, -(-4 * n // 16) * 16)])


# ---------------------------------------------------------------------------- cost harness inputs
def prior_cost_input(n: int):
    """``n / HARNESS_PARTICLES`` candidates near that many weighted particles, each with its own sigmas."""
    M = HARNESS_PARTICLES
    k = n // M
    rng = np.random.default_rng(3)
    X = rng.normal(0, 0.3, (M, 48)).astype(np.float32)
    sig = rng.uniform(0.03, 0.25, (M, 48)).astype(np.float32)
    inv = (-1 / (2 * sig ** 2)).astype(np.float32)
    lw = (np.log(np.full(M, 1.0 / M)) - np.log(sig).sum(axis=1) / 3).astype(np.float32)
    C = (X[rng.integers(0, M, k)] + rng.normal(0, 0.05, (k, 48))).astype(np.float32)
    return prior_head(X, inv, lw, C), bytes(16)


def prior_head(X, inv, lw, C=None) -> np.ndarray:
    """The prior kernel's input bytes: positions, inverse variances and log-weights of the particles (as
    ``kernels/motion.cl`` reads them), then candidate vectors ``C`` if given."""
    M = len(X)
    lwp = np.zeros(-(-M // 4) * 4, np.float32)
    lwp[:M] = lw
    parts = [np.asarray(X, np.float32).ravel(), np.asarray(inv, np.float32).ravel(), lwp]
    if C is not None:
        parts.append(np.asarray(C, np.float32).ravel())
    return np.concatenate([a.view(np.uint8) for a in parts])


def bgsub_cost_input(n: int):
    from .video import background_photo
    bg = background_photo(320, 240).reshape(-1)[: 3 * n]
    rng = np.random.default_rng(4)
    fr = bg.astype(np.int16) + rng.normal(0, 3, bg.shape)
    fr[: len(fr) // 4] = 200   # a foreground block
    return np.concatenate([np.clip(fr, 0, 255).astype(np.uint8), bg]), bytes(16)


def _phase_builders(m: Machine, result, S: int, n_samples: int, width: int, height: int):
    """``(name, key, build)`` for each phase of a frame: ``build()`` makes its graph; phases with equal
    ``key`` (not None) are the same graph, so their timing is shared between frames."""
    M = max(1, result.particles)
    out = [("bgsub", ("bgsub", width, height), lambda: bgsub_graph(m, width, height)[0]),
           ("features", ("features", S, width, height), lambda: features_graph(m, S, width, height)),
           ("prior", ("prior", n_samples, M), lambda: prior_graph(m, n_samples, M)[0])]
    for lvl, cand in enumerate(result.candidates):
        if len(cand):
            name = f"level{lvl + 1}"
            cand = np.asarray(cand)
            # keyed by its candidates' bytes: a level that evaluates the same samples (level 1's every
            # representative, each frame) is the same graph, timed once
            key = (name, hashlib.sha1(cand.astype(np.int64).tobytes()).hexdigest(), len(cand),
                   result.region_members[lvl], S, n_samples)
            out.append((f"{name} likelihood", key,
                        lambda name=name, cand=cand, lvl=lvl: level_graph(m, name, cand, S, n_samples,
                                                                          result.region_members[lvl])))
    out.append(("leaves select", ("leaves", result.leaf_samples, n_samples),
                lambda: leaves_graph(m, result.leaf_samples, n_samples)))
    return out


def frame_phases(m: Machine, result, S: int, n_samples: int, width: int = 320,
                 height: int = 240) -> list[tuple[str, TaskGraph]]:
    """The phase graphs of one tracked frame (``result``: the filter's FrameResult or a recorded frame with
    its ``candidates``, ``region_members``, ``leaf_samples`` and ``particles``)."""
    return [(name, build()) for name, _, build in _phase_builders(m, result, S, n_samples, width, height)]


def time_frames(machine: Machine, frames, S: int, n_samples: int, width: int = 320, height: int = 240) -> list:
    """Each recorded frame's phases simulated on ``machine``, its graphs built for it (``graph_machine``),
    as ``analysis.time_phases`` gives them; a phase equal to one already timed (background subtraction,
    features, the priors from as many particles) is not built and simulated again."""
    from cellsim.sim.analysis import time_phases
    gm = graph_machine(machine)
    done: dict = {}
    out = []
    for fr in frames:
        phases = {}
        for name, key, build in _phase_builders(gm, fr, S, n_samples, width, height):
            if key is None or key not in done:
                t = time_phases([(name, build())], machine)["phases"][name]
                if key is not None:
                    done[key] = t
            phases[name] = t if key is None else done[key]
        out.append({"ms": sum(p["ms"] for p in phases.values()), "phases": phases})
    return out
