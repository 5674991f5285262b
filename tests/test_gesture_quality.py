"""The shipped detectors' quality, held to floors a little under what they measure, so that a worse
detector (or a broken evaluator, grouping or decision) fails here; and the built-in clips' commands."""
import pytest

from cellsim.apps.gesture.app import detectors, run
from cellsim.apps.gesture.evaluate import evaluate

# Held out at 320 x 240, 50 frames a class and 50 empty, seed 11, the plain renders the shipped detectors
# were trained for, minNeighbors 3, over the 11 held-out photographs (mvtb-images' 7 among them). Measured
# on the shipped detectors (2026-12-24): palm 0.88, fist 0.78, V sign 0.56, face 0.84, 0.34 false
# positives a frame (over the 4 held-out photographs before mvtb: 0.78, 0.80, 0.64, 0.84 and 0.168;
# docs/GESTURE.md gives the 100-a-class figures). The floors are about one standard error (0.05 to 0.07
# at 50) under them.
FLOORS = {"palm": 0.80, "fist": 0.70, "vsign": 0.48, "face": 0.76}
FP_CEILING = 0.42


@pytest.fixture(scope="module")
def held_out(cell, device):
    return evaluate(cell, detectors(), sizes=[(320, 240)], per_class=50, seed=11, device=device,
                    progress=False, varied=False)["sizes"]["320x240"]


def test_every_shipped_detector_holds_its_held_out_rate(held_out):
    got = {n: d["rate"] for n, d in held_out["detection_rate"].items()}
    assert all(got[n] >= FLOORS[n] for n in FLOORS), (got, FLOORS)


def test_the_shipped_detectors_false_positives_stay_under_their_ceiling(held_out):
    assert held_out["false_positives_per_frame"] <= FP_CEILING, held_out["false_positives_per_frame"]


def test_a_hand_seen_is_mostly_decided_as_its_own_shape(held_out):
    """The confusion table's diagonal: a fist seen as a palm is a wrong command."""
    for shape, row in held_out["confusion"].items():
        wrong = sum(v for k, v in row.items() if k not in (shape, "none"))
        assert row[shape] >= 3 * max(1, wrong), (shape, row)


@pytest.mark.parametrize("camera_sim", [False, True])
def test_the_demo_clip_issues_the_scripted_commands(cell, camera_sim):
    q = run(cell, camera_sim=camera_sim, quality=False, progress=False, compare=[])["quality"]
    assert q["commands_expected"] == ["select", "play", "stop"]
    assert [c["command"] for c in q["commands"]] == q["commands_expected"] and q["commands_correct"]


@pytest.mark.xfail(strict=True, reason="the shipped detectors miss the held-out clip's V sign (held-out "
                   "MakeHuman bodies, varied renders): it issues stop, stop again (the fist lost for 4 frames) "
                   "and select, but not play (docs/GESTURE.md); strict, so a detector that fixes it makes this "
                   "fail until unmarked")
def test_the_held_out_clip_issues_the_scripted_commands(cell):
    q = run(cell, held_out=True, quality=False, progress=False, compare=[])["quality"]
    assert q["commands_expected"] == ["stop", "select", "play"]
    assert [c["command"] for c in q["commands"]] == q["commands_expected"]


# The varied detectors (apps/gesture/detectors-varied: trained on seven MakeHuman bodies' hands with forearm,
# lighting and clutter, negatives mined from 47 photographs), on the varied held-out set (the three held-out
# bodies) at their chosen operating points, 50 a class, seed 11. Measured (2026-12-24): palm 0.46, fist 0.48,
# V sign 0.66, face 0.88, 0.076 false positives a frame, all four together. The shipped detectors score 0.13
# to 0.28 on these hands (docs/GESTURE.md).
VARIED_FLOORS = {"palm": 0.38, "fist": 0.40, "vsign": 0.58, "face": 0.80}
VARIED_FP_CEILING = 0.15


def test_the_varied_detectors_hold_their_rates_on_held_out_bodies_within_the_frame_budget(cell, device):
    from pathlib import Path

    from cellsim.apps.gesture.cascade import load_cascade
    from cellsim.apps.gesture.config import operating_points
    d = Path(__file__).parent.parent / "apps" / "gesture" / "detectors-varied"
    cascs = [load_cascade(d / f"{n}.cascade.json") for n in ("palm", "fist", "vsign", "face")]
    r = evaluate(cell, cascs, sizes=[(320, 240)], per_class=50, seed=11, device=device, progress=False,
                 varied=True)
    assert r["min_neighbors"] == operating_points(cascs) != {n: 3 for n in VARIED_FLOORS}
    s = r["sizes"]["320x240"]
    got = {n: d["rate"] for n, d in s["detection_rate"].items()}
    assert all(got[n] >= VARIED_FLOORS[n] for n in VARIED_FLOORS), (got, VARIED_FLOORS)
    assert s["false_positives_per_frame"] <= VARIED_FP_CEILING, s["false_positives_per_frame"]
