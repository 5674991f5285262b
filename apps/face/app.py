"""``cellsim run face``: face tracking with virtual make-up and hairstyle simulation on the runtime.

With no input it runs the built-in clip (``clip.py``: a textured face model with known head motion and
expressions over a real photograph), whose ground truth scores the tracking; the chin-contour points the
paper gives its model selection as input come from the clip's first frame. A user video (``--video``)
works too: its frames are cropped to a multiple of 32 pixels a side (the renderer's tiles), and chin
points may be given (``--chin FILE.json``, ``[[x, y], ...]`` on the first frame); without them the
neutral model is used.

Per frame: track (SPE matcher), pose and expression (PPE), make-up (SPE rasteriser), hair (SPE blend and
composite), each run for real on PoCL and the same work timed on the Cell and the Opteron PC models.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, graph_machine, load_machine

from . import hair as hairmod
from .clip import CLIP_FRAMES, FPS, Anchors, builtin_clip
from .makeup import STYLES as MAKEUP_STYLES, apply_makeup, makeup_layers
from .match import POS
from .model import chin_contour, load_model
from .render import Camera, angles, project, rotation_error_deg, to_camera
from .timing import aggregate, frame_phases
from .track import EXPR, Tracker

BUDGET_MS = 1000 / 30
CAMERA_NOISE = 4.0          # grey levels, the gesture demo's simulated camera
CAMERA_SEED = 3


def _read_chin(path: str) -> np.ndarray:
    try:
        pts = np.asarray(json.loads(Path(path).read_text()), float)
    except (OSError, ValueError) as e:
        raise CellsimError(f"{path}: chin points must be a JSON list of [x, y] pairs: {e}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise CellsimError(f"{path}: chin points must be at least three [x, y] pairs, got shape {pts.shape}")
    return pts


def _user_clip(video: str, frames: int | None):
    from cellsim.apps.mocap.video import read_video
    clip = np.asarray(read_video(video, frames))
    if not len(clip):
        raise CellsimError(f"{video}: no frames could be decoded")
    h, w = clip.shape[1:3]
    H, W = h // 32 * 32, w // 32 * 32
    if H < 96 or W < 96:
        raise CellsimError(f"{video}: frames {w}x{h} are too small (need at least 96x96)")
    y0, x0 = (h - H) // 2, (w - W) // 2
    return np.ascontiguousarray(clip[:, y0:y0 + H, x0:x0 + W]), Camera(W, H, 800.0 * W / 640)


def run(machine: Machine, *, video: str | None = None, makeup: str | None = "glam", hair: str | None = "bob",
        video_out: str | None = None, frames: int | None = None, chin: str | None = None,
        trace: str | None = None, camera_sim: bool = False, progress: bool = True) -> dict:
    from tqdm import tqdm

    from cellsim.report import make_report
    from cellsim.runtime import get_device
    from cellsim.sim.analysis import time_phases
    if machine.kind != "cell":
        raise CellsimError(f"face builds its task graphs for a cell machine; {machine.name!r} is {machine.kind}")
    if makeup is not None and makeup not in MAKEUP_STYLES:
        raise CellsimError(f"no make-up style {makeup!r}: one of {', '.join(MAKEUP_STYLES)} (or none)")
    if hair is not None:
        hairmod.check_style(hair)
    truth = anchors = None
    if video:
        clip, cam = _user_clip(video, frames)
        chin_pts = _read_chin(chin) if chin else None
        source = video
    else:
        clip, truth, cam = builtin_clip(n=frames or CLIP_FRAMES, progress=progress)
        if camera_sim:                      # a camera's sensor noise over the rendered clip
            rng = np.random.default_rng(CAMERA_SEED)
            clip = np.clip(clip + rng.normal(0, CAMERA_NOISE, clip.shape), 0, 255).astype(np.uint8)
        tm = load_model(truth.model)
        P0 = project(to_camera(tm.vertices, truth.R[0], truth.t[0]), cam)
        mouth0 = project(to_camera(tm.landmarks["mouth"][None], truth.R[0], truth.t[0]), cam)[0]
        chin_pts = chin_contour(P0, mouth0, tm) if chin is None else _read_chin(chin)
        source = "built-in clip" + (f" + camera noise sigma {CAMERA_NOISE}" if camera_sim else "")
    dev = get_device()
    tex = makeup_layers(makeup) if makeup else None
    db = hairmod.database(hair, progress=progress) if hair else None
    pc = load_machine("opteron280x2")
    pc_graph = graph_machine(pc)
    t0 = time.perf_counter()
    tracker = Tracker(machine, clip[0], cam, chin_pts, device=dev)
    init_ms = (time.perf_counter() - t0) * 1e3
    st = tracker.st
    if truth is not None:
        anchors = Anchors(truth, cam)
        anchors.add(0, st.ids, st.pos)
    out_frames, host_ms, sims = [], [], {machine.name: [], pc.name: []}
    traced: dict = {}                      # the middle frame's phases per machine, for --trace
    errs, pose_err, expr_err, points, reseeded, lost = [], [], [], [], [], []
    triangles = st.model.triangles
    stopped = None
    for k in tqdm(range(len(clip)), desc="face", unit="frame", disable=not progress):
        try:
            f = clip[k]
            t1 = time.perf_counter()
            if k == 0:
                R, t, e = st.R, st.t, st.expr
                res = None
            else:
                res = tracker.step(f)
                R, t, e = res.R, res.t, res.expr
            V = st.model.shape(dict(zip(EXPR, e)))
            P = to_camera(V, R, t)
            out = f
            built = {"track": res.graph} if res is not None else {}
            if tex is not None:
                out, built["makeup"] = apply_makeup(machine, out, P, st.model, cam, tex, dev)
            rgba = np.concatenate([out, np.full(out.shape[:2] + (1,), 255, np.uint8)], axis=2)
            views = w = A = None
            if db is not None:
                rgba, built["hair blend"], built["hair composite"], _ = hairmod.apply_hair(machine, rgba, db, R, t,
                                                                                           cam, dev)
                yaw, pitch, _ = angles(R)
                views, w = hairmod.nearest_views(yaw, pitch)
                A = hairmod.placement(R, t, cam)
            host_ms.append((time.perf_counter() - t1) * 1e3)
            if video_out:
                out_frames.append(np.ascontiguousarray(rgba[..., :3]))
            if res is not None:
                points.append(len(res.idx))
                reseeded.append(res.reseeded)
                lost.append(int((~res.ok).sum()))
                gray = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
                for mach, gm in ((machine, machine), (pc, pc_graph)):
                    ph = frame_phases(gm, width=cam.width, height=cam.height, gray=gray, templates=res.templates,
                                      corners=res.corners, reseeded=res.reseeded, pose_points=res.pose_points,
                                      P=P, model=st.model, cam=cam,
                                      tex=tex, hair_db=db, views=views, weights=w, hair_A=A,
                                      built=built if mach is machine else None)
                    sims[mach.name].append(time_phases(ph, mach))
                    if k == len(clip) // 2:
                        traced[mach.name] = (mach, ph)
                if anchors is not None:
                    g, have = anchors.where(k, res.ids)
                    errs.append(np.linalg.norm(res.tracked[have] - g, axis=1))
                    anchors.add(k, res.seeded_ids, res.seeded_pos)
            if truth is not None:
                pose_err.append(rotation_error_deg(R, truth.R[k]))
                expr_err.append(np.abs(np.asarray(e) - truth.expr[k]))
        except CellsimError as e:      # keep what is done: report and video up to here
            if k == 0:
                raise
            stopped = {"frame": k, "error": str(e)}
            break

    simulated = {}
    for mname, per in sims.items():
        if not per:
            continue
        agg = aggregate(per)
        ph = agg["phases"]
        bound = max(ph, key=lambda n: ph[n]["ms"])
        simulated[mname] = {
            "ms_per_frame": agg["ms_per_frame"], "fps": 1e3 / agg["ms_per_frame"],
            "meets_30fps": agg["ms_per_frame"] <= BUDGET_MS,
            "bound_by": ph[bound]["bound_by"], "longest_phase": bound, "phases": ph,
            "utilisation": {"workers_compute": float(np.mean([p["compute"] for p in ph.values()]))},
            "bytes_moved": float(sum(p["bytes_moved"] for p in ph.values())),
            "bandwidth_gbps": float(sum(p["bytes_moved"] for p in ph.values()) / agg["ms_per_frame"] / 1e6),
        }
    done = stopped["frame"] if stopped else len(clip)
    q: dict = {"points": float(np.mean(points)) if points else 0.0,
               "model": st.model.name, "selection_scores": tracker.selection,
               "reseeded_per_frame": float(np.mean(reseeded)) if reseeded else 0.0,
               "lost_per_frame": float(np.mean(lost)) if lost else 0.0}
    if stopped:
        q["stopped"] = stopped
    if truth is not None:
        allerr = np.concatenate(errs) if errs else np.zeros(0)
        ee = np.array(expr_err)
        q.update({
            "tracking_error_px": float(np.median(allerr)) if len(allerr) else None,
            "tracking_error_p90_px": float(np.percentile(allerr, 90)) if len(allerr) else None,
            "pose_error_deg": float(np.median(pose_err)), "pose_error_max_deg": float(np.max(pose_err)),
            "expression_error": {n: float(ee[:, i].mean()) for i, n in enumerate(EXPR)} if len(ee) else {},
            "true_model": truth.model, "model_correct": st.model.name == truth.model,
            "locate_error_px": _locate_error(tracker, truth, cam),
        })
    if video_out:
        from cellsim.apps.mocap.video import write_video
        write_video(video_out, out_frames, FPS)
    if trace and traced:
        write_frame_trace(trace, list(traced.values()))
    hs = hairmod.HS
    return make_report(
        "face",
        config={"machine": machine.effective(), "compared": [pc.name], "source": source, "makeup": makeup,
                "hair": hair, "frame": [cam.width, cam.height], "focal_px": cam.focal, "budget_ms": BUDGET_MS},
        workload={"frames": done, "points": float(np.mean(points)) if points else 0.0,
                  "positions_per_point": POS * POS, "template": [8, 8], "window": [20, 20],
                  "triangles": triangles, "models": 11,
                  "hair_images": len(hairmod.STYLES) * len(hairmod.YAWS) * len(hairmod.PITCHES) if db is not None else 0,
                  "hair_views_per_style": len(hairmod.YAWS) * len(hairmod.PITCHES) if db is not None else 0,
                  "hair_image": [hs, hs], "hair_views_blended": 4},
        host={"device": dev.description, "ms_per_frame": float(np.mean(host_ms)), "init_ms": init_ms},
        simulated=simulated, quality=q)


def write_frame_trace(path: str, runs: list) -> None:
    """One frame's phases, one after another, per machine (a process each), as a Perfetto trace: every
    phase simulated with tracing, its events shifted to where the phase starts, plus a ``phases`` track."""
    from cellsim.report import atomic_write
    from cellsim.sim import simulate
    from cellsim.trace import dump_trace, trace_events
    events: list[dict] = []
    for pid, (m, phases) in enumerate(runs, start=1):
        t0, seen = 0.0, set()
        events.append({"ph": "M", "pid": pid, "tid": 99, "name": "thread_name", "args": {"name": "phases"}})
        for name, g in phases:
            res = simulate(g, m, trace=True)
            for e in trace_events(res, pid):
                if e["ph"] == "M":
                    key = (e.get("tid"), e["name"], json.dumps(e.get("args"), sort_keys=True))
                    if key in seen:
                        continue
                    seen.add(key)
                elif "ts" in e:
                    e = {**e, "ts": e["ts"] + t0}
                events.append(e)
            dur = res.makespan_ns / 1e3
            events.append({"ph": "X", "pid": pid, "tid": 99, "name": name, "ts": t0, "dur": dur})
            t0 += dur
    atomic_write(path, dump_trace(events))


def _locate_error(tracker: Tracker, truth, cam: Camera) -> dict:
    tm = load_model(truth.model)
    X = np.array([tm.landmarks["eye_r"], tm.landmarks["eye_l"], tm.landmarks["mouth"], tm.landmarks["nostrils"]])
    g = project(to_camera(X, truth.R[0], truth.t[0]), cam)
    loc = tracker.loc
    return {"eyes": float(np.linalg.norm(loc.eyes - g[:2], axis=1).mean()),
            "mouth": float(np.linalg.norm(loc.mouth - g[2])), "nose": float(np.linalg.norm(loc.nose - g[3]))}
