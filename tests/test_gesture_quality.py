"""The shipped detectors' quality, held to floors a little under what they measure, so that a worse
detector (or a broken evaluator, grouping, arbitration or decision) fails here; and the built-in clips'
commands."""
import pytest

from cellsim.apps.gesture.app import detectors, run
from cellsim.apps.gesture.config import operating_points
from cellsim.apps.gesture.evaluate import evaluate

# The shipped detectors (apps/gesture/detectors: trained on seven MakeHuman bodies' hands with forearm,
# lighting and clutter, their negatives mined from 94 photographs; the V sign's stages up to 80 weak
# classifiers), on the varied held-out set (the three held-out bodies), 320 x 240, 50 frames a class and 50
# empty, seed 11, scanned over scales made by area averaging on the SPEs, at their operating points for
# 320 x 240 (groups scored by their windows' summed stage margins, chosen on 300 validation frames a class),
# the hand boxes arbitrated. Measured (2026-12-25, round thirteen): palm 0.78, fist 0.92, V sign 0.92, face
# 0.88, 0.068 false positives a frame, all four together (docs/GESTURE.md gives the 100- and 300-a-class
# figures at both sizes; on 300 a class the palm is 0.89). The floors are about one standard error (0.04 to
# 0.06 at 50) under them. Round twelve's set measured 0.78, 0.94, 0.88 and 0.92 at 0.076; round eleven's
# 0.84, 0.88, 0.88 and 0.92 at 0.112; round ten's 0.76, 0.88, 0.92 and 0.86 at 0.104; scored by count, as
# before round ten, the palm measured 0.60.
FLOORS = {"palm": 0.72, "fist": 0.86, "vsign": 0.86, "face": 0.82}
FP_CEILING = 0.12


@pytest.fixture(scope="module")
def held_out(cell, device):
    cascs = detectors()
    r = evaluate(cell, cascs, sizes=[(320, 240)], per_class=50, seed=11, device=device, progress=False,
                 varied=True)
    ops = operating_points(cascs, (320, 240))                       # the files' points for 320 x 240, by margins
    assert r["operating_points"]["320x240"] == {n: p.to_json() for n, p in ops.items()} != {n: 3 for n in FLOORS}
    assert {p.by for p in ops.values()} == {"margin"} and ops != operating_points(cascs, (640, 480))
    assert r["pyramid"] == "area"                                   # the scales the points were chosen over
    return r["sizes"]["320x240"]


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


@pytest.mark.parametrize("camera_sim", [False, True])
def test_the_held_out_clip_issues_the_scripted_commands(cell, camera_sim):
    """Another photograph, face and order, the held-out bodies' hands: the commands the script holds."""
    q = run(cell, held_out=True, camera_sim=camera_sim, quality=False, progress=False, compare=[])["quality"]
    assert q["commands_expected"] == ["stop", "select", "play"]
    assert [c["command"] for c in q["commands"]] == q["commands_expected"] and q["commands_correct"]
