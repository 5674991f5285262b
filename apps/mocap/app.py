"""``cellsim run mocap``: track a held-out clip end to end, time every frame on the machine models, and
write the report, the trace and the side-by-side video."""
from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, load_machine

from .assets import bvh_path
from .body import SIZES, closest_size
from .pipeline import FPS, Config, track
from .poses import MAIN_JOINTS, PAPER_POSES
from .timing import frame_phases, time_frames

# Chosen, before looking at any tracking result, so that the paper-scale tree's node counts land near the
# paper's 7,828 / 26,805 / 44,108 (see docs/MOCAP.md for the runs that set them).
PAPER_THRESHOLDS = (0.165, 0.058, 0.013)


def _num(x):
    """A float, or None where there is no ground truth (a user's video)."""
    return None if not np.isfinite(x) else float(x)


def flipped(est: np.ndarray, true: np.ndarray) -> bool:
    """Front/back confusion: the estimated hips' left-right axis points against the true one."""
    li, ri = MAIN_JOINTS.index("LeftUpLeg"), MAIN_JOINTS.index("RightUpLeg")
    a = (est[li] - est[ri])[[0, 2]]
    b = (true[li] - true[ri])[[0, 2]]
    return float(a @ b) < 0


def side_by_side(frame, mask, template_mask, S) -> np.ndarray:
    h, w = frame.shape[:2]
    sil = cv2.resize((mask.astype(np.uint8) * 255), (h, h), interpolation=cv2.INTER_NEAREST)
    est = cv2.resize(template_mask, (h, h), interpolation=cv2.INTER_NEAREST)
    panel = np.concatenate([np.repeat(sil[..., None], 3, 2),
                            np.stack([est // 3, est, est // 3], axis=2)], axis=1)
    out = np.concatenate([frame, panel], axis=1)
    for text, x in (("input", 4), ("silhouette (observed)", w + 4), ("estimated pose", w + h + 4)):
        cv2.putText(out, text, (x, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
    return out


def run(machine: Machine, *, bvh: str = "63_07", frames: int | None = None, body: str | None = None,
        height: float | None = None, chest: float | None = None, resolution: str = "320x240",
        poses: int = PAPER_POSES, silhouette: int = 48, thresholds=PAPER_THRESHOLDS,
        video: str | None = None, trace: str | None = None, progress: bool = True,
        input_video: str | None = None, background: str | None = None, scheduler: str | None = None) -> dict:
    from cellsim.report import make_report
    if machine.kind != "cell":
        raise CellsimError(f"mocap builds its task graphs for a cell machine; {machine.name!r} is {machine.kind}")
    try:
        w, h = (int(v) for v in resolution.lower().split("x"))
    except ValueError:
        raise CellsimError(f"--resolution {resolution!r}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    if (w, h) != (320, 240):
        raise CellsimError("--resolution: the scene camera is calibrated for 320x240 frames (twice the "
                           "template scale); other sizes are not supported yet")
    if body is None:
        body = closest_size(height, chest) if height and chest else "M170-92"
    elif body not in {s[0] for s in SIZES}:
        raise CellsimError(f"--body {body!r}: models are {[s[0] for s in SIZES]}")
    clip_path = bvh_path(bvh)
    cfg = Config(clip=str(clip_path), body=body, poses=poses, silhouette=silhouette, thresholds=tuple(thresholds),
                 frames=frames)
    user = None
    if input_video:
        from .video import read_video
        if not background:
            raise CellsimError("--input needs --background IMAGE (a frame of the empty scene)")
        bg = cv2.imread(background)
        if bg is None:
            raise CellsimError(f"{background}: not an image OpenCV can read")
        frames = read_video(input_video, frames)
        bg = cv2.cvtColor(bg, cv2.COLOR_BGR2RGB)
        if bg.shape[:2] != frames.shape[1:3] or frames.shape[1:3] != (h, w):
            raise CellsimError(f"{input_video}: frames {frames.shape[2]}x{frames.shape[1]} and background "
                               f"{bg.shape[1]}x{bg.shape[0]} must both be {w}x{h}")
        user = (frames, bg)
    t0 = time.perf_counter()
    client = None
    if scheduler:
        from cellsim.sweep import connect
        client = connect(scheduler)
    try:
        r = track(machine, cfg, progress=progress, user_video=user, client=client)
    finally:
        if client is not None:
            client.close()
    pc = load_machine("opteron280x2")
    timings = {m.name: time_frames(m, r.results, silhouette, len(r.space)) for m in (machine, pc)}
    sim = {}
    for mname in (machine.name, pc.name):
        per = timings[mname]
        names = list(per[0]["phases"])
        phases = {n: {"ms": float(np.mean([p["phases"][n]["ms"] for p in per if n in p["phases"]])),
                      "bound_by": Counter(p["phases"][n]["bound_by"] for p in per if n in p["phases"]).most_common(1)[0][0]}
                  for n in names}
        ms = float(np.mean([p["ms"] for p in per]))
        top = max(phases, key=lambda n: phases[n]["ms"])
        bytes_moved = float(np.mean([sum(v["bytes_moved"] for v in p["phases"].values()) for p in per]))
        sim[mname] = {"ms_per_frame": ms, "bound_by": phases[top]["bound_by"], "bound_phase": top,
                      "phases": phases, "bytes_moved": bytes_moved,
                      "bandwidth_gbps": bytes_moved / (ms * 1e6) if ms else 0.0,
                      "utilisation": {n: float(np.mean([p["phases"][n]["compute"] for p in per if n in p["phases"]]))
                                      for n in names},
                      "paper_ms_per_frame": 86.0 if mname == "cell-be" else 128.0}
    flips = [flipped(r.space.vectors[fr.best], r.clip.true_vectors[k]) for k, fr in enumerate(r.results)]
    bad = np.nonzero(r.errors_mm > 200)[0]
    evals = [sum(fr.evaluations) for fr in r.results]
    n_frames = len(r.results)
    rep = make_report(
        "mocap",
        config={"machine": machine.effective(), "compared": [pc.name], "clip": clip_path.stem, "body": body,
                "thresholds": list(cfg.thresholds), "filter": vars(cfg.params), "fps": FPS},
        workload={"poses": len(r.space), "tree_nodes": r.tree.counts, "silhouette": [silhouette, silhouette],
                  "evaluations_per_frame": float(np.mean(evals)),
                  "evaluations_per_level": np.mean([fr.evaluations for fr in r.results], axis=0).tolist(),
                  "frame": [w, h], "frames": n_frames, "held_out": clip_path.name,
                  "dictionary_files": [Path(f).name for f in r.space.files]},
        host={"device": "numpy + PoCL (render, dictionary, input video)",
              "ms_per_frame": r.seconds["tracking"] * 1e3 / max(1, n_frames),
              "build_seconds": {k: round(v, 2) for k, v in r.seconds.items()}},
        simulated=sim,
        quality={"mpjpe_mm": _num(r.errors_mm.mean()), "median_error_mm": _num(np.median(r.errors_mm)),
                 "frames": n_frames, "per_frame_error_mm": [_num(round(float(e), 1)) for e in r.errors_mm],
                 "front_back_flips": int(sum(flips)), "frames_over_200mm": bad.tolist(),
                 "occluded_joints_per_frame": float(np.mean([len(fr.occluded) for fr in r.results]))})
    if video:
        frames_out = []
        for k, fr in enumerate(r.results):
            tm = np.unpackbits(r.dictionary.packed[fr.best, 0].view(np.uint8))[: silhouette ** 2]
            frames_out.append(side_by_side(r.clip.frames[k], r.masks[k] > 0,
                                           (tm.reshape(silhouette, silhouette) * 255).astype(np.uint8), silhouette))
        from .video import write_video
        write_video(video, frames_out, FPS)
    if trace:
        from cellsim.sim import simulate
        from cellsim.trace import write_trace
        mid = r.results[len(r.results) // 2]
        phases = dict(frame_phases(machine, mid, mid.candidates, silhouette, len(r.space)))
        g = phases.get("level1 likelihood", phases["bgsub"])     # the bandwidth-hungry phase
        write_trace(trace, [simulate(g, machine, trace=True), simulate(g, pc, trace=True)])
    rep["host"]["seconds_total"] = time.perf_counter() - t0
    return rep
