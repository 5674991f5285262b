"""Gesture's held-out evaluation (``cellsim eval gesture``): its statistics against references that share no
code with it, its counting on frames whose answer is known, and a detector that is broken scoring as one."""
import json
import math

import cv2
import numpy as np
import pytest

from cellsim.apps.gesture import evaluate as E
from cellsim.apps.gesture.cascade import load_cascade
from cellsim.apps.gesture.detect import Detections, group_rectangles


def test_wilson_interval_matches_published_values():
    # Newcombe (1998), Statistics in Medicine 17, table I: 81/263 -> 0.2553..0.3662; 15/148 -> 0.0624..0.1605
    lo, hi = E.wilson(81, 263)
    assert abs(lo - 0.2553) < 5e-4 and abs(hi - 0.3662) < 5e-4
    lo, hi = E.wilson(15, 148)
    assert abs(lo - 0.0624) < 5e-4 and abs(hi - 0.1605) < 5e-4
    assert E.wilson(0, 10)[0] == 0.0 and abs(E.wilson(10, 10)[1] - 1.0) < 1e-12


@pytest.mark.parametrize("k", [0, 1, 4, 30])
def test_poisson_interval_bounds_have_the_right_tail_probabilities(k):
    """Garwood's bounds: P(X >= k | upper * n) = 0.975 ... checked with the Poisson sum itself."""
    n = 250
    lo, hi = E.poisson_ci(k, n)

    def cdf(k, mu):
        return sum(math.exp(-mu) * mu ** i / math.factorial(i) for i in range(k + 1))
    assert abs(cdf(k, hi * n) - 0.025) < 1e-6
    if k:
        assert abs((1 - cdf(k - 1, lo * n)) - 0.025) < 1e-6
    else:
        assert lo == 0.0


def test_grouping_equals_opencv_on_random_rectangle_sets():
    """The vectorised classes (computed once a frame for the ROC) and the selection give cv2.groupRectangles'
    boxes on clustered random rectangles at several minNeighbors."""
    rng = np.random.default_rng(0)
    for _ in range(150):
        centres = rng.integers(0, 200, (4, 2))
        rects = []
        for _ in range(int(rng.integers(1, 50))):
            c, s = centres[rng.integers(4)], int(rng.integers(20, 60))
            rects.append((int(c[0] + rng.integers(-6, 7)), int(c[1] + rng.integers(-6, 7)), s, s))
        for m in (1, 2, 3, 5):
            cv, _ = cv2.groupRectangles([list(r) for r in rects], m, 0.2)
            want = sorted(tuple(int(v) for v in r) for r in np.asarray(cv).reshape(-1, 4)) if len(cv) else []
            assert sorted(group_rectangles(rects, m)) == want


def _det(raw: dict) -> Detections:
    return Detections({}, raw, {}, 0, 0, None, None, {}, {})


class _C:
    def __init__(self, name):
        self.name, self.meta = name, {}


def _score(raw, truth, ops):
    cascs = [_C(n) for n in raw]
    return E._frame_score(E._frame_groups(cascs, _det(raw), truth, sorted(set(ops.values()))), truth, ops)


def test_frame_score_counts_hits_false_positives_and_the_decision_with_the_hands_arbitrated():
    box = (100, 60, 60, 60)
    on = [(100 + d, 60 + d, 60, 60) for d in (0, 1, 2, 1, 0)]        # five windows on the object
    raw = {"palm": on, "fist": on[:4] + [(10, 10, 30, 30)] * 5, "vsign": [], "face": [(200, 150, 40, 40)] * 4}
    three = dict.fromkeys(raw, 3)
    scores, decided = _score(raw, ("palm", box), three)
    # minNeighbors 3: palm hits (5 windows > 3); fist's 4 windows on the palm lose the arbitration to the
    # palm's 5 (support 4/3 against 5/3) and are dropped; its 5 elsewhere are a false positive; the face's 4
    # windows another
    assert scores["palm"] == (True, 0) and scores["fist"] == (False, 1)
    assert scores["vsign"] == (False, 0) and scores["face"] == (False, 1)
    assert decided == "palm"
    # at 0 every raw window is a box of support 1: arbitration keeps the earlier detector's (palm) on a tie
    scores, _ = _score(raw, ("palm", box), dict.fromkeys(raw, 0))
    assert scores["palm"] == (True, 0) and scores["fist"] == (False, 5) and scores["face"] == (False, 4)
    # support is per operating point: the fist at 1 has 4/1 on the palm against the palm's 5/3, and wins,
    # so the palm's box goes, the palm misses, and the decision is a wrong command
    scores, decided = _score(raw, ("palm", box), {**three, "fist": 1})
    assert scores["palm"] == (False, 0) and scores["fist"] == (False, 2) and decided == "fist"
    raw["palm"] = on[:3]
    assert _score(raw, ("palm", box), three)[1] == "fist"            # palm too weak: a wrong command
    assert _score({n: [] for n in raw}, ("palm", box), three)[1] == "none"
    # the face is never arbitrated: its box on a palm stays, a false positive
    raw = {"palm": on, "face": on}
    assert _score(raw, ("palm", box), {"palm": 3, "face": 3})[0] == {"palm": (True, 0), "face": (False, 1)}


def test_arbitrate_drops_the_less_supported_of_two_overlapping_hand_boxes():
    from cellsim.apps.gesture.detect import arbitrate
    a, b, far = (10, 10, 50, 50), (14, 12, 50, 50), (200, 10, 50, 50)
    boxes = {"palm": [a, far], "fist": [b], "face": [a]}
    counts = {"palm": [8, 4], "fist": [5], "face": [9]}
    kept, kc = arbitrate(boxes, counts, {"palm": 4, "fist": 2, "face": 3}, ("palm", "fist", "vsign"))
    # palm's box on the hand: 8/4 = 2 against the fist's 5/2 = 2.5: the palm's goes, its far box stays
    assert kept == {"palm": [far], "fist": [b], "face": [a]} and kc == {"palm": [4], "fist": [5], "face": [9]}
    kept, _ = arbitrate(boxes, counts, {"palm": 2, "fist": 2}, ("palm", "fist"))
    assert kept["palm"] == [a, far] and kept["fist"] == []           # 8/2 against 5/2: the fist's goes
    kept, _ = arbitrate(boxes, counts, {"palm": 4, "fist": 2}, ("palm", "fist"), thr=0.95)
    assert kept["palm"] == [a, far] and kept["fist"] == [b]          # not overlapping enough: both stay


def test_held_out_frames_show_their_objects_where_the_truth_says():
    frames = list(E.held_out_frames((320, 240), per_class=2, seed=3))
    assert len(frames) == 10 and all(f.shape == (240, 320) and f.dtype == np.uint8 for f, _ in frames)
    assert [t[0] if t else None for _, t in frames] == ["palm"] * 2 + ["fist"] * 2 + ["vsign"] * 2 + ["face"] * 2 + [None] * 2
    again = list(E.held_out_frames((320, 240), per_class=2, seed=3))
    assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(frames, again))      # reproducible
    for f, t in frames:
        if t:
            x, y, s, _ = t[1]
            assert 36 <= s <= 140 and x + s <= 320 and y + s <= 240


def test_eval_end_to_end_and_a_zeroed_detector_scores_zero(cell, device, tmp_path, capsys):
    """The shipped detectors find most of a few held-out objects; the same palm detector with a last stage
    that rejects everything finds none (so the figures come from the detections, not from the truth)."""
    cascs = [load_cascade(n) for n in ("palm", "fist", "vsign", "face")]
    res = E.evaluate(cell, cascs, sizes=[(320, 240)], per_class=6, device=device, progress=False, varied=False)
    r = res["sizes"]["320x240"]
    assert r["frames"] == 30 and sum(d["hits"] for d in r["detection_rate"].values()) >= 12
    assert sum(sum(row.values()) for row in r["confusion"].values()) == 18
    for n, pts in r["roc"].items():       # more neighbours required: never more detections or false positives
        rates = [p["detection_rate"] for p in pts]
        fps = [p["false_positives_per_frame"] for p in pts]
        # (from minNeighbors 1: at 0 every window is a box of support 1, which a hand detector's group at
        # its point outweighs in the arbitration, so the rate at 0 may be below the rate at 1)
        assert all(a >= b for a, b in zip(rates[1:], rates[2:])) and all(a >= b for a, b in zip(fps, fps[1:]))
    broken = load_cascade("palm")
    broken.stages[-1].threshold = math.inf
    res0 = E.evaluate(cell, [broken, *cascs[1:]], sizes=[(320, 240)], per_class=6, device=device, progress=False,
                      varied=False)
    assert res0["sizes"]["320x240"]["detection_rate"]["palm"]["hits"] == 0
    assert res0["sizes"]["320x240"]["confusion"]["palm"]["palm"] == 0
    E.plot_roc(res, tmp_path / "roc.png")
    assert cv2.imread(str(tmp_path / "roc.png")) is not None


def test_cli_eval_writes_json_and_roc_and_refuses_bad_input(tmp_path, capsys):
    from cellsim.cli import main
    out = tmp_path / "ev"
    assert main(["eval", "gesture", "--per-class", "1", "--size", "160x120", "--out", str(out)]) == 0
    r = json.loads((out / "eval.json").read_text())
    assert list(r["sizes"]) == ["160x120"] and (out / "roc.png").stat().st_size > 1000
    assert "160x120: 5 held-out frames" in capsys.readouterr().out
    assert main(["eval", "gesture", "--detectors", str(tmp_path)]) == 2
    assert "has no palm.cascade.json" in capsys.readouterr().err
    assert main(["eval", "gesture", "--size", "320by240"]) == 2
    assert "not WIDTHxHEIGHT" in capsys.readouterr().err


def test_operating_points_maximise_the_weakest_detector_within_the_frame_budget():
    """The choice over stored validation frames: of every combination, the one whose false positives (all
    detectors together) stay within 0.1 a frame at every size and whose weakest rate is highest; then the
    higher mean rate, fewer false positives, stricter points; the hand detectors scored together, their
    boxes arbitrated. No combination within budget: the strictest."""
    def frames(rows):
        """rows: (truth, {detector: raw windows}) -> stored frames"""
        names = ("palm", "fist", "face")
        cascs = [_C(n) for n in names]
        return [(E._frame_groups(cascs, _det({n: raw.get(n, []) for n in names}), t, E.NEIGHBOURS), t)
                for t, raw in rows]

    def on(box, n):
        return [(box[0] + d % 3, box[1] + d % 2, box[2], box[3]) for d in range(n)]
    P, F, X = (20, 20, 60, 60), (120, 20, 60, 60), (200, 150, 40, 40)
    base = [(("palm", P), {"palm": on(P, 6), "fist": on(P, 4)}),     # the fist fires on the palm
            (("palm", P), {"palm": on(P, 3)}),
            (("fist", F), {"fist": on(F, 5)}),
            (("fist", F), {"fist": on(F, 2)}),
            (("face", X), {"face": on(X, 4)}),
            (None, {"face": on((10, 150, 40, 40), 2)})]
    rows = base * 5
    got = E._choose({"a": frames(rows)}, ["palm", "fist", "face"], 0.1)
    pts = {n: v["min_neighbors"] for n, v in got.items()}
    # the fist finds its 2-window fists only at 1 or 0; at 1 its 4 windows on the palm have support 4, which
    # the palm's 6 beats only at the palm's 1 (6 / 2 = 3 at 2): the two points are chosen together. The face
    # hits at 3 or lower and fires on the background below 2: the stricter 3
    assert pts == {"palm": 1, "fist": 1, "face": 3}, got
    assert got["palm"]["validation_detection_rate"] == 1.0 and got["fist"]["validation_detection_rate"] == 1.0
    assert got["fist"]["arbitrated"] and not got["face"]["arbitrated"]
    assert got["face"]["validation_fp_per_frame"] == [0.0] and got["fist"]["validation_fp_per_frame"] == [0.0]
    # without the palm's box to win the arbitration the fist's windows on the palm are a false positive in a
    # sixth of the frames: the fist must run at 4 (above its 4 windows there), losing its 2-window fists
    rows = [(("palm", P), {"fist": on(P, 4)}), *base[1:]] * 5
    got = E._choose({"a": frames(rows)}, ["palm", "fist", "face"], 0.1)
    assert got["fist"]["min_neighbors"] == 4 and got["fist"]["validation_detection_rate"] == 0.5
    # nothing within budget (the face fires everywhere at every point): the strictest for all
    rows = [(t, {**raw, "face": on((10, 150, 40, 40), 30)}) for t, raw in rows]
    got = E._choose({"a": frames(rows)}, ["palm", "fist", "face"], 0.1)
    assert {v["min_neighbors"] for v in got.values()} == {max(E.NEIGHBOURS)}


def test_detect_takes_a_min_neighbors_per_detector(cell, device):
    from cellsim.apps.gesture.data import photo
    img = cv2.resize(photo("astronaut"), (400, 400))       # a size at which the face detector finds her face
    cascs = [load_cascade("palm"), load_cascade("face")]
    loose = E.detect(cell, cascs, img, scale_factor=1.18, min_neighbors=0, max_scales=12, device=device)
    mixed = E.detect(cell, cascs, img, scale_factor=1.18, min_neighbors={"palm": 0, "face": 50}, max_scales=12,
                     device=device)
    assert len(loose.boxes["face"]) > 0 and mixed.boxes["face"] == []
    assert mixed.boxes["palm"] == loose.boxes["palm"]


def test_grouping_by_summed_margins_keeps_the_classes_above_the_point():
    """By margin, a class of similar windows is scored by its windows' summed margins, kept above the point,
    and dropped inside a bigger class of higher score; the classes are OpenCV's either way."""
    from cellsim.apps.gesture.config import Point
    from cellsim.apps.gesture.detect import group, rect_classes
    a = [(10, 10, 40, 40), (11, 10, 40, 40), (12, 11, 41, 41)]          # three windows, margins 0.5 each
    b = [(100, 100, 30, 30)]                                            # one window, margin 2.0
    inner = [(106, 106, 18, 18), (107, 106, 18, 18)]                     # inside b, margins 0.25 each
    rects = a + b + inner
    margins = [0.5, 0.5, 0.5, 2.0, 0.25, 0.25]
    avg, cnt, score = rect_classes(rects, weights=margins)
    assert cnt == [3, 1, 2] and score == pytest.approx([1.5, 2.0, 0.5])
    boxes, sc = group(rects, margins, Point("margin", 1.0))
    assert boxes == [avg[0], avg[1]] and sc == pytest.approx([1.5, 2.0])
    boxes, sc = group(rects, margins, Point("margin", 0.0))             # the inner class is inside b, scored less
    assert boxes == [avg[0], avg[1]]
    assert group(rects, margins, Point("margin", 1.75))[0] == [avg[1]]
    # by count the same windows give OpenCV's answer: b (one window) goes at minNeighbors 1
    assert group(rects, margins, 1)[0] == group_rectangles(rects, 1) == [avg[0], avg[2]]


def test_support_and_arbitration_by_margins():
    """A box's support is its score over its detector's point, so that a palm run at a strict point and a
    fist at a loose one compare on one scale; by margin as by count."""
    from cellsim.apps.gesture.config import Point, as_point, operating_points
    from cellsim.apps.gesture.detect import arbitrate, support
    assert support(6.0, Point("margin", 2.0)) == 3.0 and support(6, 2) == 3.0 and support(6, 0) == 6.0
    box = (50, 50, 60, 60)
    ops = {"palm": Point("margin", 2.0), "fist": Point("margin", 1.0)}
    kept, scores = arbitrate({"palm": [box], "fist": [box]}, {"palm": [6.0], "fist": [4.0]}, ops, ("palm", "fist"))
    assert kept == {"palm": [], "fist": [box]} and scores["fist"] == [4.0]
    ops["fist"] = Point("margin", 2.0)
    kept, _ = arbitrate({"palm": [box], "fist": [box]}, {"palm": [6.0], "fist": [4.0]}, ops, ("palm", "fist"))
    assert kept == {"palm": [box], "fist": []}
    # the files' points: a margin point as the eval writes it, an old file's minNeighbors, or the default
    for p in (Point("margin", 0.75), Point("count", 4)):
        assert as_point(p.to_json()) == p
    a, b, c = _C("palm"), _C("fist"), _C("face")
    a.meta, b.meta = {"operating_point": {"by": "margin", "at": 0.75}}, {"min_neighbors": 4}
    assert operating_points([a, b, c]) == {"palm": Point("margin", 0.75), "fist": Point("count", 4),
                                           "face": Point("count", 3)}
    with pytest.raises(ValueError, match="'count' or 'margin'"):
        Point("votes", 1)
    # points by frame size: the size's own, else the nearest in pixels, else (no size) the smallest
    a.meta = {"operating_point": {"320x240": {"by": "margin", "at": 5.0}, "640x480": {"by": "margin", "at": 9.0}}}
    assert operating_points([a], (320, 240))["palm"].at == 5.0 and operating_points([a], (640, 480))["palm"].at == 9.0
    assert operating_points([a], (600, 400))["palm"].at == 9.0 and operating_points([a], (160, 120))["palm"].at == 5.0
    assert operating_points([a])["palm"].at == 5.0


def test_margin_points_give_the_false_positive_rates_asked():
    """The ROC's margin thresholds: above the k-th highest score of a detector's groups that match no object of
    its class, k = the false positives a frame asked times the frames."""
    box = (20, 20, 40, 40)
    recs = []
    for i in range(100):             # every frame: one false group of score i / 10; half hold a palm of score 9
        t = ("palm", box) if i % 2 else None
        cl = {"palm": ([(200, 200, 30, 30)] + ([box] if t else []), [1] + ([3] if t else []),
                       [i / 10] + ([9.0] if t else []), [])}
        recs.append((cl, t))
    pts = E.margin_points(recs, "palm", targets=(0.01, 0.05, 0.5))
    assert [p.at for p in pts] == pytest.approx([0.0, 4.9, 9.4, 9.8])
    assert all(p.by == "margin" for p in pts)


def test_the_detectors_pyramid_goes_with_their_points():
    """The pyramid a folder's points were chosen over is the one the app scans with (its files'
    ``meta.pyramid``); detectors chosen over different pyramids are refused by name."""
    from cellsim.apps.gesture.config import PYRAMID, pyramid_of
    from cellsim.errors import CellsimError
    a, b = _C("palm"), _C("fist")
    assert pyramid_of([a, b]) == PYRAMID == "area"              # files without one: the app's
    a.meta = b.meta = {"pyramid": "linear"}
    assert pyramid_of([a, b]) == "linear"
    b.meta = {}
    with pytest.raises(CellsimError, match="palm, fist.*different pyramids"):
        pyramid_of([a, b])
