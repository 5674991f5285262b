"""Detection speed: `python perf/gesture.py` (or `make bench-gesture`).

At 320x240 and 640x480 (the held-out demo scene), in one run:

1. the same work both ways: OpenCV's frontal-face cascade, 12 scales (factor 1.18), four times (standing
   for four detectors), through cellsim's SPE graphs on PoCL, against `cv2.CascadeClassifier.
   detectMultiScale` with the same cascade, scales and minNeighbors; the baseline is OpenCV's time. The
   graphs run in both builds of kernels/haar.cl: the host build (what `cellsim run gesture` runs: eight
   windows a vector, unaligned loads; tests/test_gesture.py holds it to the SPU program's results) and the
   SPU program itself (what the machine models count);
2. cellsim's four trained detectors (palm, fist, vsign, face) at 12 scales, on PoCL, and the machine
   models' predicted frames per second on cell-be and opteron280x2.

Wall time of the whole `detect()` call (pyramid, graph run, bookkeeping, grouping), best of 5 rounds; each
round times OpenCV and cellsim one after the other, so a slow moment of the host slows both. The kernels are
built before the clock starts.
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import best_of  # noqa: E402
from cellsim.apps.gesture.app import MIN_NEIGHBORS, SCALE_FACTOR, SCALES, detectors, pyramid_of, scene  # noqa: E402
from cellsim.apps.gesture.cascade import load_cascade  # noqa: E402
from cellsim.apps.gesture.detect import detect  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402
from cellsim.runtime import get_device  # noqa: E402
from cellsim.sim import simulate  # noqa: E402


def main() -> int:
    cell, pc = load_machine("cell-be"), load_machine("opteron280x2")
    dev = get_device()
    face = load_cascade("haarcascade_frontalface_default")
    cv = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    mine = detectors()
    print(f"host: {dev.description}")
    for (w, h) in ((320, 240), (640, 480)):
        gray = cv2.cvtColor(scene(w, h), cv2.COLOR_RGB2GRAY)
        maxs = int(round(24 * SCALE_FACTOR ** (SCALES - 1))) + 1

        def ours(variant):
            return detect(cell, [face] * 4, gray, scale_factor=SCALE_FACTOR, max_scales=SCALES,
                          min_neighbors=MIN_NEIGHBORS, device=dev, variant=variant)
        runs = {"cv": lambda: [cv.detectMultiScale(gray, scaleFactor=SCALE_FACTOR, minNeighbors=MIN_NEIGHBORS,
                                                   maxSize=(maxs, maxs)) for _ in range(4)],
                "host": lambda: ours("host"), "spu": lambda: ours("spu")}
        for f in runs.values():
            f()                                                   # kernel builds, graph, first-touch
        best, out = {}, {}
        for _ in range(5):
            for k, f in runs.items():
                t, out[k] = best_of(f, 1)
                best[k] = min(best.get(k, t), t)
        want = sorted(tuple(int(v) for v in b) for b in out["cv"][0])
        print(f"{w}x{h}, OpenCV frontal-face cascade x 4, 12 scales ({out['host'].windows // 4} windows each):")
        print(f"  cv2.CascadeClassifier (baseline)   {1 / best['cv']:7.2f} fps   1.00x")
        for k, label in (("host", "host build"), ("spu", "SPU program")):
            same = sorted(out[k].boxes[face.name]) == want
            print(f"  cellsim on PoCL, {label:12s}      {1 / best[k]:7.2f} fps   {best['cv'] / best[k]:.2f}x   "
                  f"same detections: {same}   ({out[k].variant} build ran)")
        t_m, dm = best_of(lambda: detect(cell, mine, gray, scale_factor=SCALE_FACTOR, max_scales=SCALES,
                                         min_neighbors=MIN_NEIGHBORS, device=dev, pyramid=pyramid_of(mine)), 5, warm=True)
        ms_cell = simulate(dm.graph, cell).makespan_ns / 1e6
        print(f"{w}x{h}, cellsim's four detectors, 12 scales ({dm.windows} windows, "
              f"{dm.feature_evaluations} feature evaluations):")
        print(f"  on PoCL (this host, {dm.variant} build)    {1 / t_m:7.2f} fps")
        print(f"  predicted cell-be                  {1e3 / ms_cell:7.2f} fps   ({ms_cell:.2f} ms)")
        from cellsim.apps.gesture.detect import timed_graph
        from cellsim.machine import graph_machine
        g = timed_graph(graph_machine(pc), mine, (w, h), dm.units, scale_factor=SCALE_FACTOR, min_size=None,
                        max_size=None, max_scales=SCALES, pyramid=pyramid_of(mine))
        ms_pc = simulate(g, pc).makespan_ns / 1e6
        print(f"  predicted opteron280x2             {1e3 / ms_pc:7.2f} fps   ({ms_pc:.2f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
