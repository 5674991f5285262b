"""Held-out evaluation of the gesture detectors (``cellsim eval gesture``).

Frames are held-out photographs (``data.TEST_PHOTOS``: never a training negative or background), cropped at
a random place and scale to the frame size, with one held-out object pasted at a random place and size: a
hand shape rendered with the held-out seed (``data.hand_over``) or one of the 20 held-out LFW faces; and as
many empty frames. Each frame is detected once, through the runtime's task graph on PoCL, with every window
that passes a detector's whole cascade kept (minNeighbors 0). The grouping is then applied at each
operating point of the ROC (``detect.rect_classes`` once a frame, ``detect.select_at`` per point), and the
hand detectors' boxes are arbitrated as the app does (``detect.arbitrate``: of two overlapping boxes of
different hand shapes, the one with less support goes):

- **detection rate** of a detector: the share of frames holding its object in which one of its boxes
  matches the object (IoU >= 0.4 with the pasted square), with a 95% Wilson interval;
- **false positives**: every box that matches no object of its own class (a palm box on a fist is one),
  per frame, per detector and in all;
- **ROC**: detection rate against that detector's false positives per frame, one point per minNeighbors,
  the other detectors at their operating points;
- **confusion** between the hand shapes, at the operating points: in a frame holding a hand, the hand box
  with the most support among those matching the hand decides (the app's rule, ``app.Decider``); "none"
  when no hand box matches it.

Object sizes are drawn from 36 to 140 pixels at every frame size: the scan covers windows of 24 to 147
pixels (12 scales of 1.18), so a 640 x 480 frame shows the same hands further from the camera.
"""
from __future__ import annotations

import itertools
import math

import cv2
import numpy as np

from .config import (ARBITRATION_IOU, FRAME_FP_BUDGET, HANDS, SCALE_FACTOR, SCALES, VALIDATION_SEED, Point,
                     as_point, operating_points, pyramid_of)
from .data import TEST_PHOTOS, hand_over, photo
from .detect import detect, dropped, iou, rect_classes, select_at, support

MATCH_IOU = 0.4
NEIGHBOURS = tuple(range(0, 13))     # the ROC's operating points by count (minNeighbors)
# by summed margins: the thresholds at which a detector's own groups that match no object of its class
# come to these false positives a frame (on the frames at hand, before arbitration), and 0 (every group)
FP_TARGETS = (0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.1, 0.13, 0.17, 0.25)
SIZES = ((320, 240), (640, 480))


def count_points() -> list:
    return [Point("count", m) for m in NEIGHBOURS]


def margin_points(records: list, name: str, targets=FP_TARGETS) -> list:
    """The margin thresholds of ``name``'s ROC over stored frames [(classes, truth)] (``_classes``): 0, and
    the summed margins above which its groups that match no object of its own class number ``targets``
    a frame (ties aside), ascending (loose to strict)."""
    false = []
    for cl, t in records:
        avg, _, score, _ = cl[name]
        own = t is not None and t[0] == name
        false += [sc for b, sc in zip(avg, score) if not (own and iou(b, t[1]) >= MATCH_IOU)]
    false = np.sort(np.asarray(false, np.float64))[::-1]
    ats = {0.0}
    for f in targets:
        k = int(round(f * len(records)))        # k groups strictly above the (k+1)-th highest score
        ats.add(float(false[k]) if k < len(false) else 0.0)
    return [Point("margin", a) for a in sorted(ats)]


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a proportion k/n (it stays inside [0, 1] and is honest at k = n)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def poisson_ci(k: int, n: int) -> tuple[float, float]:
    """The exact (Garwood) 95% interval of a rate per frame from k events in n frames."""
    from scipy.stats import chi2
    if n <= 0:
        return (0.0, math.inf)
    lo = chi2.ppf(0.025, 2 * k) / 2 if k else 0.0
    return (float(lo) / n, float(chi2.ppf(0.975, 2 * k + 2)) / 2 / n)


def held_out_frames(size=(320, 240), per_class: int = 100, seed: int = 11, varied: bool = True):
    """(grey frame, truth) pairs: ``per_class`` frames for each hand shape, the face and empty frames;
    truth is (class, (x, y, s, s)) or None. ``varied``: the hands of the held-out MakeHuman bodies with the
    training's variety (forearm, lighting, clutter: ``data._render_hand``); else the plain renders."""
    from .data import faces as face_windows
    W, H = size
    rng = np.random.default_rng([seed, W, H])
    test_faces = face_windows("test", per_face=1)
    smax = min(140, H - 4)
    for name in (*HANDS, "face", None):
        for _ in range(per_class):
            img = photo(TEST_PHOTOS[int(rng.integers(len(TEST_PHOTOS)))])
            k = rng.uniform(0.5, 1.0) * min(img.shape[0] / H, img.shape[1] / W)   # a crop of the frame's shape
            cw, ch = max(W // 4, int(W * k)), max(H // 4, int(H * k))
            cx, cy = int(rng.integers(0, img.shape[1] - cw + 1)), int(rng.integers(0, img.shape[0] - ch + 1))
            f = cv2.resize(img[cy:cy + ch, cx:cx + cw], (W, H), interpolation=cv2.INTER_AREA)
            t = None
            if name is not None:
                s = int(rng.integers(36, smax + 1))
                x, y = int(rng.integers(0, W - s + 1)), int(rng.integers(0, H - s + 1))
                if name == "face":
                    o = test_faces[int(rng.integers(len(test_faces)))]
                    f[y:y + s, x:x + s] = cv2.resize(o, (s, s), interpolation=cv2.INTER_CUBIC)
                else:
                    f[y:y + s, x:x + s] = hand_over(np.ascontiguousarray(f[y:y + s, x:x + s]), name, rng, varied)
                t = (name, (x, y, s, s))
            yield f, t


def _classes(cascs, det) -> dict:
    """Per detector: its frame's classes of similar windows (``detect.rect_classes``: averaged boxes, member
    counts, summed margins) and its raw windows, what every operating point's grouping starts from."""
    out = {}
    for c in cascs:
        raw = det.raw[c.name]
        avg, cnt, score = rect_classes(raw, weights=det.margins.get(c.name, [0.0] * len(raw)))
        out[c.name] = (avg, cnt, score, raw)
    return out


def _frame_groups(cascs, det, truth, points) -> dict:
    """Per detector and operating point (``points``: one list for every detector, or a list by name; ints
    are minNeighbors): the frame's grouped boxes, their scores, and whether each matches the object
    (IoU >= ``MATCH_IOU``, any class). {name: {Point: (boxes, scores, match)}}. ``det``: a ``Detections``
    or ``_classes``' answer."""
    cl = det if isinstance(det, dict) else _classes(cascs, det)
    out = {}
    for c in cascs:
        avg, cnt, score, raw = cl[c.name]
        out[c.name] = {}
        for p in map(as_point, points[c.name] if isinstance(points, dict) else points):
            boxes, sc = select_at(avg, cnt, score, raw, p)
            out[c.name][p] = (boxes, sc, [truth is not None and iou(b, truth[1]) >= MATCH_IOU for b in boxes])
    return out


def _frame_score(groups: dict, truth, ops: dict) -> tuple[dict, str]:
    """One frame at the points ``ops``, the hand detectors' boxes arbitrated (``detect.arbitrate``, as the
    app does): per detector (hit, false positives), and the hand decision (the app's rule: of the hand
    boxes matching the hand, the one with the most support; "none" when none matches it)."""
    ops = {n: as_point(v) for n, v in ops.items()}
    at = {n: g[ops[n]] for n, g in groups.items()}
    hands = [n for n in HANDS if n in at]
    if sum(len(at[n][0]) for n in hands) > 1:                # (one box or none: nothing to arbitrate)
        drop = dropped({n: at[n][0] for n in hands}, {n: at[n][1] for n in hands}, ops, hands)
        at.update({n: tuple([v for i, v in enumerate(x) if (n, i) not in drop] for x in at[n]) for n in hands})
    out, decision = {}, None
    for n, (boxes, counts, match) in at.items():
        own = truth is not None and truth[0] == n
        out[n] = (own and any(match), sum(1 for mt in match if not (mt and own)))
        if n in HANDS and truth is not None and truth[0] in HANDS:
            for sc, mt in zip(counts, match):
                s_ = support(sc, ops[n])
                if mt and (decision is None or s_ > decision[1]):
                    decision = (n, s_)
    return out, (decision[0] if decision else "none")


def _tally(frames: list, names: list, ops: dict) -> tuple[dict, dict, dict, dict]:
    """Over stored frames [(groups, truth)] at the points ``ops``: hits, false positives, frames holding
    each detector's object, and the hand confusion."""
    hits, fps, present = dict.fromkeys(names, 0), dict.fromkeys(names, 0), dict.fromkeys(names, 0)
    confusion = {a: {b: 0 for b in (*HANDS, "none")} for a in HANDS}
    for groups, t in frames:
        sc, decided = _frame_score(groups, t, ops)
        for n in names:
            hits[n] += sc[n][0]
            fps[n] += sc[n][1]
        if t is not None:
            if t[0] in present:
                present[t[0]] += 1
            if t[0] in HANDS:
                confusion[t[0]][decided] += 1
    return hits, fps, present, confusion


def evaluate(machine, cascs, *, sizes=SIZES, per_class: int = 100, seed: int = 11, points=None,
             device=None, progress: bool = True, varied: bool = True, keep_frames: bool = False,
             by: str | None = None, pyramid: str | None = None) -> dict:
    """The held-out figures of ``cascs`` at each frame size (module docstring), at each detector's operating
    point (``config.operating_points``); ``varied``: which held-out hands (``held_out_frames``). Each
    detector's ROC varies its own point with the others at theirs (the hand detectors' boxes arbitrated at
    every point), over ``points`` (a list by detector name) or else, scored ``by`` "count" or "margin"
    (default: as its operating point is), minNeighbors 0 to 12 or the margin thresholds of
    ``margin_points`` on these frames. ``pyramid``: how the scan's scales are made (``detect.build_graph``;
    default: the detectors' own, ``config.pyramid_of``).
    ``keep_frames``: also return each size's stored frames
    (``_frame_groups`` and the truth) and the points under ``"_frames"`` and ``"_points"``, for
    ``choose_operating_points``."""
    from tqdm import tqdm
    names = [c.name for c in cascs]
    pyramid = pyramid or pyramid_of(cascs)
    ops_by = {f"{W}x{H}": operating_points(cascs, (W, H)) for W, H in sizes}
    result = {"per_class": per_class, "seed": seed, "match": f"IoU >= {MATCH_IOU} with the pasted object's square",
              "operating_points": {k: {n: p.to_json() for n, p in o.items()} for k, o in ops_by.items()},
              "scale_factor": SCALE_FACTOR, "scales": SCALES, "pyramid": pyramid,
              "arbitration": f"hand boxes ({', '.join(HANDS)}) overlapping another hand detector's box with more "
                             f"support (IoU >= {ARBITRATION_IOU}) dropped (detect.arbitrate)",
              "held_out_photos": list(TEST_PHOTOS), "sizes": {},
              "hands": "varied: the held-out MakeHuman bodies, forearm, lighting, clutter" if varied else
              "plain: the base mesh's hand, narrow lighting"}
    records = {}
    for W, H in sizes:
        n_frames = per_class * (len(HANDS) + 2)
        rec = records[f"{W}x{H}"] = []
        for f, t in tqdm(held_out_frames((W, H), per_class, seed, varied), total=n_frames, desc=f"eval {W}x{H}",
                         unit="frame", disable=not progress):
            det = detect(machine, cascs, f, scale_factor=SCALE_FACTOR, min_neighbors=0, max_scales=SCALES,
                         device=device, pyramid=pyramid)
            rec.append((_classes(cascs, det), t))
    stored, points_by = {}, {}
    given = points
    for size, rec in records.items():
        n_frames = len(rec)
        ops = ops_by[size]
        points = points_by[size] = {}      # the size's ROC points, its operating point among them if alike
        for n in names:
            pts = (list(map(as_point, given.get(size, given)[n])) if given is not None else
                   count_points() if (by or ops[n].by) == "count" else margin_points(rec, n))
            pts = set(pts) | ({ops[n]} if (by or ops[n].by) == ops[n].by else set())
            points[n] = sorted(pts, key=lambda p: (p.by, p.at))
        frames = [(_frame_groups(cascs, cl, t, {n: [*points[n], ops[n]] for n in names}), t) for cl, t in rec]
        hits, fps, present, confusion = _tally(frames, names, ops)
        rates = {}
        for n in names:
            k, m = hits[n], present[n]
            rates[n] = {"rate": k / m if m else None, "ci95": list(wilson(k, m)), "hits": k, "frames": m}
        fp_total = int(sum(fps.values()))
        roc = {}
        for n in names:
            roc[n] = []
            for p in points[n]:
                h, fp, _, _ = (hits, fps, present, None) if p == ops[n] else _tally(frames, [n], {**ops, n: p})
                roc[n].append({"point": p.to_json(), "label": str(p),
                               "detection_rate": (h[n] / present[n]) if present[n] else None,
                               "false_positives_per_frame": fp[n] / n_frames})
        best = {}
        for n in names:      # each detector's best rate at <= 0.1 false positives per frame (its own)
            ok = [p for p in roc[n] if p["false_positives_per_frame"] <= 0.1 and p["detection_rate"] is not None]
            b = max(ok, key=lambda p: (p["detection_rate"], -p["false_positives_per_frame"])) if ok else None
            best[n] = b
        result["sizes"][size] = {
            "frames": n_frames, "operating_points": {n: p.to_json() for n, p in ops.items()},
            "detection_rate": rates,
            "false_positives_per_frame": fp_total / n_frames,
            "false_positives_per_frame_ci95": list(poisson_ci(fp_total, n_frames)),
            "false_positives_per_frame_by_detector": {n: fps[n] / n_frames for n in names},
            "roc": roc, "best_at_0.1_fppf": best, "confusion": confusion,
            "meets_target": all(rates[n]["rate"] is not None and rates[n]["rate"] >= 0.9 for n in names)
            and fp_total / n_frames <= 0.1}
        stored[size] = frames
    if keep_frames:
        result["_frames"] = stored
        result["_points"] = points_by
    return result


def plot_roc(result: dict, path) -> None:
    """One panel per detector: detection rate against its false positives per frame, a curve per frame
    size, the app's operating point marked, and the target (0.9 at <= 0.1)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sizes = result["sizes"]
    names = list(next(iter(sizes.values()))["roc"])
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), sharey=True)
    for ax, n in zip(np.atleast_1d(axes), names):
        for size, r in sizes.items():
            pts = r["roc"][n]
            x = [p["false_positives_per_frame"] for p in pts]
            y = [p["detection_rate"] or 0.0 for p in pts]
            op = r.get("operating_points", {}).get(n)
            line, = ax.plot(x, y, marker=".", label=f"{size}: {as_point(op)}" if op is not None else size)
            for i in [i for i, p in enumerate(pts) if p["point"] == op]:
                ax.plot(x[i], y[i], "o", mfc="none", color=line.get_color(), ms=9)
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.axvline(0.1, color="grey", lw=0.8, ls="--")
        ax.set_xscale("symlog", linthresh=0.01)
        ax.set_xlim(left=0)
        ax.set_ylim(0, 1.02)
        ax.set_title(n)
        ax.legend(loc="lower right", fontsize=6)
        ax.set_xlabel("false positives per frame")
    np.atleast_1d(axes)[0].set_ylabel("held-out detection rate")
    fig.suptitle(f"held-out ROC over each detector's points (circle: its operating point; "
                 f"{result['per_class']} frames a class)", fontsize=9)
    fig.tight_layout()
    from cellsim.outputs import save_figure
    save_figure(fig, path)
    plt.close(fig)


def table(result: dict) -> str:
    """The figures as the text a terminal shows."""
    lines = []
    for size, r in result["sizes"].items():
        ops = ", ".join(f"{n} {as_point(v)}" for n, v in r["operating_points"].items())
        lines.append(f"{size}: {r['frames']} held-out frames ({result['per_class']} a class, and as many empty; "
                     f"{result.get('hands', 'plain').split(':')[0]} hands), operating points: {ops}")
        for n, d in r["detection_rate"].items():
            b = r["best_at_0.1_fppf"][n]
            best = (f"best at <= 0.1 own FP/frame: {b['detection_rate']:.2f} ({b['label']})"
                    if b else "never at <= 0.1 FP/frame")
            lines.append(f"  {n:6s} detection {d['rate']:.2f}  [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}]  "
                         f"own FP/frame {r['false_positives_per_frame_by_detector'][n]:.3f}  {best}")
        lo, hi = r["false_positives_per_frame_ci95"]
        lines.append(f"  false positives per frame, all detectors: {r['false_positives_per_frame']:.3f} "
                     f"[{lo:.3f}, {hi:.3f}]   target (every rate >= 0.9, FP <= 0.1): "
                     f"{'met' if r['meets_target'] else 'missed'}")
        lines.append("  confusion (rows: the hand shown; columns: the decision): " +
                     "  ".join(f"{a}: " + ", ".join(f"{b} {c}" for b, c in row.items())
                               for a, row in r["confusion"].items()))
    return "\n".join(lines)


def choose_operating_points(machine, cascs, *, sizes=SIZES, per_class: int = 100, seed: int = VALIDATION_SEED,
                            budget: float = FRAME_FP_BUDGET, device=None, progress: bool = True,
                            varied: bool = True, by: str = "margin", pyramid: str | None = None) -> dict:
    """Each detector's operating point, chosen together on validation frames (another seed than the
    evaluation's, so the reported figures are not the ones the choice was made on), its groups scored
    ``by`` "count" (minNeighbors 0..12) or "margin" (``margin_points``' thresholds), for each frame size
    apart (a frame of four times the pixels has four times the windows to fire on): of every combination
    of points, the one whose false positives per frame, all detectors together, stay within ``budget``
    and whose weakest detector's detection rate is highest: the target asks every detector for 0.9. Ties go to the higher mean rate, then to fewer false positives, then
    to the stricter points. The hand detectors are scored together, their boxes arbitrated as the app does
    (so one hand detector's point changes another's figures); every other detector on its own. Returns
    {name: the points by size ({"320x240": point, ...}) and the validation figures}."""
    r = evaluate(machine, cascs, sizes=sizes, per_class=per_class, seed=seed, device=device, progress=progress,
                 varied=varied, keep_frames=True, by=by, pyramid=pyramid)
    names = [c.name for c in cascs]
    by_size = {k: _choose({k: fr}, names, budget, seed, per_class, r["_points"][k]) for k, fr in r["_frames"].items()}
    out = {}
    for n in names:
        first = next(iter(by_size.values()))[n]
        out[n] = {"operating_point": {k: v[n]["operating_point"] for k, v in by_size.items()},
                  "validation_detection_rate": {k: v[n]["validation_detection_rate"] for k, v in by_size.items()},
                  "validation_fp_per_frame": {k: v[n]["validation_fp_per_frame"][0] for k, v in by_size.items()},
                  "pyramid": r["pyramid"],
                  **{key: first[key] for key in ("validation_seed", "validation_per_class", "frame_fp_budget",
                                                 "arbitrated")}}
    return out


def _choose(frames: dict, names: list, budget: float, seed=None, per_class=None, points=None) -> dict:
    """``choose_operating_points``' search over stored frames {size: [(groups, truth)]} and each detector's
    candidate points, loose to strict (default: minNeighbors 0..12)."""
    points = {n: list(points[n]) if points else count_points() for n in names}
    hands = [n for n in names if n in HANDS]
    others = [n for n in names if n not in HANDS]
    keys = list(frames)

    cut: dict = {}              # the frames' groups of a subset of the detectors, made once

    def tally(subset, ops):     # per size: (rates {n}, false positives a frame {n})
        out = []
        for k in keys:
            fr = cut.get((k, *subset))
            if fr is None:
                fr = cut[(k, *subset)] = [({n: g[n] for n in subset}, t) for g, t in frames[k]]
            hits, fps, present, _ = _tally(fr, subset, ops)
            out.append(({n: hits[n] / present[n] if present[n] else 0.0 for n in subset},
                        {n: fps[n] / len(fr) for n in subset}))
        return out
    # the other detectors alone: rate over the sizes and false positives at each size, per point
    o_rate = [np.zeros(len(points[n])) for n in others]
    o_fp = [np.zeros((len(points[n]), len(keys))) for n in others]
    for d, n in enumerate(others):
        for i, p in enumerate(points[n]):
            got = tally([n], {n: p})
            o_rate[d][i] = np.mean([r_[n] for r_, _ in got])
            o_fp[d][i] = [f_[n] for _, f_ in got]
    best = None
    h_figs = {}
    for hc in itertools.product(*(range(len(points[n])) for n in hands)):
        ops_h = {n: points[n][i] for n, i in zip(hands, hc)}
        got = tally(hands, ops_h) if hands else [({}, {})] * len(keys)
        fp_h = np.array([sum(f_.values()) for _, f_ in got])
        if (fp_h > budget + 1e-12).any():
            continue
        h_rate = [float(np.mean([r_[n] for r_, _ in got])) for n in hands]
        h_fp = {n: [f_[n] for _, f_ in got] for n in hands}
        for oc in itertools.product(*(range(len(points[n])) for n in others)):
            total = fp_h + sum((o_fp[d][i] for d, i in enumerate(oc)), np.zeros(len(keys)))
            if (total > budget + 1e-12).any():
                continue
            rates = h_rate + [o_rate[d][i] for d, i in enumerate(oc)]
            key = (min(rates), float(np.mean(rates)), -float(total.max()), sum(hc) + sum(oc))
            if best is None or key > best[0]:
                best = (key, hc, oc)
                h_figs = {"rate": h_rate, "fp": h_fp}
    out = {}
    if best is None:                        # nothing within budget: the strictest point for every detector
        hc = tuple(len(points[n]) - 1 for n in hands)
        oc = tuple(len(points[n]) - 1 for n in others)
        got = tally(hands, {n: points[n][-1] for n in hands}) if hands else []
        h_figs = {"rate": [float(np.mean([r_[n] for r_, _ in got])) for n in hands],
                  "fp": {n: [f_[n] for _, f_ in got] for n in hands}}
    else:
        _, hc, oc = best
    for d, (n, i) in enumerate(zip(hands, hc)):
        out[n] = (points[n][i], h_figs["rate"][d], h_figs["fp"][n])
    for d, (n, i) in enumerate(zip(others, oc)):
        out[n] = (points[n][i], float(o_rate[d][i]), [float(v) for v in o_fp[d][i]])
    res = {}
    for n in names:
        p = as_point(out[n][0])
        res[n] = {"operating_point": p.to_json(), "validation_detection_rate": float(out[n][1]),
                  "validation_fp_per_frame": [float(v) for v in out[n][2]], "validation_seed": seed,
                  "validation_per_class": per_class, "frame_fp_budget": budget, "arbitrated": n in HANDS}
        if p.by == "count":
            res[n]["min_neighbors"] = int(p.at)
    return res
