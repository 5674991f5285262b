"""Each tracked frame as task graphs on the runtime, and their cost on the machine models.

A frame's work, phase by phase (each phase a graph; phases run one after another):

1. ``bgsub``: SPE tasks stream the 320 x 240 RGB frame and the background through their local stores in
   row bands (16 rows, or fewer when a smaller local store cannot hold two bands) and put the foreground
   mask (``kernels/bgsub.cl``).
2. ``features``: a PPE step: open and close the mask (3 x 3), halve it, crop at its centroid, distance
   transform, weights, bit planes. Declared cost (no kernel): per full-resolution pixel 20 (four 3 x 3
   min/max passes done separably, 4.5 each, and the halving, 2), per template pixel 40 (two chamfer
   passes of 8, a 5 x 5 grey dilation done separably 10, centre weight and thickness ratio 6, 5 bit planes
   8, crop and centroid 8) cycles, charged on the PPE (and on a K8 core on the PC).
3. for every tree level and for the leaf samples (``leaves``), two phases: ``prior`` SPE tasks (``kernels/motion.cl``) over the
   candidates' pose vectors against the previous frame's particles, gathered by DMA list, and
   ``likelihood`` SPE tasks (``kernels/silhouette.cl`` fn 1) gathering the candidates' bit-plane templates
   by DMA list, double-buffered, against the observation; a PPE step normalises and selects
   (declared 30 cycles per candidate: exp, sum, compare). The priors are a phase of their own, before the
   likelihoods: a prior costs about seven times a likelihood but moves an eighth of the bytes, so the two
   are bound by different resources, and one phase would report only the longer part's bound. (Both in
   one graph, the PPE's in-order dispatch puts the priors first anyway: longest first keeps the SPEs
   balanced, and interleaving them left some SPEs with a prior and four likelihoods.)
   Batches (64 priors, 16 templates) shrink to what two work buffers in the local store can hold.

The candidates and particles per phase are those the filter actually used on that frame (recorded by
``TreeFilter``), so the timed work is the tracked work.
"""
from __future__ import annotations

import numpy as np

from cellsim.graph import Cost, TaskGraph
from cellsim.machine import Machine, graph_machine

FEATURE_CYCLES_PER_FRAME_PIXEL = 20
FEATURE_CYCLES_PER_TEMPLATE_PIXEL = 40
SELECT_CYCLES_PER_CANDIDATE = 30
TEMPLATE_BATCH = 16
PRIOR_BATCH = 64
PARTICLES = 64


def _split(n: int, parts: int) -> list[tuple[int, int]]:
    per = -(-n // parts)
    return [(a, min(n, a + per)) for a in range(0, n, per)]


def bgsub_graph(m: Machine, width: int = 320, height: int = 240, frame=None, background=None):
    g = TaskGraph(m, "bgsub")
    n = width * height
    fr = g.region("frame", frame.reshape(-1) if frame is not None else None, nbytes=3 * n)
    bg = g.region("background", background.reshape(-1) if background is not None else None, nbytes=3 * n)
    mask = g.region("mask", nbytes=n)
    rows_per = _band_rows(m, width, height)
    band = rows_per * width              # 16 rows: 15 KB of frame + 15 KB of background a chunk
    spes = m.spe.count
    rows = _split(height // rows_per, spes)
    for s, (a, b) in enumerate(rows):
        name = f"bgsub{s}"
        p = g.plan(name)
        bufs = [(p.ls.alloc(f"in{i}", 6 * band), p.ls.alloc(f"out{i}", band)) for i in range(2)]
        for i, r in enumerate(range(a, b)):
            inb, outb = bufs[i % 2]
            if i >= 2:
                p.wait(2 + i % 2)
            p.get_span(inb, fr, 3 * band, i % 2, src_off=3 * band * r)
            p.get_span(inb, bg, 3 * band, i % 2, buf_off=3 * band, src_off=3 * band * r)
            p.wait(i % 2)
            p.compute(0, inb, outb, 3 * band, dst_size=band, units=band, arg=40, name="bgsub")
            p.put_span(outb, mask, band, 2 + i % 2, dst_off=band * r)
        p.wait_all()
        g.spe_task(name, "bgsub", p, reads=[fr.slice(3 * band * a, 3 * band * (b - a)),
                                            bg.slice(3 * band * a, 3 * band * (b - a))],
                   writes=[mask.slice(band * a, band * (b - a))])
    return g, mask


def _band_rows(m: Machine, width: int, height: int) -> int:
    """Rows per bgsub chunk: 16, halved until two (6 + 1)-byte-per-pixel buffers fit the local store."""
    budget = m.ls_data_bytes - 2 * m.mfc.best_alignment
    rows = 16
    while rows > 1 and (2 * 7 * rows * width > budget or height % rows):
        rows //= 2
    return rows


def features_graph(m: Machine, S: int, width: int = 320, height: int = 240):
    g = TaskGraph(m, "features")
    cycles = FEATURE_CYCLES_PER_FRAME_PIXEL * width * height + FEATURE_CYCLES_PER_TEMPLATE_PIXEL * S * S
    g.ppe_step("observation features", None, cost={"ppu": Cost(cycles, 0), "k8": Cost(cycles, 0)})
    return g


def level_graph(m: Machine, name: str, candidates: np.ndarray, S: int, n_samples: int, particles: int,
                templates=None, obs=None, parts=("prior", "likelihood", "select")):
    """Priors and likelihoods of ``candidates`` (sample indices) on the SPEs, then the PPE's selection
    (``parts`` keeps only some of the three, e.g. one kernel's tasks for a roofline)."""
    g = TaskGraph(m, name)
    plane = S * S // 8
    tsize = 5 * plane
    dic = g.region("templates", templates, nbytes=n_samples * tsize)
    vec = g.region("pose_vectors", nbytes=n_samples * 192)
    head_size = 192 * particles + 4 * (-(-particles // 4) * 4) + 192   # particles, log-weights, 1/(2 sigma^2)
    part = g.region("particles", nbytes=head_size)
    ob = g.region("observation", obs, nbytes=tsize)
    K = len(candidates)
    spes = m.spe.count
    splits = _split(K, spes)
    slot = -(-4 * max(b - a for a, b in splits) // 16) * 16   # each task's results in its own aligned slot
    nums = g.region("numerators", nbytes=slot * len(splits))
    priors = g.region("priors", nbytes=slot * len(splits))
    for s, (a, b) in enumerate(splits if "prior" in parts else []):   # the long tasks first (see above)
        _gather_task(g, f"{name}.prior{s}", "motion", 0, part, vec, 192, candidates[a:b], PRIOR_BATCH,
                     particles, priors, s * slot, "prior")
    for s, (a, b) in enumerate(splits if "likelihood" in parts else []):
        _gather_task(g, f"{name}.lik{s}", "silhouette", 1, ob, dic, tsize, candidates[a:b], TEMPLATE_BATCH,
                     plane, nums, s * slot, "xorbits")
    if "select" not in parts:
        return g
    g.ppe_step(f"{name}.select", None, reads=[nums, priors], writes=[part],
               cost={"ppu": Cost(SELECT_CYCLES_PER_CANDIDATE * K, 0), "k8": Cost(SELECT_CYCLES_PER_CANDIDATE * K, 0)})
    return g


def _gather_task(g: TaskGraph, name: str, kernel: str, fn: int, head, items, item_size: int, index,
                 batch: int, arg: int, results, slot_off: int, what: str) -> None:
    """One SPE task: ``head`` (a region every compute needs first in its source) into two work buffers,
    then the ``item_size``-byte items ``index`` of ``items`` gathered by DMA list behind it, ``batch`` at a
    time and double-buffered, one uint/float result per item into an aligned slot of ``results``."""
    p = g.plan(name)
    n = len(index)
    m = g.machine
    esz = m.mfc.list_element_bytes
    outsz = -(-4 * n // 16) * 16
    # the batch shrinks to what fits: two work buffers and two lists next to the results (+ alignment slack)
    room = m.ls_data_bytes - outsz - 2 * head.size - 6 * m.mfc.best_alignment
    nb = max(1, min(batch, n, room // (2 * (item_size + esz))))
    work = [p.ls.alloc(f"work{i}", head.size + item_size * nb) for i in range(2)]
    lists = [p.ls.alloc(f"list{i}", esz * nb, align=8) for i in range(2)]
    out = p.ls.alloc("results", outsz)
    for w in work:
        p.get_span(w, head, head.size, 0)
    p.wait(0)
    chunks = list(range(0, n, nb))

    def fetch(i):
        c0, c1 = chunks[i], min(n, chunks[i] + nb)
        p.getl(work[i % 2].view(head.size), lists[i % 2],
               [(items, int(index[j]) * item_size, item_size) for j in range(c0, c1)], 1 + i % 2)
    fetch(0)
    for i, c0 in enumerate(chunks):
        if i + 1 < len(chunks):
            fetch(i + 1)
        p.wait(1 + i % 2)
        c1 = min(n, c0 + nb)
        p.compute(fn, work[i % 2], out, item_size * (c1 - c0), units=c1 - c0, arg=arg, dst_off=4 * c0,
                  dst_size=4 * (c1 - c0), name=what)
    p.put_span(out, results, outsz, 3, dst_off=slot_off)
    p.wait_all()
    g.spe_task(name, kernel, p, reads=[head, items], writes=[results.slice(slot_off, outsz)])


# ---------------------------------------------------------------------------- cost harness inputs
def prior_cost_input(k: int):
    rng = np.random.default_rng(3)
    M = PARTICLES
    X = rng.normal(0, 0.3, (M, 48)).astype(np.float32)
    lw = np.log(np.full(M, 1.0 / M, np.float32))
    inv = np.full(48, -1 / (2 * 0.05 ** 2), np.float32)
    C = (X[rng.integers(0, M, k)] + rng.normal(0, 0.05, (k, 48))).astype(np.float32)
    data = np.concatenate([X.ravel().view(np.uint8), lw.view(np.uint8), inv.view(np.uint8), C.ravel().view(np.uint8)])
    return data, bytes(16)


def bgsub_cost_input(n: int):
    from .video import background_photo
    bg = background_photo(320, 240).reshape(-1)[: 3 * n]
    rng = np.random.default_rng(4)
    fr = bg.astype(np.int16) + rng.normal(0, 3, bg.shape)
    fr[: len(fr) // 4] = 200   # a foreground block
    return np.concatenate([np.clip(fr, 0, 255).astype(np.uint8), bg]), bytes(16)


def frame_phases(m: Machine, result, candidates_per_level: list, S: int, n_samples: int,
                 width: int = 320, height: int = 240) -> list[tuple[str, TaskGraph]]:
    """The phase graphs of one tracked frame (``result``: the filter's FrameResult; candidates per level:
    the sample indices it evaluated)."""
    phases = [("bgsub", bgsub_graph(m, width, height)[0]), ("features", features_graph(m, S, width, height))]
    M = PARTICLES if result.prior_pairs and result.prior_pairs[0] > len(candidates_per_level[0]) else 1
    for lvl, cand in enumerate(candidates_per_level):
        name = f"level{lvl + 1}" if lvl + 1 < len(candidates_per_level) else "leaves"
        if len(cand):
            for part, parts in (("prior", ("prior",)), ("likelihood", ("likelihood", "select"))):
                phases.append((f"{name} {part}", level_graph(m, name, np.asarray(cand), S, n_samples, max(1, M),
                                                             parts=parts)))
    return phases


def time_frames(machine: Machine, frames, S: int, n_samples: int, width: int = 320, height: int = 240) -> list:
    """Each recorded frame's phases (objects with ``candidates`` and ``prior_pairs``) simulated on
    ``machine``, its graphs built for it (``graph_machine``): ``analysis.time_phases`` per frame."""
    from cellsim.sim.analysis import time_phases
    gm = graph_machine(machine)
    return [time_phases(frame_phases(gm, fr, fr.candidates, S, n_samples, width, height), machine)
            for fr in frames]
