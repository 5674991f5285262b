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
from cellsim.report import host_times, model_times
from cellsim.sim.analysis import weighted_utilisation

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


BONES = [("Hips", "LeftUpLeg"), ("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot"), ("Hips", "RightUpLeg"),
         ("RightUpLeg", "RightLeg"), ("RightLeg", "RightFoot"), ("Hips", "Spine1"), ("Spine1", "Neck1"),
         ("Neck1", "Head"), ("Neck1", "LeftArm"), ("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
         ("Neck1", "RightArm"), ("RightArm", "RightForeArm"), ("RightForeArm", "RightHand")]


def dictionary_floor(vectors: np.ndarray, true_vectors: np.ndarray) -> np.ndarray:
    """Each frame's MPJPE (mm) of the pose sample nearest the truth: what no tracker on this pose space can
    beat."""
    out = np.full(len(true_vectors), np.nan)
    for k, t in enumerate(true_vectors):
        if np.isfinite(t).all():
            out[k] = np.linalg.norm(vectors - t[None], axis=2).mean(axis=1).min() * 1000
    return out


def estimate_pixels(run, k: int) -> np.ndarray:
    """The frame's estimated joints in frame pixels: the estimate's root placed where its template says
    relative to the observed silhouette's centroid, the joints projected at the camera's working distance."""
    fr = run.results[k]
    cam, S = run.clip.camera, run.dictionary.S
    cx, cy = run.centroids[k]
    root = np.array([cx, cy]) + (run.dictionary.root_px[fr.best] - S / 2) / run.scale
    v = run.space.vectors[fr.best].astype(np.float64)
    z = cam.distance - v[:, 2]
    return np.stack([root[0] + cam.focal * v[:, 0] / z, root[1] - cam.focal * v[:, 1] / z], axis=1)


def _skeleton(img, pts, colour, width):
    for a, b in BONES:
        pa, pb = pts[MAIN_JOINTS.index(a)], pts[MAIN_JOINTS.index(b)]
        if np.isfinite(pa).all() and np.isfinite(pb).all():
            cv2.line(img, tuple(int(round(c)) for c in pa), tuple(int(round(c)) for c in pb), colour, width,
                     cv2.LINE_AA)


def annotated_frame(run, k: int, floor_mm: float) -> np.ndarray:
    """The input (shown at least 480 rows tall) with the estimated (green; its left limbs dotted cyan) and
    true (red) skeletons | the observed silhouette with the estimate's template outlined; frame number,
    error and the dictionary's floor."""
    from .video import project
    frame = run.clip.frames[k]
    u = max(1, 480 // frame.shape[0])
    frame = cv2.resize(frame, None, fx=u, fy=u, interpolation=cv2.INTER_LINEAR) if u > 1 else frame.copy()
    h, w = frame.shape[:2]
    true = run.clip.true_vectors[k]
    if np.isfinite(true).all():
        _skeleton(frame, u * project(run.clip.camera, true + run.clip.true_root[k]), (230, 40, 40), 2)
    est = u * estimate_pixels(run, k)
    _skeleton(frame, est, (40, 220, 40), 3)
    for j in ("LeftForeArm", "LeftHand", "LeftLeg", "LeftFoot"):
        p = est[MAIN_JOINTS.index(j)]
        cv2.circle(frame, (int(p[0]), int(p[1])), 4, (0, 220, 220), -1, cv2.LINE_AA)
    S = run.dictionary.S
    fr = run.results[k]
    sil = cv2.resize(run.masks[k], (h, h), interpolation=cv2.INTER_NEAREST)
    panel = np.repeat((sil // 2)[..., None], 3, axis=2)
    tm = np.unpackbits(run.dictionary.packed[fr.best, 0].view(np.uint8))[: S * S].reshape(S, S)
    edge = cv2.morphologyEx(cv2.resize(tm * 255, (h, h), interpolation=cv2.INTER_NEAREST), cv2.MORPH_GRADIENT,
                            np.ones((3, 3), np.uint8))
    panel[edge > 0] = (40, 220, 40)
    out = np.concatenate([frame, panel], axis=1)
    err = run.errors_mm[k]
    txt = [f"frame {k + 1}/{len(run.results)}"]
    if np.isfinite(err):
        flip = flipped(run.space.vectors[fr.best], true)
        txt.append(f"error {err:.0f} mm (floor {floor_mm:.0f} mm)" + ("  FLIPPED" if flip else ""))
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, t in enumerate(txt):
        cv2.putText(out, t, (8, 24 * (i + 1)), font, 0.7, (255, 255, 0), 2, cv2.LINE_AA)
    cv2.putText(out, "estimate (green, left limbs dotted), truth (red)", (8, h - 10), font, 0.5, (255, 255, 0), 1,
                cv2.LINE_AA)
    cv2.putText(out, "observed silhouette", (w + 8, 24), font, 0.6, (255, 255, 0), 1, cv2.LINE_AA)
    cv2.putText(out, "estimate's template outlined", (w + 8, 46), font, 0.5, (40, 220, 40), 1, cv2.LINE_AA)
    return out


def plot_errors(path: str, runs: list) -> None:
    """Per-frame error and the dictionary's floor, one panel per clip: ``runs`` is ``[(label, errors_mm,
    floor_mm, flips)]``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(runs), 1, figsize=(8, 2.6 * len(runs)), squeeze=False)
    for ax, (label, err, floor, flips) in zip(axes[:, 0], runs):
        t = np.arange(1, len(err) + 1)
        ax.plot(t, err, label=f"tracker (MPJPE {np.nanmean(err):.0f} mm)", color="tab:green")
        ax.plot(t, floor, label=f"dictionary floor ({np.nanmean(floor):.0f} mm)", color="tab:gray", ls="--")
        fl = np.nonzero(flips)[0]
        if len(fl):
            ax.scatter(t[fl], err[fl], color="tab:red", s=12, zorder=3, label=f"front/back flipped ({len(fl)})")
        ax.axhline(100, color="tab:red", lw=0.6, ls=":")
        ax.set_title(label, fontsize=10)
        ax.set_ylabel("error (mm)")
        ax.set_ylim(0, max(150, float(np.nanmax(err)) * 1.1))
        ax.legend(fontsize=8, loc="upper left")
    axes[-1, 0].set_xlabel("frame (15 fps)")
    fig.tight_layout()
    from cellsim.outputs import save_figure
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _resolution(resolution: str) -> tuple[int, int]:
    from .video import check_resolution
    try:
        w, h = (int(v) for v in resolution.lower().split("x"))
    except ValueError:
        raise CellsimError(f"--resolution {resolution!r}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    check_resolution(w, h)
    return w, h


def summarise_timings(per: list, paper_ms: float) -> dict:
    """One machine's per-frame phase timings (``time_frames``) as the report's entry."""
    names = list(dict.fromkeys(n for p in per for n in p["phases"]))
    phases = {n: {"ms": float(np.mean([p["phases"][n]["ms"] for p in per if n in p["phases"]])),
                  "bound_by": Counter(p["phases"][n]["bound_by"] for p in per if n in p["phases"]).most_common(1)[0][0],
                  "compute": float(np.mean([p["phases"][n]["compute"] for p in per if n in p["phases"]]))}
              for n in names}
    ms = float(np.mean([p["ms"] for p in per]))
    top = max(phases, key=lambda n: phases[n]["ms"])
    bytes_moved = float(np.mean([sum(v["bytes_moved"] for v in p["phases"].values()) for p in per]))
    return {"ms_per_frame": ms, "bound_by": phases[top]["bound_by"], "bound_phase": top, "phases": phases,
            "bytes_moved": bytes_moved, "bandwidth_gbps": bytes_moved / (ms * 1e6) if ms else 0.0,
            "utilisation": weighted_utilisation([(v["ms"], v["utilisation"]) for p in per
                                                 for v in p["phases"].values()]),
            "paper_ms_per_frame": paper_ms}


def quality(r, floor: np.ndarray) -> dict:
    """Errors against ground truth, front/back flips and the dictionary's floor."""
    flips = [flipped(r.space.vectors[fr.best], r.clip.true_vectors[k]) for k, fr in enumerate(r.results)]
    n = len(r.results)
    mp, fl = _num(np.mean(r.errors_mm)), _num(np.mean(floor))
    return {"mpjpe_mm": mp, "median_error_mm": _num(np.median(r.errors_mm)), "frames": n,
            "per_frame_error_mm": [_num(round(float(e), 1)) for e in r.errors_mm],
            "dictionary_floor_mm": fl, "per_frame_floor_mm": [_num(round(float(e), 1)) for e in floor],
            "error_over_floor": (mp / fl) if mp is not None and fl else None,
            "front_back_flips": int(sum(flips)) if mp is not None else None,
            "flipped_frames": [k for k, f in enumerate(flips) if f] if mp is not None else [],
            "frames_over_200mm": np.nonzero(r.errors_mm > 200)[0].tolist(),
            "occluded_joints_per_frame": float(np.mean([len(fr.occluded) for fr in r.results]))}


def run(machine: Machine, *, bvh: str = "63_07", frames: int | None = None, body: str | None = None,
        height: float | None = None, chest: float | None = None, resolution: str = "320x240",
        poses: int = PAPER_POSES, silhouette: int = 48, thresholds=PAPER_THRESHOLDS,
        video: str | None = None, trace: str | None = None, plot: str | None = None, progress: bool = True,
        input_video: str | None = None, background: str | None = None, scheduler: str | None = None,
        start: str = "clip", params=None, compare: list | None = None) -> dict:
    """Track ``bvh``'s rendered clip (or the user's ``input_video``) and time every frame on ``machine`` and
    on each of ``compare`` (default: the Opteron PC). Inputs are read and checked before any building."""
    from cellsim.report import make_report
    if machine.kind != "cell":
        raise CellsimError(f"mocap builds its task graphs for a cell machine; {machine.name!r} is {machine.kind}")
    w, h = _resolution(resolution)
    if body is None:
        body = closest_size(height, chest) if height and chest else "M170-92"
    elif body not in {s[0] for s in SIZES}:
        raise CellsimError(f"--body {body!r}: models are {[s[0] for s in SIZES]}")
    clip_path = bvh_path(bvh)
    from .bvh import read_bvh
    read_bvh(clip_path)          # a malformed clip fails now, not after minutes of building
    cfg = Config(clip=str(clip_path), body=body, poses=poses, silhouette=silhouette, thresholds=tuple(thresholds),
                 frames=frames, resolution=(w, h), start=start)
    if params is not None:
        cfg.params = params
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
    compare = [load_machine("opteron280x2")] if compare is None else list(compare)
    sim, model_ms = {}, {}
    for m in (machine, *compare):
        t_m = time.perf_counter()
        per = time_frames(m, r.results, silhouette, len(r.space), w, h)
        model_ms[m.name] = [(time.perf_counter() - t_m) * 1e3 / max(1, len(r.results))]
        sim[m.name] = summarise_timings(per, 86.0 if m.kind == "cell" else 128.0)
    floor = dictionary_floor(r.space.vectors, r.clip.true_vectors)
    evals = np.array([fr.evaluations for fr in r.results], float)
    n_frames = len(r.results)
    rep = make_report(
        "mocap",
        machines=[machine, *compare],
        config={"machine": machine.effective(), "compared": [c.name for c in compare], "clip": clip_path.stem, "body": body,
                "thresholds": list(cfg.thresholds), "filter": vars(cfg.params), "fps": FPS, "start": start,
                "facing_deg": r.clip.facing_deg, "camera": vars(r.clip.camera)},
        workload={"poses": len(r.space), "tree_nodes": r.tree.counts, "silhouette": [silhouette, silhouette],
                  "evaluations_per_frame": float(evals.sum(axis=1).mean()),
                  "evaluations_per_level": evals.mean(axis=0).tolist(),
                  "nodes_kept_per_level": np.mean([fr.posterior_nodes for fr in r.results], axis=0).tolist(),
                  "leaf_samples_per_frame": float(np.mean([fr.leaf_samples for fr in r.results])),
                  "priors_per_frame": float(np.mean([fr.prior_pairs for fr in r.results])),
                  "particles_per_frame": float(np.mean([fr.particles for fr in r.results])),
                  "frame": [w, h], "frames": n_frames, "held_out": clip_path.name,
                  "dictionary_files": [Path(f).name for f in r.space.files]},
        host={"device": "numpy + PoCL (render, dictionary, input video, background subtraction)",
              **host_times([1e3 * t for t in r.seconds.get("tracking_per_frame", [])]
                         or [r.seconds["tracking"] * 1e3 / max(1, n_frames)]),
              "build_seconds": {k: round(v, 2) for k, v in r.seconds.items() if not isinstance(v, list)},
              **model_times(model_ms)},
        simulated=sim, quality=quality(r, floor))
    if plot and rep["quality"]["mpjpe_mm"] is not None:
        plot_errors(plot, [(f"{clip_path.stem} on {body}", r.errors_mm, floor,
                            [k in rep["quality"]["flipped_frames"] for k in range(n_frames)])])
    if video:
        from .video import write_video
        write_video(video, (annotated_frame(r, k, floor[k]) for k in range(n_frames)), FPS)
    if trace:
        from cellsim.machine import graph_machine
        from cellsim.trace import write_phases_trace
        k = len(r.results) // 2
        mid = r.results[k]
        runs = [(m, frame_phases(graph_machine(m), mid, silhouette, len(r.space), w, h)) for m in (machine, *compare)]
        write_phases_trace(trace, runs, app="mocap", extra={"frame": k}, covers=(
            f"frame {k} of {n_frames} (the middle one): every phase of the frame (background subtraction, "
            f"features, priors, each tree level, the leaves), one after another, on "
            f"{', '.join(m.name for m, _ in runs)}"))
    rep["host"]["seconds_total"] = time.perf_counter() - t0
    return rep
