"""Motion capture as a sweepable study (``cellsim sweep mocap``).

The workload is recorded once: the held-out clip is tracked for real (the paper-scale pose space, tree and
dictionary, from the cache when they exist) and, for each frame, the sample indices the filter evaluated
per tree level are kept. A point then only rebuilds that frame's task graphs for its machine and workload
keys and simulates them, so it costs model time, not a rebuild.

Workload keys (and what a point does with them):

- ``silhouette``: template side S. The templates gathered per candidate are 5 S^2/8 bytes (bit planes),
  and the dictionary in main memory 57,136 times that; the candidates stay the recorded ones.
- ``poses``: entries in the dictionary. Changes its footprint (it must fit main memory), the spread of
  the gathered addresses and the priors (every sample's, each frame); the likelihood evaluations per frame
  stay the recorded ones, because how the tree's breadth grows with pose density is only known by
  rebuilding it. Combine with ``evaluations`` to model a denser tree.
- ``evaluations``: a multiple of every level's recorded candidates, region members and leaf samples (more,
  or fewer, distance evaluations per frame).
- ``resolution``: the camera frame ``WIDTHxHEIGHT`` that background subtraction and the features step
  process (the tracking itself was recorded at 320 x 240).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine

from .poses import PAPER_POSES
from .timing import time_frames

PHASES = ("bgsub", "features", "prior", "level1 likelihood", "level2 likelihood", "level3 likelihood",
          "leaves select")


@dataclass
class RecordedFrame:
    candidates: list            # per level, the representatives evaluated (int32 arrays)
    region_members: list        # per level, the samples summed into the evaluated nodes' region priors
    leaf_samples: int           # samples scored in the selected leaves
    particles: int              # particles the priors were propagated from


@dataclass
class Workload:
    clip: str
    body: str
    poses: int
    silhouette: int
    thresholds: tuple
    tree_nodes: list
    frames: list = field(default_factory=list)     # RecordedFrame, the timed subset
    tracked_frames: int = 0
    mpjpe_mm: float = float("nan")


def _resolution(v) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in str(v).lower().split("x"))
    except ValueError:
        raise CellsimError(f"resolution {v!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if w <= 0 or h <= 0 or w % 16:
        raise CellsimError(f"resolution {v!r}: width must be a positive multiple of 16 (DMA rows) and height positive")
    return w, h


class MocapStudy:
    name = "mocap"
    phases = PHASES
    paper_ms = {"cell-be": 86.0, "opteron280x2": 128.0}
    workload_keys = {
        "silhouette": (48, "template side S in pixels (the paper's 48)"),
        "poses": (PAPER_POSES, "dictionary entries (the recorded evaluations per frame are kept)"),
        "evaluations": (1.0, "multiple of the recorded candidates per level"),
        "resolution": ("320x240", "camera frame WIDTHxHEIGHT for background subtraction and features"),
    }
    record_keys = {"clip": "63_07", "body": "M170-92", "poses": PAPER_POSES, "silhouette": 48,
                   "thresholds": None, "track_frames": None, "frames": None}

    def record(self, machine: Machine, opts: dict, progress: bool = True) -> Workload:
        from .app import PAPER_THRESHOLDS
        from .pipeline import Config, track
        o = {**self.record_keys, **{k: v for k, v in opts.items() if v is not None}}
        unknown = set(opts) - set(self.record_keys)
        if unknown:
            raise CellsimError(f"sweep mocap: unknown recording option(s) {sorted(unknown)}; "
                               f"known: {sorted(self.record_keys)}")
        thresholds = tuple(o["thresholds"] or PAPER_THRESHOLDS)
        rec_machine = machine if machine.kind == "cell" else None
        if rec_machine is None:
            from cellsim.machine import load_machine
            rec_machine = load_machine("cell-be")
        r = track(rec_machine, Config(clip=o["clip"], body=o["body"], poses=int(o["poses"]),
                                      silhouette=int(o["silhouette"]), thresholds=thresholds,
                                      frames=o["track_frames"]), progress=progress)
        return self.from_run(r, o["frames"])

    @staticmethod
    def from_run(r, frames: int | None = None) -> Workload:
        """The workload of a ``pipeline.track`` result: ``frames`` of its frames, evenly spaced (all if None)."""
        from pathlib import Path
        n = len(r.results)
        pick = range(n) if not frames or frames >= n else np.unique(np.linspace(0, n - 1, frames).round().astype(int))
        return Workload(clip=Path(str(r.config.clip)).stem, body=r.config.body, poses=len(r.space),
                        silhouette=r.config.silhouette, thresholds=tuple(r.config.thresholds),
                        tree_nodes=list(r.tree.counts),
                        frames=[RecordedFrame([np.asarray(c, np.int32) for c in r.results[k].candidates],
                                              list(r.results[k].region_members), r.results[k].leaf_samples,
                                              r.results[k].particles) for k in pick],
                        tracked_frames=n, mpjpe_mm=float(np.nanmean(r.errors_mm)))

    def describe(self, w: Workload) -> dict:
        evals = [sum(len(c) for c in f.candidates) for f in w.frames]
        return {"clip": w.clip, "body": w.body, "poses": w.poses, "silhouette": w.silhouette,
                "thresholds": list(w.thresholds), "tree_nodes": w.tree_nodes, "tracked_frames": w.tracked_frames,
                "timed_frames": len(w.frames), "evaluations_per_frame": float(np.mean(evals)) if evals else 0.0,
                "tracking_mpjpe_mm": w.mpjpe_mm}

    def workload_defaults(self, w: Workload) -> dict:
        return {"silhouette": w.silhouette, "poses": w.poses, "evaluations": 1.0, "resolution": "320x240"}

    def frames_for(self, w: Workload, params: dict) -> tuple[list, int]:
        """The recorded frames with ``poses`` and ``evaluations`` applied, and the dictionary size."""
        n = int(params["poses"])
        e = float(params["evaluations"])
        if n < 1:
            raise CellsimError(f"poses = {n}: must be at least 1")
        if e <= 0:
            raise CellsimError(f"evaluations = {e}: must be a positive multiple")
        if n == w.poses and e == 1.0:
            return w.frames, n
        out = []
        for f in w.frames:
            cands = []
            for c in f.candidates:
                c = (c.astype(np.int64) * n // w.poses) if n != w.poses else c.astype(np.int64)
                k = int(round(len(c) * e))
                if len(c) and k:
                    reps = -(-k // len(c))   # further copies at shifted indices, so the gathers spread
                    c = np.concatenate([(c + j * 7919) % n for j in range(reps)])[:k]
                else:
                    c = c[:0]
                cands.append(c.astype(np.int32))
            out.append(RecordedFrame(cands, [min(n, int(round(m * e * n / w.poses))) for m in f.region_members],
                                     int(round(f.leaf_samples * e)), f.particles))
        return out, n

    def evaluate(self, w: Workload, m: Machine, params: dict) -> list[dict]:
        frames, n = self.frames_for(w, params)
        width, height = _resolution(params["resolution"])
        S = int(params["silhouette"])
        if S <= 0 or (S * S) % 8:
            raise CellsimError(f"silhouette = {S}: S x S must be a positive multiple of 8 pixels (bit planes)")
        return time_frames(m, frames, S, n, width, height)

    def roofline_graphs(self, w: Workload, m: Machine) -> list:
        """One graph per SPE kernel of the recorded middle frame at the base configuration, for a roofline:
        background subtraction, the priors and level 1's likelihoods on their own."""
        from cellsim.machine import graph_machine
        from .timing import bgsub_graph, level_graph, prior_graph
        gm = graph_machine(m)
        f = w.frames[len(w.frames) // 2]
        c = np.asarray(f.candidates[0])
        return [("bgsub", bgsub_graph(gm)[0]),
                ("priors", prior_graph(gm, w.poses, max(1, f.particles))[0]),
                ("level1 likelihoods", level_graph(gm, "level1", c, w.silhouette, w.poses, 0, select=False))]


def make_app(name: str = "mocap") -> MocapStudy:
    return MocapStudy()
