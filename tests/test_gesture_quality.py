"""The shipped detectors' quality, held to floors a little under what they measure, so that a worse
detector (or a broken evaluator, grouping or decision) fails here; and the built-in clips' commands."""
import pytest

from cellsim.apps.gesture.app import detectors, run
from cellsim.apps.gesture.evaluate import evaluate

# Held out at 320 x 240, 50 frames a class and 50 empty, seed 11, the plain renders the shipped detectors
# were trained for, minNeighbors 3. Measured on the shipped detectors (2026-12-23): palm 0.78, fist 0.80,
# V sign 0.64, face 0.84, 0.168 false positives a frame (docs/GESTURE.md gives the 100-a-class figures).
# The floors are about one standard error (0.06 to 0.07 at 50) under them.
FLOORS = {"palm": 0.70, "fist": 0.72, "vsign": 0.56, "face": 0.76}
FP_CEILING = 0.25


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
                   "MakeHuman bodies, varied renders): it issues stop and select but not play "
                   "(docs/GESTURE.md); strict, so a detector that fixes it makes this fail until unmarked")
def test_the_held_out_clip_issues_the_scripted_commands(cell):
    q = run(cell, held_out=True, quality=False, progress=False, compare=[])["quality"]
    assert q["commands_expected"] == ["stop", "select", "play"]
    assert [c["command"] for c in q["commands"]] == q["commands_expected"]
