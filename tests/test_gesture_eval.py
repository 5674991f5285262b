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


def test_frame_scores_count_hits_false_positives_and_the_decision():
    class C:
        def __init__(self, name):
            self.name = name
    cascs = [C("palm"), C("fist"), C("vsign"), C("face")]
    box = (100, 60, 60, 60)
    on = [(100 + d, 60 + d, 60, 60) for d in (0, 1, 2, 1, 0)]        # five windows on the object
    raw = {"palm": on, "fist": on[:4] + [(10, 10, 30, 30)] * 5, "vsign": [], "face": [(200, 150, 40, 40)] * 4}
    scores, decided = E._frame_scores(cascs, _det(raw), ("palm", box), (0, 3))
    # minNeighbors 3: palm hits (5 > 3); fist's 4 windows on the palm are one false positive, its 5 elsewhere
    # another; the face's 4 windows a third; at 0 every raw window counts
    assert scores["palm"] == [(True, 0), (True, 0)]
    assert scores["fist"] == [(False, 9), (False, 2)]
    assert scores["vsign"] == [(False, 0), (False, 0)] and scores["face"] == [(False, 4), (False, 1)]
    assert decided == "palm"                     # 5 grouped windows against fist's 4
    raw["palm"] = on[:3]
    assert E._frame_scores(cascs, _det(raw), ("palm", box), (3,))[1] == "fist"   # now a wrong command
    assert E._frame_scores(cascs, _det({n: [] for n in raw}), ("palm", box), (3,))[1] == "none"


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
        assert all(a >= b for a, b in zip(rates, rates[1:])) and all(a >= b for a, b in zip(fps, fps[1:]))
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


def test_operating_points_maximise_the_weakest_detector_within_the_frame_budget(monkeypatch):
    """The choice reads the validation ROCs: of every combination, the one whose false positives (all
    detectors together) stay within 0.1 a frame at every size and whose weakest rate is highest; then the
    higher mean rate, fewer false positives, stricter points. No combination within budget: the strictest."""
    class C:
        def __init__(self, name):
            self.name, self.meta = name, {}

    def roc(rates, fps):
        return [{"min_neighbors": m, "detection_rate": r, "false_positives_per_frame": f}
                for m, r, f in zip(E.NEIGHBOURS, rates, fps)]
    k = len(E.NEIGHBOURS)
    falling = [1.0 - 0.05 * i for i in range(k)]
    palm_a = roc(falling, [0.2, 0.05, 0.02, 0.01] + [0.0] * (k - 4))
    palm_b = roc(falling, [0.2, 0.05, 0.03, 0.02] + [0.0] * (k - 4))     # the second size is stricter
    fist = roc(falling, [0.3, 0.06] + [0.0] * (k - 2))
    flat = roc([0.97] * k, [0.0] * k)                                      # all equal: the strictest
    fake = {"sizes": {"320x240": {"roc": {"palm": palm_a, "fist": fist, "vsign": flat}},
                      "640x480": {"roc": {"palm": palm_b, "fist": fist, "vsign": flat}}}}
    monkeypatch.setattr(E, "evaluate", lambda *a, **kw: fake)
    got = E.choose_operating_points(None, [C("palm"), C("fist"), C("vsign")])
    # palm 1 + fist 1 is 0.11 a frame: over. palm 1 + fist 2 (0.95, 0.90; 0.05 a frame) and palm 2 +
    # fist 1 (0.90, 0.95; 0.09) tie on the weakest and the mean; fewer false positives decide.
    assert {n: v["min_neighbors"] for n, v in got.items()} == {"palm": 1, "fist": 2, "vsign": max(E.NEIGHBOURS)}
    assert got["palm"]["validation_fp_per_frame"] == [0.05, 0.05] and got["fist"]["validation_detection_rate"] == 0.9
    never = roc(falling, [1.0] * k)
    fake["sizes"]["320x240"]["roc"]["vsign"] = fake["sizes"]["640x480"]["roc"]["vsign"] = never
    got = E.choose_operating_points(None, [C("palm"), C("fist"), C("vsign")])
    assert {v["min_neighbors"] for v in got.values()} == {max(E.NEIGHBOURS)}


def test_detect_takes_a_min_neighbors_per_detector(cell, device):
    from cellsim.apps.gesture.data import photo
    img = cv2.resize(photo("astronaut"), (320, 320))
    cascs = [load_cascade("palm"), load_cascade("face")]
    loose = E.detect(cell, cascs, img, scale_factor=1.18, min_neighbors=0, max_scales=12, device=device)
    mixed = E.detect(cell, cascs, img, scale_factor=1.18, min_neighbors={"palm": 0, "face": 50}, max_scales=12,
                     device=device)
    assert len(loose.boxes["face"]) > 3 and mixed.boxes["face"] == []
    assert mixed.boxes["palm"] == loose.boxes["palm"]
