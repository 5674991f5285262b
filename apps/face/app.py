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
import os
import time
from pathlib import Path

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, graph_machine, load_machine
from cellsim.report import host_times, model_times
from cellsim.sim.analysis import weighted_utilisation

from . import hair as hairmod, stages
from .clip import CLIP_FRAMES, CLIPS, FPS, Anchors, builtin_clip, first_chin
from .makeup import STYLES as MAKEUP_STYLES, fit_lips, makeup_layers
from .match import POS
from .model import load_model
from .render import Camera, project, rotation_error_deg, to_camera
from .stages import Frame, FrameError, renderer
from .timing import aggregate, frame_phases
from .track import EXPR, Tracker

BUDGET_MS = 1000 / 30
KERNEL_VARIANTS = {
    "host": "the SPE kernels built with CELLSIM_HOST (kernels/match.cl reads its rows unaligned instead of "
            "shuffling quadwords): the same results as the SPU programs (tests/test_face.py); the machines "
            "time the SPU programs' counted instructions",
    "spu": "the SPE kernels as the SPU runs them, the programs the machines time"}
HOST_PROCS = {
    1: "one process: each frame tracked, then made up and restyled",
    2: "two processes: a frame's make-up and hair render in a second process while this one tracks the "
       "next frame (apps/face/stages.py)"}
FRAMES_IN_FLIGHT = {
    1: "one frame in flight: frame k is sent to the render once frame k - 1 is collected and timed on the "
       "models; ms_per_frame is the time from tracking frame k + 1 to collecting frame k (the models' "
       "timing, after it, is not counted)",
    2: "two frames in flight: frame k is sent to the render while frame k - 1 still renders, so neither "
       "stage's slow frames wait for the other's; the frames run in runs of CHUNK, each run tracked and "
       "rendered with nothing else in the loop and then timed on the models, so that the render never "
       "works on while the models' timing runs (which would make the loop's frames look faster); "
       "ms_per_frame is the time from tracking frame k + 2 to collecting frame k, the last two frames of "
       "a run (collected with nothing left to track) not counted"}
CHUNK = 30                  # frames a run (two in flight): a second of video held before it is timed
WARM_FRAMES = 3             # the first frames, whose times hold the render worker's first kernel builds
CAMERA_NOISE = 4.0          # grey levels, the gesture demo's simulated camera
CAMERA_SEED = 3


def read_chin(path: str) -> np.ndarray:
    """The user's chin-contour points, checked (the CLI reads them before any work)."""
    try:
        pts = np.asarray(json.loads(Path(path).read_text()), float)
    except (OSError, ValueError) as e:
        raise CellsimError(f"{path}: chin points must be a JSON list of [x, y] pairs: {e}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise CellsimError(f"{path}: chin points must be at least three [x, y] pairs, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise CellsimError(f"{path}: chin points must be finite numbers")
    return pts


def compose(frame: np.ndarray, result: np.ndarray, *, makeup: str | None, hair: str | None,
            points: np.ndarray | None = None, ok: np.ndarray | None = None, model: str | None = None) -> np.ndarray:
    """The demo video's frame: the camera's frame (left) beside the result (right), each labelled, the
    result with its make-up and hair styles. With ``points`` (``--show-points``), the tracked points are
    drawn on the camera's frame, green where kept and red where lost (``ok``), with the selected model's
    name. RGB uint8, twice the frame's width."""
    font, white, aa = cv2.FONT_HERSHEY_SIMPLEX, (255, 255, 255), cv2.LINE_AA
    left, right = frame.copy(), np.ascontiguousarray(result[..., :3]).copy()
    if points is not None:
        keep = np.ones(len(points), bool) if ok is None else np.asarray(ok, bool)
        for (x, y), k in zip(np.rint(points).astype(int), keep):
            cv2.circle(left, (int(x), int(y)), 1, (40, 230, 40) if k else (230, 40, 40), -1, aa)
    def label(img, lines):
        for i, t in enumerate(lines):
            y = 22 + 22 * i
            cv2.putText(img, t, (9, y + 1), font, 0.6, (0, 0, 0), 3, aa)      # a dark edge keeps it legible
            cv2.putText(img, t, (8, y), font, 0.6, white, 1, aa)
    label(left, ["camera"] + ([f"model: {model}", f"{len(points)} points"] if points is not None and model else []))
    label(right, [f"make-up: {makeup or 'none'}", f"hair: {hair or 'none'}"])
    out = np.concatenate([left, right], axis=1)
    out[:, frame.shape[1] - 1:frame.shape[1] + 1] = 0                        # the seam
    return out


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
        trace: str | None = None, camera_sim: bool = False, progress: bool = True,
        compare: list | None = None, kernel_variant: str = "host", show_points: bool = False,
        clip_name: str = "builtin", host_procs: int | None = None, frames_in_flight: int | None = None) -> dict:
    """Track, make up and restyle ``video`` (default: the built-in clip), timing every frame on ``machine``
    and on each of ``compare`` (default: the Opteron PC). ``kernel_variant``: the build of the SPE kernels
    the host runs ("host", the default, or "spu", the programs the machines time; the same results).
    The video (``video_out``) shows the camera's frame beside the result (``compose``); ``show_points``
    draws the tracked points and the selected model on the camera's side. ``clip_name``: which of the
    built-in clips (``clip.CLIPS``) runs when there is no ``video``. ``host_procs``: 2 overlaps the tracking
    of a frame with the render of the one before in a second process (``stages.py``), 1 runs them one after
    the other here; the same results (default: 2 where the host has two cores or more).
    ``frames_in_flight``: with two processes, how many frames the render stage may hold (1 or 2,
    ``FRAMES_IN_FLIGHT``; default 2); the same results."""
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
        chin_pts = read_chin(chin) if chin else None
        source = video
    else:
        clip, truth, cam = builtin_clip(n=frames or CLIP_FRAMES, progress=progress, clip=clip_name)
        if camera_sim:                      # a camera's sensor noise over the rendered clip
            rng = np.random.default_rng(CAMERA_SEED)
            clip = np.clip(clip + rng.normal(0, CAMERA_NOISE, clip.shape), 0, 255).astype(np.uint8)
        chin_pts = first_chin(truth, cam) if chin is None else read_chin(chin)
        spec = CLIPS[clip_name]
        source = (("built-in clip" if clip_name == "builtin" else f"{clip_name} clip") + f" ({spec['photo']} on "
                  f"the {spec['model']} model over {spec['background']})"
                  + (f" + camera noise sigma {CAMERA_NOISE}" if camera_sim else ""))
    dev = get_device()
    tex = makeup_layers(makeup) if makeup else None
    db = hairmod.database(hair, progress=progress) if hair else None
    compare = [load_machine("opteron280x2")] if compare is None else list(compare)
    timed = [(machine, machine)] + [(c, graph_machine(c)) for c in compare]   # (timed on, graphs built for)
    if host_procs is None:
        host_procs = 2 if (os.cpu_count() or 1) >= 2 else 1
    if host_procs not in HOST_PROCS:
        raise CellsimError(f"face: --host-procs must be 1 or 2, not {host_procs}")
    if frames_in_flight is None:
        frames_in_flight = 2 if host_procs == 2 else 1
    if frames_in_flight not in FRAMES_IN_FLIGHT:
        raise CellsimError(f"face: --frames-in-flight must be 1 or 2, not {frames_in_flight}")
    if frames_in_flight == 2 and host_procs == 1:
        raise CellsimError("face: two frames in flight need the render in a second process (--host-procs 2)")
    t0 = time.perf_counter()
    if kernel_variant not in KERNEL_VARIANTS:
        raise CellsimError(f"no kernel variant {kernel_variant!r}: one of {', '.join(KERNEL_VARIANTS)}")
    tracker = Tracker(machine, clip[0], cam, chin_pts, device=dev, variant=kernel_variant)
    init_ms = (time.perf_counter() - t0) * 1e3
    st = tracker.st
    if tex is not None:                     # the lipstick kept to the first frame's lips (set-up, once)
        tex = fit_lips(tex, clip[0], st.posed(), st.model, cam)
    if truth is not None:
        anchors = Anchors(truth, cam)
        anchors.add(0, st.ids, st.pos)
    host_ms, steady_ms, sims = [], [], {m.name: [] for m, _ in timed}
    model_ms = {m.name: [] for m, _ in timed}
    from cellsim.outputs import VideoWriter
    vw = VideoWriter(video_out, FPS) if video_out else None   # frames stream to the encoder
    traced: dict = {}                      # the middle frame's phases per machine, for --trace
    errs, pose_err, expr_err, points, reseeded, lost = [], [], [], [], [], []
    triangles = st.model.triangles
    stopped = None

    def finish(fr: Frame, built: dict) -> None:
        """Everything after frame k's host stages: the video, the timing on each machine, the scores."""
        k, res, r = fr.k, fr.res, fr.rendered
        f = clip[k]
        if not built and (tex is not None or db is not None):     # a worker's frame: its graphs built here
            built = stages.render_graphs(machine, fr.job, st.model, cam, tex, db)
        if vw is not None:
            vw.write(compose(f, r.rgba, makeup=makeup, hair=hair, points=fr.points if show_points else None,
                             ok=None if res is None else res.ok, model=st.model.name))
        if res is not None:
            points.append(len(res.idx))
            reseeded.append(res.reseeded)
            lost.append(int((~res.ok).sum()))
            gray = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
            for mach, gm in timed:
                t_m = time.perf_counter()
                ph = frame_phases(gm, width=cam.width, height=cam.height, gray=gray, templates=res.templates,
                                  corners=res.corners, reseeded=res.reseeded, pose_points=res.pose_points,
                                  visibility=res.visibility, scored=res.scored, gap=res.gap,
                                  seeding=res.seeding, P=r.P, model=st.model, cam=cam,
                                  tex=tex, hair_db=db, views=r.views, weights=r.weights, hair_A=r.A,
                                  built={"track": res.graph, **built} if mach is machine else None)
                sims[mach.name].append(time_phases(ph, mach))
                model_ms[mach.name].append((time.perf_counter() - t_m) * 1e3)
                if k == len(clip) // 2:
                    traced[mach.name] = (mach, ph)
            if anchors is not None:
                g, have = anchors.where(k, res.ids)
                errs.append(np.linalg.norm(res.tracked[have] - g, axis=1))
                anchors.add(k, res.seeded_ids, res.seeded_pos)
        if truth is not None:
            pose_err.append(rotation_error_deg(fr.job.R, truth.R[k]))
            expr_err.append(np.abs(fr.job.expr - truth.expr[k]))

    # The two host stages overlap (``stages.py``): frame k's make-up and hair render in the render stage
    # while this process tracks frame k + 1; the timing on the models and the video come after, alone.
    # With two in flight the frames run in runs of CHUNK: each run's frames are held (with the graphs they
    # ran) until the run is collected, then timed, so that the render does not work on while the models run.
    t_s = time.perf_counter()
    # the render worker sends no graphs back: each frame's are built again here from its set-up when it is
    # timed (``stages.render_graphs``), outside the frame loop
    stage = renderer(host_procs, machine, st.model, cam, tex, db, dev, kernel_variant, depth=frames_in_flight,
                     graphs=False)
    stage_ms = (time.perf_counter() - t_s) * 1e3
    run_len = len(clip) if frames_in_flight == 1 else CHUNK
    bar = tqdm(total=len(clip), desc="face", unit="frame", disable=not progress)

    def done(fr: Frame, built: dict) -> None:
        finish(fr, built)
        bar.update()
    try:
        for a in range(0, len(clip), run_len):
            held: list = []
            try:
                for fr in stages.frames(tracker, stage, clip, a, min(len(clip), a + run_len)):
                    if fr.seconds is not None:
                        host_ms.append(fr.seconds * 1e3)
                        if fr.k >= WARM_FRAMES:
                            steady_ms.append(fr.seconds * 1e3)
                    if frames_in_flight == 1:
                        done(fr, stage.graphs())
                    else:
                        held.append((fr, stage.graphs()))
            except FrameError:          # the run's frames before the one that failed are kept
                for fr, built in held:
                    done(fr, built)
                raise
            for fr, built in held:
                done(fr, built)
    except FrameError as err:      # keep what is done: report and video up to here
        if err.frame == 0:
            if vw is not None:
                vw.abort()
            raise CellsimError(str(err)) from None
        stopped = {"frame": err.frame, "error": str(err)}
    except BaseException:
        if vw is not None:
            vw.abort()
        raise
    finally:
        stage.close()
        bar.close()

    if stopped and not any(sims.values()):    # nothing was timed: the error is the result
        if vw is not None:
            vw.abort()
        raise CellsimError(f"face: frame {stopped['frame']}: {stopped['error']}")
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
            "utilisation": weighted_utilisation([(v["ms"], v["utilisation"]) for f in per
                                                 for v in f["phases"].values()]),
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
    if vw is not None:
        vw.close()
    if trace and traced:
        from cellsim.trace import write_phases_trace
        write_phases_trace(trace, list(traced.values()), app="face", covers=(
            f"frame {len(clip) // 2} of {len(clip)} (the middle one): every phase of the frame, one after "
            f"another, on {', '.join(traced)}"), extra={"frame": len(clip) // 2})
    hs = hairmod.HS
    return make_report(
        "face",
        machines=[machine, *compare],
        config={"machine": machine.effective(), "compared": [c.name for c in compare], "source": source, "makeup": makeup,
                "lips": None if tex is None or tex.fit is None else tex.fit._asdict(), "hair": hair, "frame": [cam.width, cam.height], "focal_px": cam.focal, "budget_ms": BUDGET_MS},
        workload={"frames": done, "points": float(np.mean(points)) if points else 0.0,
                  "positions_per_point": POS * POS, "template": [8, 8], "window": [20, 20],
                  "triangles": triangles, "models": 11,
                  "hair_images": len(hairmod.STYLES) * len(hairmod.YAWS) * len(hairmod.PITCHES) if db is not None else 0,
                  "hair_views_per_style": len(hairmod.YAWS) * len(hairmod.PITCHES) if db is not None else 0,
                  "hair_image": [hs, hs], "hair_views_blended": 4},
        host={"device": dev.description, **host_times(host_ms), "init_ms": init_ms, **model_times(model_ms),
              # the loop's throughput: the mean frame after the first kernel builds (with two in flight the
              # frames' times vary more than with one, and their median reads lower than their mean)
              "steady_ms_per_frame": float(np.mean(steady_ms)) if steady_ms else None,
              "steady_fps": 1e3 / float(np.mean(steady_ms)) if steady_ms else None,
              "kernel_variant": kernel_variant, "kernel_variant_is": KERNEL_VARIANTS[kernel_variant],
              "host_procs": host_procs, "host_procs_are": HOST_PROCS[host_procs],
              "frames_in_flight": frames_in_flight, "frames_in_flight_are": FRAMES_IN_FLIGHT[frames_in_flight],
              "render_stage_start_ms": stage_ms},
        simulated=simulated, quality=q)


def _locate_error(tracker: Tracker, truth, cam: Camera) -> dict:
    tm = load_model(truth.model)
    X = np.array([tm.landmarks["eye_r"], tm.landmarks["eye_l"], tm.landmarks["mouth"], tm.landmarks["nostrils"]])
    g = project(to_camera(X, truth.R[0], truth.t[0]), cam)
    loc = tracker.loc
    return {"eyes": float(np.linalg.norm(loc.eyes - g[:2], axis=1).mean()),
            "mouth": float(np.linalg.norm(loc.mouth - g[2])), "nose": float(np.linalg.norm(loc.nose - g[3]))}
