"""Each face frame as task graphs, and their cost on the machine models.

A frame's work, phase by phase (each phase a graph; phases run one after another):

1. ``frame prep``: a PPE step (a core's on the PC): the camera's RGB to grey (for matching) and to RGBA
   in tiles (for the renderers), ``kernels/host.cl`` fn 10.
2. ``track``: the SPE matcher (``match.py``): every point's template and 20 x 20 window gathered by DMA
   list into a local store, 169 SSDs, the scores put back.
3. ``pose``: Gauss-Newton for pose and expression (``pose.py``): per iteration, SPE tasks accumulate the
   normal equations over their points (``kernels/pose.cl``) and the PPE solves (host fn 11); a residual
   pass per round (fn 12), the visibility (the vertices facing the camera, fn 17, the vertices projected,
   fn 14, and the z-buffer read at the points' and candidates' pixels, fn 16) and the re-seeding
   (Shi-Tomasi scores, fn 13, and the new templates cut) on the PPE (``pose.py``).
4. ``makeup``: the make-up rasteriser (``makeup.py``), including its PPE projection and binning.
5. ``hair``: the hair's blend and composite, tile by tile (``hair.py``).

The matching, pose, rasterising and hair work are the frame's real work, measured by the functional run
(the points tracked, the points in each Gauss-Newton round, the triangles binned, the quads tested, the
hair footprint), so the timed work is the work that produced the output video.
"""
from __future__ import annotations

import numpy as np

from cellsim.graph import HostCall, TaskGraph
from cellsim.machine import Machine


def prep_graph(m: Machine, width: int, height: int) -> TaskGraph:
    """The frame prep: the camera's RGB frame in, its grey and tiled RGBA copies out."""
    g = TaskGraph(m, "frame prep")
    n = width * height
    rgb = g.region("camera frame", nbytes=3 * n)
    gray = g.region("gray", nbytes=n)
    rgba = g.region("frame", nbytes=4 * n)
    g.ppe_step("frame prep", None, reads=[rgb], writes=[gray, rgba], calls=[HostCall("host", 10, n, 8 * n)])
    return g


def frame_phases(m: Machine, *, width: int, height: int, gray, templates, corners, reseeded: int, pose_points,
                 P, model, cam, tex, hair_db, views, weights, hair_A, frame_rgba=None, built: dict | None = None,
                 visibility: tuple | None = None, scored: int | None = None, gap: tuple | None = None,
                 seeding: tuple | None = None):
    """The phases of one frame on machine ``m`` (a cell machine, or ``graph_machine`` of a PC).
    ``built``: graphs the functional run already built for ``m`` (``track``, ``makeup``, ``hair``), used as
    they are instead of being built again. ``visibility``: the size of the tracker's z-buffer read
    (``FrameResult.visibility``); ``scored``: the candidates it scored (``FrameResult.scored``); ``gap``: its
    seeds' gap test's size (``FrameResult.gap``); ``seeding``: the re-seeding's other sizes
    (``FrameResult.seeding``)."""
    from .hair import hair_graph
    from .makeup import makeup_graph
    from .match import match_graph
    built = built or {}
    phases = [("frame prep", prep_graph(m, width, height))]
    phases.append(("track", built.get("track") or match_graph(m, gray, templates, corners)[0]))
    from .pose import timing_graph
    from .track import ITERS
    phases.append(("pose", timing_graph(m, list(pose_points), ITERS, reseeded, len(templates),
                                        visibility=visibility, width=width, height=height, scored=scored,
                                        gap=gap, seeding=seeding)))
    if tex is not None:
        phases.append(("makeup", built.get("makeup") or makeup_graph(m, frame_rgba, P, model, cam, tex)[0]))
    if hair_db is not None:
        phases.append(("hair", built.get("hair") or hair_graph(m, frame_rgba, hair_db, views, weights, hair_A, cam)[0]))
    return phases


def aggregate(per_frame: list[dict]) -> dict:
    """Mean milliseconds per frame and per phase, each phase's most common bound."""
    from collections import Counter
    names = list(per_frame[0]["phases"])
    out = {"ms_per_frame": float(np.mean([f["ms"] for f in per_frame])), "phases": {}}
    for nm in names:
        rows = [f["phases"][nm] for f in per_frame if nm in f["phases"]]
        out["phases"][nm] = {
            "ms": float(np.mean([r["ms"] for r in rows])),
            "bound_by": Counter(r["bound_by"] for r in rows).most_common(1)[0][0],
            "reason": rows[len(rows) // 2]["reason"],
            "bytes_moved": float(np.mean([r["bytes_moved"] for r in rows])),
            "compute": float(np.mean([r["compute"] for r in rows])),
        }
    return out
