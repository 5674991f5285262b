"""``cellsim run gesture``: the four detectors at 12 scales over every frame on the runtime, a gesture
decision per frame with temporal smoothing, commands, the report, the annotated video.

Detectors: ``palm``, ``fist``, ``vsign`` (hand shapes) and ``face``, trained by ``cellsim train gesture``
(``apps/gesture/detectors/``). Commands: an open palm held selects, a V sign plays, a fist stops; a
command is issued when the smoothed gesture (the majority of the last ``SMOOTH`` frames' decisions) has
held for ``HOLD`` frames and differs from the gesture of the last command.
"""
from __future__ import annotations

import time
from collections import Counter, deque

import cv2
import numpy as np

from cellsim.errors import CellsimError
from cellsim.machine import Machine, graph_machine, load_machine
from cellsim.report import host_times, model_times
from cellsim.sim.analysis import weighted_utilisation

from .cascade import load_cascade
from .config import (ARBITRATION_IOU, HANDS, MIN_NEIGHBORS, PYRAMID, SCALE_FACTOR, SCALES,  # noqa: F401
                     operating_points, pyramid_of)
from .data import DETECTORS, WIN, photo
from .detect import arbitrate, detect, support, timed_graph

COMMANDS = {"palm": "select", "vsign": "play", "fist": "stop"}
SMOOTH, HOLD = 5, 4
COLOURS = {"palm": (0, 255, 0), "fist": (255, 64, 64), "vsign": (64, 160, 255), "face": (255, 255, 0)}
FPS = 15.0


def detectors(folder=None) -> list:
    """The four detectors: the shipped ones, or ``NAME.cascade.json`` in ``folder`` (``cellsim train gesture
    --out``), each at its file's operating point."""
    from pathlib import Path
    return [load_cascade(n if folder is None else Path(folder) / f"{n}.cascade.json") for n in DETECTORS]


def scene(w: int, h: int, name: str = "stereo_motorcycle") -> np.ndarray:
    """A held-out photograph (never a training negative) as an RGB frame."""
    from .data import photo_rgb
    return cv2.resize(photo_rgb(name), (w, h), interpolation=cv2.INTER_AREA)


DEMO_SCRIPT = ((None, 12), ("palm", 24), (None, 10), ("vsign", 24), (None, 10), ("fist", 24), (None, 8))
HELD_OUT_SCRIPT = ((None, 10), ("fist", 24), (None, 10), ("palm", 24), (None, 10), ("vsign", 24), (None, 8))


def demo_clip(w: int = 320, h: int = 240, seed: int = 5, noise: float = 0.0, *, background="stereo_motorcycle",
              face_index: int = 3, script=DEMO_SCRIPT, varied: bool = False):
    """The built-in clip: hand shapes (held-out renders) over a held-out photograph, with a held-out
    LFW face in the corner; returns RGB frames and the true (label, box) per frame."""
    from .data import faces as face_windows
    from .data import hand_over
    rng = np.random.default_rng(seed)
    bg = scene(w, h, background)
    face = face_windows("test", per_face=1)[face_index]
    fs = 56
    face_img = cv2.resize(face, (fs, fs), interpolation=cv2.INTER_CUBIC)
    frames, truth = [], []
    for label, n in script:
        hand_seed = int(rng.integers(1 << 20))
        for k in range(n):
            f = bg.copy()
            f[8:8 + fs, w - fs - 8:w - 8] = face_img[..., None]
            t = [("face", (w - fs - 8, 8, fs, fs))]
            if label is not None:
                s = 72
                x = int(60 + 40 * np.sin(k / 6.0))
                y = int(70 + 10 * np.cos(k / 5.0))
                patch = cv2.cvtColor(np.ascontiguousarray(f[y:y + s, x:x + s]), cv2.COLOR_RGB2GRAY)
                hand = hand_over(patch, label, np.random.default_rng(hand_seed), varied)   # one hand, moving
                f[y:y + s, x:x + s] = hand[..., None]
                t.append((label, (x, y, s, s)))
            if noise:
                f = np.clip(f + rng.normal(0, noise, f.shape), 0, 255).astype(np.uint8)
            frames.append(f)
            truth.append(t)
    return frames, truth


def held_out_clip(w: int = 320, h: int = 240):
    """A second clip that shares nothing chosen with the demo clip: another held-out photograph
    (scikit-learn's flower), another held-out face, the hands of the held-out MakeHuman bodies with the
    varied renders (forearm, lighting, clutter), other seeds, and the shapes in another order (fist, palm,
    V sign: stop, select, play)."""
    return demo_clip(w, h, seed=23, background="sklearn:flower.jpg", face_index=11, script=HELD_OUT_SCRIPT,
                     varied=True)


class Decider:
    """Per-frame gesture: the hand detection with the most support (``step``'s ``scores``: its grouped
    windows over its detector's operating point, ``detect.support``; the boxes arbitrated first, so two
    hand detectors firing on one hand leave the better-supported box); smoothed over the last SMOOTH
    frames."""

    def __init__(self):
        self.recent: deque = deque(maxlen=SMOOTH)
        self.held = 0
        self.state = None
        self.last_command_gesture = None

    def step(self, boxes: dict, scores: dict) -> tuple[str | None, str | None]:
        best = None
        for name in HANDS:
            for b, sc in zip(boxes.get(name, []), scores.get(name, [])):
                if best is None or sc > best[1]:
                    best = (name, sc)
        self.recent.append(best[0] if best else None)
        smoothed = Counter(self.recent).most_common(1)[0][0]
        self.held = self.held + 1 if smoothed == self.state else 1
        self.state = smoothed
        cmd = None
        if smoothed and self.held == HOLD and smoothed != self.last_command_gesture:
            cmd = COMMANDS[smoothed]
            self.last_command_gesture = smoothed
        if smoothed is None and self.held >= HOLD:
            self.last_command_gesture = None
        return smoothed, cmd


def annotate(frame, boxes, gesture, banner) -> np.ndarray:
    out = frame.copy()
    for name, bs in boxes.items():
        for (x, y, w, h) in bs:
            cv2.rectangle(out, (x, y), (x + w, y + h), COLOURS[name], 2)
            cv2.putText(out, name, (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, COLOURS[name], 1)
    cv2.putText(out, f"gesture: {gesture or '-'}", (6, out.shape[0] - 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1)
    if banner:
        cv2.putText(out, f"command: {banner}", (6, out.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (255, 255, 0), 2)
    return out


def held_out_quality(m: Machine, cascs, per_shape: int = 25, seed: int = 11, device=None) -> dict:
    """The report's held-out figures: ``evaluate.evaluate`` at 320 x 240 with ``per_shape`` frames a class
    (``cellsim eval gesture`` runs the larger sets, at both frame sizes, with the ROC)."""
    from .evaluate import evaluate
    r = evaluate(m, cascs, sizes=[(320, 240)], per_class=per_shape, seed=seed, device=device, progress=False)
    s = r["sizes"]["320x240"]
    rates = {n: d["rate"] for n, d in s["detection_rate"].items() if d["rate"] is not None}
    plain = evaluate(m, cascs, sizes=[(320, 240)], per_class=per_shape, seed=seed, device=device, progress=False,
                     varied=False)["sizes"]["320x240"]
    return {"detection_rate": rates, "detection_rate_ci95": {n: d["ci95"] for n, d in s["detection_rate"].items()},
            "detection_rate_mean": float(np.mean(list(rates.values()))),
            "false_positives_per_frame": s["false_positives_per_frame"],
            "false_positives_per_frame_ci95": s["false_positives_per_frame_ci95"],
            "confusion": s["confusion"], "held_out_frames": s["frames"], "match": r["match"],
            "held_out_hands": r["hands"],
            "plain_hands": {"detection_rate": {n: d["rate"] for n, d in plain["detection_rate"].items()},
                            "false_positives_per_frame": plain["false_positives_per_frame"],
                            "hands": "plain: the base mesh's hand (not among the training bodies), narrow "
                                     "lighting"}}


def opencv_agreement(m: Machine, device=None) -> dict:
    """OpenCV's frontal-face cascade through this evaluator against cv2.CascadeClassifier on real photos."""
    from .detect import agreement
    casc = load_cascade("haarcascade_frontalface_default")
    cv = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    mine_all, theirs_all, per = 0, 0, {}
    matched = 0.0
    for name in ("astronaut", "camera", "coffee", "chelsea"):
        g = photo(name)
        g = cv2.resize(g, (320, int(round(320 * g.shape[0] / g.shape[1]))), interpolation=cv2.INTER_AREA)
        d = detect(m, [casc], g, scale_factor=1.1, min_neighbors=3, device=device).boxes[casc.name]
        c = [tuple(int(v) for v in r) for r in cv.detectMultiScale(g, scaleFactor=1.1, minNeighbors=3)]
        a = agreement(d, c)
        per[name] = {"cellsim": len(d), "opencv": len(c), "agreement": a}
        matched += a * (len(d) + len(c)) / 2
        mine_all += len(d)
        theirs_all += len(c)
    total = (mine_all + theirs_all) / 2
    return {"agreement": matched / total if total else 1.0, "per_image": per}


KERNEL_VARIANTS = {
    "host": "kernels/haar.cl built with CELLSIM_HOST: eight windows a vector and unaligned loads, the same "
            "stages passed per window as the SPU program (tests/test_gesture.py); the machines time the SPU "
            "program's counted instructions",
    "spu": "kernels/haar.cl as the SPU runs it, the program the machines time"}


def run(machine: Machine, *, video: str | None = None, camera_sim: bool = False, held_out: bool = False,
        video_out: str | None = None,
        frames: int | None = None, quality: bool = True, progress: bool = True, trace: str | None = None,
        compare: list | None = None, kernel_variant: str = "host", detectors_dir: str | None = None) -> dict:
    """Recognise the gestures in ``video`` (default: the built-in demo clip), timing every frame's detection
    graph on ``machine`` and on each of ``compare`` (default: the Opteron PC); ``trace``: the middle frame's
    graph on every machine. ``kernel_variant``: the build of ``kernels/haar.cl`` the host runs ("host", the
    same results faster here, or "spu", the program the machines count). ``detectors_dir``: a folder of
    the four ``NAME.cascade.json`` instead of the shipped detectors."""
    from tqdm import tqdm

    from cellsim.report import make_report
    from cellsim.sim import simulate, summarise
    if machine.kind != "cell":
        raise CellsimError(f"gesture builds its task graphs for a cell machine; {machine.name!r} is {machine.kind}")
    cascs = detectors(detectors_dir)
    truth = None
    if video:
        from cellsim.apps.mocap.video import read_video
        clip = list(read_video(video, frames))
        if not clip:
            raise CellsimError(f"{video}: no frames could be decoded")
        source = video
    else:
        if held_out:
            clip, truth = held_out_clip()
            if camera_sim:
                rng = np.random.default_rng(9)
                clip = [np.clip(f + rng.normal(0, 4.0, f.shape), 0, 255).astype(np.uint8) for f in clip]
        else:
            clip, truth = demo_clip(noise=4.0 if camera_sim else 0.0, seed=9 if camera_sim else 5)
        clip, truth = (clip[:frames], truth[:frames]) if frames else (clip, truth)
        source = {(False, False): "built-in demo clip", (False, True): "camera-sim",
                  (True, False): "held-out clip", (True, True): "held-out clip, camera-sim"}[(held_out, camera_sim)]
    ops = operating_points(cascs, (clip[0].shape[1], clip[0].shape[0]))    # the points chosen for its size
    compare = [load_machine("opteron280x2")] if compare is None else list(compare)
    timed = [(c, graph_machine(c)) for c in compare]      # (timed on, graphs built for)
    pyramid = pyramid_of(cascs)                     # the scales the detectors' points were chosen over
    scan = dict(scale_factor=SCALE_FACTOR, min_size=None, max_size=None, max_scales=SCALES, pyramid=pyramid)
    dec = Decider()
    log, sims, host_ms = [], {m.name: [] for m in (machine, *compare)}, []
    model_ms = {m.name: [] for m in (machine, *compare)}
    traced = []
    from cellsim.outputs import VideoWriter
    vw = VideoWriter(video_out, FPS) if video_out else None   # frames stream to the encoder
    windows = evals = 0
    banner, banner_left = None, 0
    from cellsim.runtime import get_device
    dev = get_device()
    for k, f in enumerate(tqdm(clip, desc="gesture", unit="frame", disable=not progress)):
        gray = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
        t0 = time.perf_counter()
        det = detect(machine, cascs, gray, scale_factor=SCALE_FACTOR, min_neighbors=ops,
                     max_scales=SCALES, device=dev, variant=kernel_variant, pyramid=pyramid)
        boxes, scores = arbitrate(det.boxes, det.scores, ops, HANDS)
        gesture, cmd = dec.step(boxes, {n: [support(c, ops[n]) for c in cs] for n, cs in scores.items()})
        host_ms.append((time.perf_counter() - t0) * 1e3)
        windows += det.windows
        evals += det.feature_evaluations
        if cmd:
            banner, banner_left = cmd, int(FPS * 1.5)
            log.append({"frame": k, "gesture": gesture, "command": cmd})
        t1 = time.perf_counter()
        sims[machine.name].append(summarise(simulate(det.graph, machine)))
        model_ms[machine.name].append((time.perf_counter() - t1) * 1e3)
        graphs = [(machine, det.graph)]
        for c, gm in timed:
            t1 = time.perf_counter()
            g_c = timed_graph(gm, cascs, (gray.shape[1], gray.shape[0]), det.units, **scan)
            sims[c.name].append(summarise(simulate(g_c, c)))
            model_ms[c.name].append((time.perf_counter() - t1) * 1e3)
            graphs.append((c, g_c))
        if trace and k == len(clip) // 2:
            traced = graphs
        if vw is not None:
            vw.write(annotate(f, boxes, gesture, banner if banner_left > 0 else None))
        banner_left -= 1
    n = len(clip)
    simulated = {}
    for mname, ss in sims.items():
        ms = float(np.mean([s["ms_total"] for s in ss]))
        bound = Counter(s["bound_by"] for s in ss).most_common(1)[0][0]
        simulated[mname] = {"ms_per_frame": ms, "fps": 1e3 / ms if ms else 0.0, "bound_by": bound,
                            "bound_by_reason": ss[len(ss) // 2]["bound_by_reason"],
                            "utilisation": weighted_utilisation([(s["ms_total"], s["utilisation"]) for s in ss]),
                            "bytes_moved": float(np.mean([s["bytes_moved"] for s in ss])),
                            "bandwidth_gbps": float(np.mean([s["bandwidth_gbps"] for s in ss]))}
    q = {"commands": log}
    if truth is not None:   # the script's gestures, in order, each held long enough to command
        seq = []
        for t in truth:
            lbl = next((n for n, _ in t if n in HANDS), None)
            if lbl and (not seq or seq[-1][0] != lbl):
                seq.append([lbl, 0])
            if lbl:
                seq[-1][1] += 1
        expected = [COMMANDS[lbl] for lbl, n in seq if n >= SMOOTH // 2 + HOLD]
        q["commands_expected"] = expected
        q["commands_correct"] = [c["command"] for c in log] == expected
    if quality:
        q.update(held_out_quality(machine, cascs, device=dev))
        q["opencv_agreement"] = opencv_agreement(machine, device=dev)["agreement"]
    if vw is not None:
        vw.close()
    if traced:
        from cellsim.trace import write_trace
        write_trace(trace, [simulate(g, m, trace=True) for m, g in traced], app="gesture", extra={"frame": len(clip) // 2},
                    covers=f"frame {len(clip) // 2} of {len(clip)} (the middle one): its detection graph (every "
                           f"detector at every scale) on {', '.join(m.name for m, _ in traced)}")
    h, w = clip[0].shape[:2]
    return make_report(
        "gesture",
        machines=[machine, *compare],
        config={"machine": machine.effective(), "compared": [c.name for c in compare], "source": source,
                "scale_factor": SCALE_FACTOR, "pyramid": pyramid, "operating_points": {n: p.to_json() for n, p in ops.items()},
                "operating_points_are": {n: str(p) for n, p in ops.items()}, "smooth": SMOOTH, "hold": HOLD,
                "arbitration": {"among": list(HANDS), "iou": ARBITRATION_IOU},
                "detectors": str(detectors_dir) if detectors_dir else "built-in (apps/gesture/detectors)"},
        workload={"frame": [w, h], "frames": n, "detectors": [c.name for c in cascs], "scales": SCALES,
                  "window": [WIN, WIN], "windows_per_frame": windows / n,
                  "feature_evaluations_per_frame": evals / n,
                  "weak_classifiers": {c.name: c.n_weak for c in cascs}},
        host={"device": dev.description, **host_times(host_ms), **model_times(model_ms),
              "kernel_variant": kernel_variant,
              "kernel_variant_is": KERNEL_VARIANTS[kernel_variant]},
        simulated=simulated, quality=q)

