"""Face speed: `python perf/face.py` (or `make bench-face`).

In one run, on frames of the built-in clip (640 x 480):

1. tracking: 500 points, each an 8 x 8 template against the 169 positions of its 20 x 20 window, through
   cellsim's SPE matcher graph on PoCL (templates and windows DMA-gathered), against a Python loop of
   `cv2.matchTemplate(window, template, TM_SQDIFF)` doing the same 500 x 169 work (the baseline), and the
   machine models' predicted milliseconds for the same graph, and the paper's "over 10x from parallelism
   and SIMD" checked in the model (the scalar kernel, fn 1, on one SPE against the SIMD one on eight);
2. make-up: the SPE rasteriser graph (the round face, 6,300 triangles, glam make-up) on PoCL, against its
   numpy reference (the baseline), in frames per second, and the predicted frames per second;
3. the whole frame, as `cellsim run face` does it (640 x 480, 500 points, glam make-up, bob hair): the
   tracker's step (templates, the matcher graph, the pose fit, visibility and re-seeding), the make-up
   graph and the hair graph, through the task graphs on PoCL, with both builds of the kernels (the frame
   tile-major from the camera's frame to the hair's composite, then back to rows, as the app does), against
   the paper's 33.3 ms budget (30 fps). Each phase is split into the Python that builds its graphs and
   the graphs' runs on PoCL (`FunctionalResult.seconds`: the transfers and the kernels);
4. the app's own frame loop (`stages.frames`, host build) with the render stage (make-up and hair) in a
   second process beside the tracking of the next frame, with one frame in flight and with two (as the
   app runs it by default: `--frames-in-flight`), against the same loop in one process (the baseline), in alternating rounds, with the
   pixels checked equal, each round's throughput, and each 2-process round's CPU: the tracker's and the
   render worker's seconds a frame, and the host's cores busy and stolen (Linux's /proc), and each
   frame's latency (from the start of its tracking to its result collected): this shared
   host's slow spells are the same work taking more CPU, not stolen time.

Host times are wall time, best of 3 (the whole frame: the median over frames 4 to 23 of the clip, after
three frames that build the kernels); the first run of each is a warm-up (kernel build).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import CpuUse, best_of  # noqa: E402
from cellsim.apps.face.clip import builtin_clip, first_chin  # noqa: E402
from cellsim.apps.face.makeup import (apply_makeup, apply_makeup_tiles, fit_lips, from_tiles, makeup_graph,  # noqa: E402
                                      makeup_layers, makeup_reference, rgb_to_tiles, to_tiles)
from cellsim.apps.face.match import match, match_graph  # noqa: E402
from cellsim.apps.face.model import load_model  # noqa: E402
from cellsim.apps.face.render import to_camera  # noqa: E402
from cellsim.apps.face.track import seed, State, windows, cut_templates  # noqa: E402
from cellsim.machine import graph_machine, load_machine  # noqa: E402
from cellsim.runtime import get_device, run_functional  # noqa: E402
from cellsim.sim import simulate  # noqa: E402


def main() -> int:
    cell, pc = load_machine("cell-be"), load_machine("opteron280x2")
    dev = get_device()
    frames, truth, cam = builtin_clip(n=12, progress=False)
    m = load_model(truth.model)
    print(f"host: {dev.description}")
    # the tracker's own points on frame 10, templates from frame 9
    k = 10
    st = State(m, truth.R[k - 1], truth.t[k - 1], truth.expr[k - 1].copy())
    prev = cv2.cvtColor(frames[k - 1], cv2.COLOR_RGB2GRAY)
    gray = cv2.cvtColor(frames[k], cv2.COLOR_RGB2GRAY)
    seed(st, prev, cam)
    tl, corners = windows(st.pos, cam)
    tpl = cut_templates(prev, tl)
    n = len(tpl)

    def opencv_loop():
        return np.stack([cv2.matchTemplate(gray[y:y + 20, x:x + 20], t, cv2.TM_SQDIFF)
                         for (x, y), t in zip(corners, tpl)])
    t_cv, want = best_of(opencv_loop, warm=True)
    t_cs, got = best_of(lambda: match(cell, gray, tpl, corners, device=dev), warm=True)
    same = np.array_equal(got, np.rint(want))
    t_build, (g, _) = best_of(lambda: match_graph(cell, gray, tpl, corners), warm=True)
    t_run, res = best_of(lambda: run_functional(g, dev), warm=True)
    ms_cell = simulate(g, cell).makespan_ns / 1e6
    g_pc, _ = match_graph(graph_machine(pc), gray, tpl, corners)
    ms_pc = simulate(g_pc, pc).makespan_ns / 1e6
    print(f"tracking, {n} points x 169 positions ({n * 169:,} 8 x 8 SSDs) per frame:")
    print(f"  cv2.matchTemplate loop (baseline)  {t_cv * 1e3:8.2f} ms   1.00x")
    print(f"  cellsim SPE matcher on PoCL        {t_cs * 1e3:8.2f} ms   {t_cv / t_cs:.2f}x   same scores: {same}")
    print(f"    of which the graph's DMA plans   {t_build * 1e3:8.2f} ms (Python), the SPE program run "
          f"{t_run * 1e3:.2f} ms ({t_cv / t_run:.2f}x)")
    print(f"  predicted cell-be                  {ms_cell:8.3f} ms")
    print(f"  predicted opteron280x2             {ms_pc:8.3f} ms")
    one = cell.with_overrides({"spe.count": 1})
    ms_scalar1 = simulate(match_graph(one, gray, tpl, corners, fn=1)[0], one).makespan_ns / 1e6
    ms_simd1 = simulate(match_graph(one, gray, tpl, corners)[0], one).makespan_ns / 1e6
    print(f"  the paper's 'over 10x from parallelism and SIMD' in the model: scalar kernel on 1 SPE "
          f"{ms_scalar1:.2f} ms, SIMD on 1 SPE {ms_simd1:.2f} ms ({ms_scalar1 / ms_simd1:.1f}x), SIMD on 8 SPEs "
          f"{ms_cell:.3f} ms: {ms_scalar1 / ms_cell:.1f}x in all")

    tex = makeup_layers("glam")
    e = dict(zip(("jaw", "blink", "smile"), truth.expr[k]))
    P = to_camera(m.shape(e), truth.R[k], truth.t[k])
    t_ref, ref = best_of(lambda: makeup_reference(frames[k], P, m, cam, tex), warm=True)
    t_spe, (out, _) = best_of(lambda: apply_makeup(cell, frames[k], P, m, cam, tex, dev), warm=True)
    rgba = to_tiles(np.concatenate([frames[k], np.full(frames[k].shape[:2] + (1,), 255, np.uint8)], 2))
    gm, _, tiles = makeup_graph(cell, rgba, P, m, cam, tex)
    mk_cell = simulate(gm, cell).makespan_ns / 1e6
    gp, _, _ = makeup_graph(graph_machine(pc), rgba, P, m, cam, tex)
    mk_pc = simulate(gp, pc).makespan_ns / 1e6
    print(f"make-up at {cam.width}x{cam.height}, {m.triangles} triangles, {tiles} tiles:")
    print(f"  numpy reference (baseline)         {1 / t_ref:8.2f} fps  1.00x")
    print(f"  cellsim SPE rasteriser on PoCL     {1 / t_spe:8.2f} fps  {t_ref / t_spe:.2f}x   same pixels: "
          f"{np.array_equal(out, ref)}")
    print(f"  predicted cell-be                  {1e3 / mk_cell:8.1f} fps  ({mk_cell:.3f} ms)")
    print(f"  predicted opteron280x2             {1e3 / mk_pc:8.1f} fps  ({mk_pc:.3f} ms)")
    whole_frame(cell)
    overlapped(cell)
    return 0


def overlapped(cell, frames: int = 26, rounds: int = 3) -> None:
    """The app's frame loop (``stages.frames``, host build) with the render stage in a second process, one
    frame in flight (2: ``cellsim run face --frames-in-flight 1``) or two (2+, as ``cellsim run face`` runs
    it: frame k + 1 is submitted while frame k still renders, so that neither stage's slow frames wait for
    the other's), against the same loop in
    one process (1, the baseline), in alternating rounds so that all three meet the same spells of this
    noisy host. Each round tracks the clip from its first frame; the first three frames of a round are not
    counted (the worker's first kernel builds). A round's figure is the median of its frame times; its
    throughput, the wall time from the collection of frame 3 to the last frame's over the frames between."""
    import time
    from cellsim.apps.face import hair as hairmod
    from cellsim.apps.face import stages
    from cellsim.apps.face.app import BUDGET_MS
    from cellsim.apps.face.track import Tracker
    clip, truth, cam = builtin_clip(n=frames + 4, progress=False)
    chin = first_chin(truth, cam)
    tex, db, dev = makeup_layers("glam"), hairmod.database("bob", progress=False), get_device()
    tr = Tracker(cell, clip[0], cam, chin, device=dev, variant="host")
    model = tr.st.model
    tex = fit_lips(tex, clip[0], tr.st.posed(), model, cam)
    kinds = ("1", "2", "2+")
    per: dict = {k: [] for k in kinds}
    thru: dict = {k: [] for k in kinds}
    lat: dict = {k: [] for k in kinds}  # each frame's latency: from the start of its tracking to its collection
    use: dict = {"2": [], "2+": []}     # the 2-process rounds' CPU: the tracker's, the worker's, the host's
    same = True
    with stages.renderer(1, cell, model, cam, tex, db, dev, "host", graphs=False) as one, \
            stages.renderer(2, cell, model, cam, tex, db, dev, "host", graphs=False) as two, \
            stages.renderer(2, cell, model, cam, tex, db, dev, "host", graphs=False, depth=2) as deep:
        pids = {"2": two._proc.pid, "2+": deep._proc.pid}
        for _ in range(rounds):
            outs = {}
            for kind, stage in zip(kinds, (one, two, deep)):
                tr = Tracker(cell, clip[0], cam, chin, device=dev, variant="host")
                ms, out, at = [], [], {}
                cpu = CpuUse([pids[kind]] if kind in pids else [])
                for fr in stages.frames(tr, stage, clip):
                    if fr.k == 3:
                        cpu.start()
                    if fr.seconds is not None and fr.k >= 3:
                        ms.append(fr.seconds * 1e3)
                    if fr.k >= 3:
                        lat[kind].append(fr.latency * 1e3)
                    at[fr.k] = time.perf_counter()
                    out.append(fr.rendered.rgba)
                if kind in pids:
                    use[kind].append({**cpu.stop(), "frames": len(clip) - 4, "pid": pids[kind]})
                per[kind].append(float(np.median(ms)))
                thru[kind].append((at[len(clip) - 1] - at[3]) / (len(clip) - 4) * 1e3)
                outs[kind] = out
            same &= all(np.array_equal(a, b) and np.array_equal(a, c) for a, b, c in zip(*(outs[k] for k in kinds)))
    print(f"the whole frame as `cellsim run face` runs it ({frames} frames, host build, median per round; "
          f"{rounds} rounds, alternating):")
    labels = {"1": "1 process: track, then render (baseline)",
              "2": "2 processes, 1 frame in flight",
              "2+": "2 processes, 2 frames in flight (the app's)"}
    for kind in kinds:
        ms = np.array(per[kind])
        print(f"  {labels[kind]:52s} {' '.join(f'{v:6.1f}' for v in ms)} ms   {1e3 / np.median(ms):5.1f} fps   "
              f"{np.median(per['1']) / np.median(ms):.2f}x   {np.median(ms) / BUDGET_MS:.2f}x the 33.3 ms budget")
    print("  throughput (wall time a frame over each round):  "
          + ";  ".join(f"{kind} {' '.join(f'{v:.1f}' for v in thru[kind])} ms" for kind in kinds))
    print("  latency (a frame's tracking begun to its result collected; median, p90 over the rounds):  "
          + ";  ".join(f"{kind} {np.median(lat[kind]):.1f}, {np.percentile(lat[kind], 90):.1f} ms" for kind in kinds)
          + "\n  (the loop tracks frame k + 1 before it collects frame k, in one process too, where the render "
          "of frame k waits for it)")
    print(f"  same pixels in every frame: {same}")

    def row(xs, fmt):
        return " ".join(format(x, fmt) for x in xs)
    for kind, rows in use.items():
        if rows and rows[0]["busy"]:
            tr_ms = [u["self"] / u["frames"] * 1e3 for u in rows]
            wk_ms = [u[u["pid"]] / u["frames"] * 1e3 for u in rows]
            print(f"  {kind} processes' CPU a frame: tracker {row(tr_ms, '5.1f')} ms, render worker "
                  f"{row(wk_ms, '5.1f')} ms; the host's cores busy {row([u['busy'] for u in rows], '.2f')} of "
                  f"{os.cpu_count()}, stolen {row([u['steal'] for u in rows], '.2f')}")
    print("  (in a slow spell the same work takes more CPU)")


def whole_frame(cell, frames: int = 20) -> None:
    """The app's frame loop, phase by phase, with each build of the kernels."""
    import time
    import cellsim.runtime as runtime
    from cellsim.apps.face import hair as hairmod
    from cellsim.apps.face.app import BUDGET_MS
    from cellsim.apps.face.track import EXPR, Tracker
    clip, truth, cam = builtin_clip(n=frames + 4, progress=False)
    chin = first_chin(truth, cam)
    tex, db, dev = makeup_layers("glam"), hairmod.database("bob", progress=False), get_device()
    runs: list[float] = []
    real = runtime.run_functional

    def counted(*a, **k):                 # the graphs' own run time, beside the frame's wall time (the apps
        # import run_functional from cellsim.runtime when they call it, so this wrapper sees every run)
        r = real(*a, **k)
        runs.append(r.seconds)
        return r
    print(f"the whole frame, {cam.width}x{cam.height}, 500 points, glam make-up, bob hair (median of {frames} "
          f"frames; ms):")
    print(f"  {'build':5s} {'track':>14s} {'make-up':>14s} {'hair':>14s} {'frame':>7s}   (each phase: Python + "
          f"graph runs)   against 33.3 ms")
    runtime.run_functional = counted
    try:
        for variant in ("host", "spu"):
            tr = Tracker(cell, clip[0], cam, chin, device=dev, variant=variant)
            st, rows = tr.st, []
            mk = fit_lips(tex, clip[0], st.posed(), st.model, cam)
            for k in range(1, len(clip)):
                row = []
                for phase in ("track", "makeup", "hair"):
                    runs.clear()
                    t0 = time.perf_counter()
                    if phase == "track":
                        res = tr.step(clip[k])
                        P = to_camera(st.model.shape(dict(zip(EXPR, res.expr))), res.R, res.t)
                    elif phase == "makeup":
                        out, _ = apply_makeup_tiles(cell, rgb_to_tiles(clip[k]), P, st.model, cam, mk, dev, variant)
                    else:
                        out = hairmod.apply_hair_tiles(cell, out, db, res.R, res.t, cam, dev, variant)[0]
                        from_tiles(out, cam.width, cam.height)
                    wall = time.perf_counter() - t0
                    row += [wall - sum(runs), sum(runs)]
                if k > 3:
                    rows.append(row)
            ms = np.median(np.array(rows) * 1e3, axis=0)
            frame = float(np.median(np.array(rows).sum(1) * 1e3))
            cells = "".join(f" {ms[2 * i]:6.1f} + {ms[2 * i + 1]:5.1f}" for i in range(3))
            print(f"  {variant:5s}{cells} {frame:7.1f}   {1e3 / frame:5.1f} fps, {frame / BUDGET_MS:.1f}x the budget")
    finally:
        runtime.run_functional = real


if __name__ == "__main__":
    sys.exit(main())
