"""Face tracking, make-up and hair as a sweepable study (``cellsim sweep face``).

The workload is recorded once: the built-in clip tracked for real (its first ``track_frames``, default
30), and of those ``frames`` (default 8) evenly spaced frames' work kept: the frame, every point's
template and search window, the points re-seeded, the fitted mesh, the hair views and their placement.
A point only rebuilds those frames' graphs for its machine and times them. Workload keys: ``points``
(time the first N tracked points, at most those tracked), ``makeup`` and ``hair`` (1 to include the
phase, 0 to leave it out).
"""
from __future__ import annotations

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, graph_machine, load_machine


class FaceStudy:
    name = "face"
    phases = ("frame prep", "track", "pose", "makeup", "hair")
    paper_ms = {"cell-be": 1000 / 30}
    workload_keys = {"points": (500, "tracked points timed (the paper's about 500)"),
                     "makeup": (1, "1: render the make-up, 0: leave the phase out"),
                     "hair": (1, "1: blend and composite the hair, 0: leave them out")}

    def record(self, machine: Machine, opts: dict, progress: bool = True):
        from .clip import builtin_clip
        from .hair import angles, database, nearest_views, placement
        from .model import chin_contour, load_model
        from .render import project, to_camera
        from .track import EXPR, Tracker
        unknown = set(opts) - {"frames", "track_frames"}
        if unknown:
            raise CellsimError(f"sweep face: unknown recording option(s) {sorted(unknown)}; "
                               "known: ['frames', 'track_frames']")
        nt = int(opts.get("track_frames") or 30)
        n = int(opts.get("frames") or 8)
        clip, truth, cam = builtin_clip(n=nt, progress=progress)
        tm = load_model(truth.model)
        P0 = project(to_camera(tm.vertices, truth.R[0], truth.t[0]), cam)
        mouth = project(to_camera(tm.landmarks["mouth"][None], truth.R[0], truth.t[0]), cam)[0]
        cell = machine if machine.kind == "cell" else load_machine("cell-be")
        tr = Tracker(cell, clip[0], cam, chin_contour(P0, mouth, tm))
        keep = set(np.unique(np.linspace(1, len(clip) - 1, n).round().astype(int)).tolist())
        database("bob", progress=progress)
        rows = []
        for k in range(1, len(clip)):
            r = tr.step(clip[k])
            if k not in keep:
                continue
            yaw, pitch, _ = angles(r.R)
            views, w = nearest_views(yaw, pitch)
            rows.append({"frame": k, "gray": cv2.cvtColor(clip[k], cv2.COLOR_RGB2GRAY), "templates": r.templates,
                         "corners": r.corners, "reseeded": r.reseeded, "pose_points": r.pose_points,
                         "visibility": r.visibility, "scored": r.scored, "gap": r.gap,
                         "seeding": r.seeding,
                         "P": to_camera(tr.st.model.shape(dict(zip(EXPR, r.expr))), r.R, r.t),
                         "views": views, "weights": w, "A": placement(r.R, r.t, cam)})
        return {"model": tr.st.model.name, "cam": cam, "frames": rows}

    def describe(self, w) -> dict:
        return {"frames": len(w["frames"]), "frame": [w["cam"].width, w["cam"].height], "model": w["model"],
                "points": int(len(w["frames"][0]["templates"]))}

    def workload_defaults(self, w) -> dict:
        return {"points": int(len(w["frames"][0]["templates"])), "makeup": 1, "hair": 1}

    def _phases(self, w, gm: Machine, params: dict, row: dict):
        from .hair import database
        from .makeup import makeup_layers
        from .model import load_model
        from .timing import frame_phases
        k = int(params["points"])
        if k < 1 or k > len(row["templates"]):
            raise CellsimError(f"points = {k}: the recording tracked {len(row['templates'])}; choose 1..that")
        cam = w["cam"]
        return frame_phases(gm, width=cam.width, height=cam.height, gray=row["gray"],
                            templates=row["templates"][:k], corners=row["corners"][:k], reseeded=row["reseeded"],
                            pose_points=[min(c, k) for c in row["pose_points"]], visibility=row.get("visibility"),
                            scored=row.get("scored"), gap=row.get("gap"), seeding=_seeding(row.get("seeding"), k),
                            P=row["P"], model=load_model(w["model"]), cam=cam,
                            tex=makeup_layers("glam") if int(params["makeup"]) else None,
                            hair_db=database("bob", progress=False) if int(params["hair"]) else None,
                            views=row["views"], weights=row["weights"], hair_A=row["A"])

    def evaluate(self, w, m: Machine, params: dict) -> list[dict]:
        from cellsim.sim.analysis import time_phases
        gm = graph_machine(m)
        return [time_phases(self._phases(w, gm, params, row), m) for row in w["frames"]]

    def roofline_graphs(self, w, m: Machine) -> list:
        gm = graph_machine(m)
        ph = self._phases(w, gm, self.workload_defaults(w), w["frames"][len(w["frames"]) // 2])
        return [(name, g) for name, g in ph if any(t.is_spe for t in g.tasks)]


def make_app(name: str = "face") -> FaceStudy:
    return FaceStudy()


def _seeding(s, k: int):
    """The recorded re-seeding sizes with ``k`` points tracked: the keep test's median over at most k."""
    return None if s is None else (*s[:4], min(s[4], k))
