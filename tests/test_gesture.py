"""Gesture recognition: the cascade evaluator against OpenCV and against its numpy reference."""
import cv2
import numpy as np
import pytest

from cellsim.apps.gesture.cascade import integrals, load_cascade
from cellsim.apps.gesture.detect import agreement, build_graph, detect, group_rectangles
from cellsim.errors import CellsimError


@pytest.fixture(scope="module")
def face():
    return load_cascade("haarcascade_frontalface_default")


@pytest.fixture(scope="module")
def astronaut():
    from skimage import data
    return cv2.resize(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY), (256, 256))


def test_opencv_face_cascade_through_our_evaluator_equals_cv2(cell, device, face, astronaut):
    """The same windows pass as in cv2.CascadeClassifier, so the same faces come out after grouping."""
    det = detect(cell, [face], astronaut, scale_factor=1.1, min_neighbors=3, device=device)
    cv = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    raw = {tuple(int(v) for v in r) for r in cv.detectMultiScale(astronaut, scaleFactor=1.1, minNeighbors=0)}
    assert set(det.raw[face.name]) == raw and len(raw) > 10
    grouped = [tuple(int(v) for v in r) for r in cv.detectMultiScale(astronaut, scaleFactor=1.1, minNeighbors=3)]
    assert sorted(det.boxes[face.name]) == sorted(grouped) and agreement(det.boxes[face.name], grouped) == 1.0
    assert sorted(group_rectangles(sorted(raw), 3)) == sorted(grouped)


def test_kernel_stages_equal_the_numpy_reference(cell, device, face, astronaut):
    det = detect(cell, [face], astronaut, scale_factor=1.25, min_neighbors=0, max_scales=2, device=device)
    from cellsim.runtime import run_functional
    g, plan, res = build_graph(cell, [face], astronaut, (256, 256), scale_factor=1.25, max_scales=2)
    out = run_functional(g, device).read(res)
    sc = plan.scales[1]
    img = cv2.resize(astronaut, sc.size, interpolation=cv2.INTER_LINEAR_EXACT)
    ii, sq = integrals(img)
    for t, tile in enumerate(plan.tiles[0]):
        if tile.scale != 1:
            continue
        ys, xs = np.mgrid[0:tile.th, 0:tile.tw]
        want = face.stages_passed(ii, sq, (tile.x0 + xs * sc.step).ravel(), (tile.y0 + ys * sc.step).ravel())
        o = plan.out_off[(0, t)]
        assert np.array_equal(out[o:o + tile.tw * tile.th], want)
    assert det.feature_evaluations > det.windows   # every window evaluates at least its first stage


def test_the_timed_detection_is_charged_the_measured_work(cell, pc, device, face, astronaut):
    from cellsim.sim import simulate, summarise
    det = detect(cell, [face], astronaut, scale_factor=1.2, device=device)
    steps = [s for t in det.graph.tasks if t.is_spe for s in t.plan.steps if s.op.name == "COMPUTE" and s.fn == 1]
    assert sum(s.units for s in steps) == det.feature_evaluations
    for m in (cell, pc):
        s = summarise(simulate(det.graph, m))
        assert s["ms_total"] > 0 and s["bound_by"]


def test_a_local_store_too_small_for_the_cascade_is_refused(cell, face):
    small = cell.with_overrides({"spe.local_store_bytes": 131072})
    with pytest.raises(CellsimError, match="LocalStore|does not fit"):
        build_graph(small, [face], None, (128, 128))


def test_bad_cascade_files_are_named(tmp_path):
    p = tmp_path / "x.xml"
    p.write_text("<opencv_storage><cascade><featureType>LBP</featureType></cascade></opencv_storage>")
    with pytest.raises(CellsimError, match="x.xml.*only HAAR"):
        load_cascade(str(p))
    p.write_text("not xml")
    with pytest.raises(CellsimError, match="not a readable OpenCV cascade"):
        load_cascade(str(p))
    with pytest.raises(CellsimError, match="no cascade 'nope'"):
        load_cascade("nope")
