"""Gesture recognition as a sweepable study (``cellsim sweep gesture``).

The workload is frames of the built-in demo clip (grey), recorded once. A cascade's work is data-
dependent and its tiles depend on the local store, so a point runs the four detectors on those frames for
real (PoCL, the point's machine's local store) to measure each tile's feature evaluations, then times the
charged graph on the point's machine. Workload keys: ``scales`` (detector sizes, the paper's 12) and
``scale_factor``.
"""
from __future__ import annotations

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, graph_machine


class GestureStudy:
    name = "gesture"
    phases = ("detect",)
    paper_ms: dict = {}
    workload_keys = {"scales": (12, "detector sizes scanned (the paper's 12)"),
                     "scale_factor": (1.18, "size ratio between consecutive scales")}

    def record(self, machine: Machine, opts: dict, progress: bool = True):
        from .app import demo_clip
        unknown = set(opts) - {"frames"}
        if unknown:
            raise CellsimError(f"sweep gesture: unknown recording option(s) {sorted(unknown)}; known: ['frames']")
        frames, _ = demo_clip()
        n = int(opts.get("frames") or 8)
        pick = np.unique(np.linspace(0, len(frames) - 1, n).round().astype(int))
        return [cv2.cvtColor(frames[k], cv2.COLOR_RGB2GRAY) for k in pick]

    def describe(self, w) -> dict:
        return {"frames": len(w), "frame": [int(w[0].shape[1]), int(w[0].shape[0])]}

    def workload_defaults(self, w) -> dict:
        return {"scales": 12, "scale_factor": 1.18}

    def evaluate(self, w, m: Machine, params: dict) -> list[dict]:
        from cellsim.sim.analysis import time_phases
        from .app import MIN_NEIGHBORS, detectors, pyramid_of
        from .detect import detect
        scales, sf = int(params["scales"]), float(params["scale_factor"])
        if scales < 1 or sf <= 1.0:
            raise CellsimError(f"scales = {scales}, scale_factor = {sf}: need at least 1 scale and a factor above 1")
        cascs = detectors()
        gm = graph_machine(m)
        out = []
        for gray in w:
            det = detect(gm, cascs, gray, scale_factor=sf, min_neighbors=MIN_NEIGHBORS, max_scales=scales,
                         pyramid=pyramid_of(cascs))
            out.append(time_phases([("detect", det.graph)], m))     # charged with this frame's work
        return out

    def roofline_graphs(self, w, m: Machine) -> list:
        from .app import detectors, pyramid_of
        from .detect import detect
        gm = graph_machine(m)
        cascs = detectors()
        det = detect(gm, cascs, w[len(w) // 2], scale_factor=1.18, max_scales=12, pyramid=pyramid_of(cascs))
        return [("detect (4 detectors, 12 scales)", det.graph)]


def make_app(name: str = "gesture") -> GestureStudy:
    return GestureStudy()
