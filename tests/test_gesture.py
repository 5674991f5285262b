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
        want, marg = face.stages_passed(ii, sq, (tile.x0 + xs * sc.step).ravel(), (tile.y0 + ys * sc.step).ravel(),
                                        with_margins=True)
        o = plan.out_off[(0, t)]
        n = tile.tw * tile.th
        assert np.array_equal(out[o:o + n], want)
        # after the stage bytes (padded to 16), each window's summed stage margins (0 where not detected)
        got = out[o + -(-n // 16) * 16:][:4 * n].view(np.float32)
        np.testing.assert_allclose(got, marg, rtol=1e-5, atol=1e-4)
    assert det.feature_evaluations > det.windows   # every window evaluates at least its first stage
    # the whole scan: each detected window's summed margins in detect()'s answer equal the reference's
    full = detect(cell, [face], astronaut, scale_factor=1.1, min_neighbors=0, device=device)
    hits, got = full.hits[face.name], np.array(full.margins[face.name])
    assert len(hits) == len(got) > 10 and (got > 0).all()
    want = np.zeros_like(got)
    for si in {h[0] for h in hits}:
        sc = full.plan.scales[si]
        img = cv2.resize(astronaut, sc.size, interpolation=cv2.INTER_LINEAR_EXACT) if si else astronaut
        k = [i for i, h in enumerate(hits) if h[0] == si]
        passed, marg = face.stages_passed(*integrals(img), [hits[i][1] for i in k], [hits[i][2] for i in k],
                                          with_margins=True)
        assert (passed == len(face.stages)).all()
        want[k] = marg
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_the_timed_detection_is_charged_the_measured_work(cell, pc, device, face, astronaut):
    from cellsim.sim import simulate, summarise
    det = detect(cell, [face], astronaut, scale_factor=1.2, device=device)
    steps = [s for t in det.graph.tasks if t.is_spe for s in t.plan.steps if s.op.name == "COMPUTE" and s.fn == 1]
    charged = sum(s.units for s in steps)
    assert charged == sum(det.units.values())
    # a vector of four windows works while any lane is alive: between a quarter of the windows' work and all
    assert det.feature_evaluations / 4 <= charged <= det.feature_evaluations
    for m in (cell, pc):
        s = summarise(simulate(det.graph, m))
        assert s["ms_total"] > 0 and s["bound_by"]


def test_a_local_store_too_small_for_the_cascade_is_refused(cell, face):
    small = cell.with_overrides({"spe.local_store_bytes": 131072})
    with pytest.raises(CellsimError, match=r"detector 'haarcascade_frontalface_default': its cascade \(\d+ B\) "
                                           r"and two buffers of the smallest tile .* do not fit"):
        build_graph(small, [face], None, (128, 128))


def test_a_band_of_tiles_of_different_sides_fits_where_each_tile_does(cell, device):
    """At 128 KB the shipped detectors get smaller tiles at the fine scales (2 positions apart) than at the
    coarse ones, and an SPE's band spans both. Its two buffers are slots sized by its largest tile, so it
    fits (it overflowed when each of a tile's four buffers took the largest over the band), and the windows
    it finds, with their margins, are those found at 256 KB with every tile at its largest side."""
    from cellsim.apps.gesture.app import SCALE_FACTOR, SCALES, demo_clip, detectors
    small = cell.with_overrides({"spe.local_store_bytes": 131072})
    frames, truth = demo_clip()
    assert ("palm", (98, 69, 72, 72)) in truth[20]
    gray = cv2.cvtColor(frames[20], cv2.COLOR_RGB2GRAY)       # a palm: windows for the comparison to see
    kw = dict(scale_factor=SCALE_FACTOR, max_scales=SCALES, min_neighbors=0, device=device, pyramid="area")
    got, want = detect(small, detectors(), gray, **kw), detect(cell, detectors(), gray, **kw)
    mixed = [t for t in got.graph.tasks if ".band" in t.name
             and len({(tl.tw, tl.th) for tl in _band_tiles(got.plan, t.name)}) > 1
             and len({tl.scale for tl in _band_tiles(got.plan, t.name)}) > 1]
    assert mixed, "no band spans scales of different tile sides: the test no longer covers the case"
    assert max(t.plan.ls.used for t in got.graph.tasks if t.is_spe) <= 131072
    assert sum(len(v) for v in want.hits.values()) > 0
    for name in want.hits:
        assert sorted(got.hits[name]) == sorted(want.hits[name]), name
        mine = dict(zip(map(tuple, got.hits[name]), got.margins[name]))
        np.testing.assert_allclose([mine[tuple(h)] for h in want.hits[name]], want.margins[name], rtol=1e-6)


def _band_tiles(plan, task):
    """The tiles of detection task ``task`` (``NAME#D.bandB``): its detector's, by the graph's band cuts."""
    d = int(task.split("#")[1].split(".")[0])
    return [plan.tiles[d][t] for (dd, t), (p, _) in plan.steps.items() if dd == d and p.task == task]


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


def test_training_a_small_joint_haar_cascade(cell, device, tmp_path):
    """Real AdaBoost with joint features: a 2-stage palm detector from 150 rendered hands keeps nearly all
    of them, rejects most held-out negatives, round-trips through its file and runs on the runtime."""
    from cellsim.apps.gesture import train as T
    from cellsim.apps.gesture.cascade import Cascade
    from cellsim.apps.gesture.data import negatives, positives
    rng = np.random.default_rng(0)
    pos = positives("palm", 150)
    c = T.train_cascade("palm", pos, lambda casc, n: T.mine_negatives(cell, casc, n, rng, device), stages=2,
                        pool=600, n_neg=300)
    assert len(c.stages) == 2 and any(len(w.features) > 1 for s in c.stages for w in s.weak)
    p = tmp_path / "palm.cascade.json"
    c.save(p)
    c2 = load_cascade(str(p))
    assert isinstance(c2, Cascade) and c2.pack().tolist() == c.pack().tolist()
    tpr = T.stage_accept(c2, pos).mean()
    fpr = T.stage_accept(c2, negatives(300, "test", 5)).mean()
    assert tpr > 0.97 and fpr < 0.35, (tpr, fpr)
    img = np.zeros((96, 96), np.uint8)
    img[:] = negatives(1, "test", 6)[0].repeat(4, 0).repeat(4, 1)
    img[24:72, 24:72] = cv2.resize(pos[0], (48, 48))
    det = detect(cell, [c2], img, scale_factor=1.2, min_neighbors=0, device=device)
    assert any(abs(x - 24) <= 8 and abs(w - 48) <= 14 for x, y, w, h in det.raw["palm"])


def test_group_rectangles_follows_opencv(face):
    rects = [(10, 10, 40, 40), (11, 10, 40, 40), (12, 11, 41, 41), (100, 100, 30, 30)]
    got = group_rectangles(rects, 2)
    cv, _ = cv2.groupRectangles([list(r) for r in rects], 2, 0.2)
    assert sorted(got) == sorted(tuple(int(v) for v in r) for r in cv)


def test_run_gesture_takes_other_detectors(tmp_path):
    """``--detectors DIR`` runs the app on another folder's four detectors at their files' points (the first
    detectors carry none: minNeighbors 3), and the report says which."""
    import json
    from pathlib import Path
    from cellsim.cli import main
    plain = Path(__file__).parent.parent / "apps" / "gesture" / "detectors-plain"
    rep = tmp_path / "g.json"
    assert main(["run", "gesture", "--frames", "3", "--no-quality", "--compare", "none", "--detectors", str(plain),
                 "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    assert r["config"]["detectors"] == str(plain) and r["config"]["operating_points"] == dict.fromkeys(
        ("palm", "fist", "vsign", "face"), 3)
    assert main(["run", "gesture", "--frames", "3", "--no-quality", "--compare", "none", "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    from cellsim.apps.gesture.app import detectors
    from cellsim.apps.gesture.config import operating_points
    assert r["config"]["detectors"].startswith("built-in")
    assert r["config"]["operating_points"] == {n: p.to_json()                     # the points chosen at its size
                                               for n, p in operating_points(detectors(), (320, 240)).items()}
    assert r["config"]["operating_points"]["vsign"]["by"] == "margin"


def test_run_gesture_report_video_and_commands(tmp_path, capsys):
    """The built-in clip end to end: the report's schema and figures, the annotated video."""
    import json
    from cellsim.cli import main
    rep, vid = tmp_path / "g.json", tmp_path / "g.mp4"
    assert main(["run", "gesture", "--frames", "40", "--report", str(rep), "--video-out", str(vid)]) == 0
    r = json.loads(rep.read_text())
    assert r["app"] == "gesture" and r["workload"]["scales"] == 12
    assert r["workload"]["detectors"] == ["palm", "fist", "vsign", "face"] and r["workload"]["frame"] == [320, 240]
    assert r["workload"]["windows_per_frame"] > 1e5
    q = r["quality"]
    assert set(q["detection_rate"]) == {"palm", "fist", "vsign", "face"} and q["false_positives_per_frame"] >= 0
    assert q["opencv_agreement"] > 0.9
    for name in ("cell-be", "opteron280x2"):
        assert r["simulated"][name]["ms_per_frame"] > 0 and r["simulated"][name]["bound_by"]
    assert r["host"]["ms_per_frame"] > 0
    cap = cv2.VideoCapture(str(vid))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 40
    assert main(["run", "gesture", "--input", str(tmp_path / "missing.mp4"), "--no-quality"]) == 2
    assert "missing.mp4: no such file" in capsys.readouterr().err
    (tmp_path / "junk.mp4").write_bytes(b"\x00junk" * 100)
    assert main(["run", "gesture", "--input", str(tmp_path / "junk.mp4"), "--no-quality"]) == 2
    assert "not a video OpenCV can open" in capsys.readouterr().err


def test_cli_detect_prints_boxes(tmp_path, capsys, astronaut):
    import json
    from cellsim.cli import main
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), astronaut)
    assert main(["detect", "--cascade", "haarcascade_frontalface_default", "--image", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    cv = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    want = [list(map(int, b)) for b in cv.detectMultiScale(astronaut, scaleFactor=1.1, minNeighbors=3)]
    assert sorted(out["detections"]) == sorted(want) and out["simulated_ms"]["cell-be"] > 0
    assert out["operating_point"] == 3 and len(out["scores"]) == len(want)
    assert main(["detect", "--cascade", "palm", "--image", str(tmp_path / "none.png")]) == 2
    # by summed margins: a threshold of 0 keeps a box on every class; the OpenCV cascade has no chosen point
    assert main(["detect", "--cascade", "haarcascade_frontalface_default", "--image", str(p), "--json",
                 "--min-margin", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["operating_point"] == {"by": "margin", "at": 0.0} and len(out["detections"]) >= len(want)
    assert min(out["scores"]) > 0
    assert main(["detect", "--cascade", "haarcascade_frontalface_default", "--image", str(p), "--chosen"]) == 2
    assert "carries no chosen point" in capsys.readouterr().err
    assert main(["detect", "--cascade", "palm", "--image", str(p), "--chosen", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["operating_point"]["by"] == "margin" and out["operating_point"]["at"] > 0


def test_a_cascade_changed_in_place_gets_a_fresh_graph(cell, device, face, astronaut):
    """Training appends stages to the cascade it mines with; a detection graph cached for the cascade as it
    was must not be reused (it holds the old packed cascade, so its windows would never pass the new count,
    and mining would find nothing)."""
    import copy
    import math
    c = copy.deepcopy(face)
    c.stages = c.stages[:3]
    first = detect(cell, [c], astronaut, scale_factor=1.25, min_neighbors=0, device=device)
    assert len(first.raw[c.name]) > 20
    c.stages.append(copy.deepcopy(face.stages[3]))
    again = detect(cell, [c], astronaut, scale_factor=1.25, min_neighbors=0, device=device)
    fresh = detect(cell, [copy.deepcopy(c)], astronaut, scale_factor=1.25, min_neighbors=0, device=device)
    assert sorted(again.raw[c.name]) == sorted(fresh.raw[c.name]) and len(again.raw[c.name]) > 0
    c.stages[-1].threshold = math.inf
    assert detect(cell, [c], astronaut, scale_factor=1.25, min_neighbors=0, device=device).raw[c.name] == []


@pytest.mark.parametrize("size", [(333, 251), (320, 240), (640, 480)])
def test_the_host_build_passes_the_same_stages_as_the_spu_program(cell, device, face, size):
    """The host build of kernels/haar.cl (eight windows a vector, then four; one-pass integrals) gives every
    window the stages the SPU program gives it: OpenCV's face cascade (three-rectangle features, 25 stages)
    and the shipped Joint Haar detectors (several features a weak classifier), step 2 and step 1 scales,
    tiles whose width is not a multiple of 8. The frame is the demo clip's with a fist and a face in it, and
    a held-out LFW face at 72 pixels (the corner face, a 25-pixel crop shown at 56, is not one the shipped
    face detector finds), so that windows pass deep into every cascade."""
    from cellsim.apps.gesture.app import SCALE_FACTOR, SCALES, demo_clip, detectors
    from cellsim.apps.gesture.data import faces
    from cellsim.apps.gesture.detect import _windows, cached_graph, fill
    from cellsim.runtime import run_functional
    gray = cv2.cvtColor(demo_clip()[0][85], cv2.COLOR_RGB2GRAY)
    gray[150:222, 10:82] = cv2.resize(faces("test", per_face=1)[1], (72, 72), interpolation=cv2.INTER_CUBIC)
    gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    cascs = [face, *detectors()]
    g, plan, res = cached_graph(cell, cascs, size, scale_factor=SCALE_FACTOR, min_size=None, max_size=None,
                                max_scales=SCALES)
    fill(g, plan, gray)
    spu = run_functional(g, device, variant="spu")
    host = run_functional(g, device, variant="host")
    assert (spu.variant, host.variant) == ("spu", "host")
    # the windows' bytes (a tile's result is padded to 16 bytes; the padding is whatever the local store held)
    ws = [_windows(plan, d) for d in range(len(cascs))]
    at = [w.at for w in ws]
    a, b = spu.read(res), host.read(res)
    for d, c in enumerate(cascs):
        assert np.array_equal(a[at[d]], b[at[d]]), c.name
        assert a[at[d]].max() >= 0.75 * len(c.stages), c.name              # deep windows were exercised
        # and the same summed margins, window by window (the same float operations in the same order)
        ma, mb = a.view(np.float32)[ws[d].mat], b.view(np.float32)[ws[d].mat]
        np.testing.assert_allclose(ma, mb, rtol=1e-6, atol=1e-6, err_msg=c.name)
        assert (ma > 0).sum() == (a[at[d]] == len(c.stages)).sum(), c.name
    assert a[at[0]].max() == len(face.stages)                              # faces pass all 25 stages
    assert {t.tw % 8 for d in plan.tiles for t in plan.tiles[d]} - {0}    # ragged tiles were exercised


@pytest.mark.parametrize("variant", ["spu", "host"])
def test_detection_does_not_depend_on_the_work_group_size(cell, device, face, variant):
    """Every window passes the same stages with 1, 3, 4, 7 or 16 work-items an SPE: the integral pass copies
    its tile's 8-int descriptor with a strided loop (it was copied by the first 8 work-items only, so fewer
    than 8 left it unwritten, and the run crashed). Two work-items crash PoCL 3.0-rc2 in every SPE kernel
    (the matcher's too), so two is not tried."""
    from cellsim.apps.gesture.app import SCALE_FACTOR, detectors, scene
    from cellsim.apps.gesture.detect import _windows, cached_graph, fill
    from cellsim.runtime import run_functional
    gray = cv2.cvtColor(scene(160, 120), cv2.COLOR_RGB2GRAY)
    cascs = [face, detectors()[0]]
    g, plan, res = cached_graph(cell, cascs, (160, 120), scale_factor=SCALE_FACTOR, min_size=None, max_size=None,
                                max_scales=4)
    fill(g, plan, gray)
    at = [_windows(plan, d).at for d in range(len(cascs))]
    runs = [run_functional(g, device, variant=variant, work_items=n).read(res) for n in (16, 7, 4, 3, 1)]
    for d in range(len(cascs)):
        assert runs[0][at[d]].max() > 2
        for r in runs[1:]:
            assert np.array_equal(r[at[d]], runs[0][at[d]])


def test_detect_counts_the_work_tile_by_tile(cell, device):
    """detect()'s vectorised bookkeeping equals the per-tile formulas: the kernel's four-lane group work
    charged to each tile, the windows' feature evaluations, and the windows that passed every stage."""
    from cellsim.apps.gesture.app import SCALE_FACTOR, SCALES, detectors, scene
    from cellsim.apps.gesture.detect import cached_graph, feature_evals, group_evals
    from cellsim.runtime import run_functional
    gray = cv2.cvtColor(scene(320, 240), cv2.COLOR_RGB2GRAY)
    cascs = detectors()
    det = detect(cell, cascs, gray, scale_factor=SCALE_FACTOR, max_scales=SCALES, min_neighbors=0, device=device)
    _, _, res = cached_graph(cell, cascs, (320, 240), scale_factor=SCALE_FACTOR, min_size=None, max_size=None,
                             max_scales=SCALES)
    out = run_functional(det.graph, device).read(res)      # the same graph and frame, the SPU build
    evals = 0
    for d, c in enumerate(cascs):
        raw = []
        for t, tl in enumerate(det.plan.tiles[d]):
            o = det.plan.out_off[(d, t)]
            passed = out[o:o + tl.tw * tl.th]
            assert det.units[(d, t)] == group_evals(c, passed, tl.tw)
            evals += feature_evals(c, passed)
            sc = det.plan.scales[tl.scale]
            for k in np.nonzero(passed == len(c.stages))[0]:
                x, y = tl.x0 + (k % tl.tw) * sc.step, tl.y0 + (k // tl.tw) * sc.step
                raw.append((int(round(x * sc.factor)), int(round(y * sc.factor)), *sc.window))
        assert det.raw[c.name] == raw and det.boxes[c.name] == raw
    assert det.feature_evaluations == evals and det.variant == "host"


def test_the_photographs_split_into_training_and_held_out_sets_that_share_none():
    """Every named photograph loads, the mvtb-images and mvtb-data scenes among them, and no held-out
    photograph is a training photograph under another name or at another size: the held-out false
    positives are measured on backgrounds the mining never saw. (mvtb's stereo pairs are far apart at
    32 x 32, 27 to 37 grey levels; a pair is still kept on one side.)"""
    import hashlib

    from cellsim.apps.gesture import data
    assert not set(data.TRAIN_PHOTOS) & set(data.TEST_PHOTOS)
    mvtb = [n for n in data.TRAIN_PHOTOS + data.TEST_PHOTOS if n.startswith("mvtb:")]
    assert len(mvtb) >= 30, len(mvtb)
    assert len([n for n in data.TRAIN_PHOTOS if n.startswith("mvtbdata:")]) >= 29     # mvtb-data's scenes
    digest, small = {}, {}
    for n in data.TRAIN_PHOTOS + data.TEST_PHOTOS:
        img = data.photo(n)
        assert img.dtype == np.uint8 and img.ndim == 2 and min(img.shape) >= 2 * data.WIN, n
        assert max(img.shape) <= max(data.MVTB_SIDE, 1411), n        # mvtb's large scenes are shrunk
        digest[n] = hashlib.sha1(img.tobytes()).hexdigest()
        small[n] = cv2.resize(img, (32, 32), interpolation=cv2.INTER_AREA).astype(np.float32)
    assert not {digest[n] for n in data.TRAIN_PHOTOS} & {digest[n] for n in data.TEST_PHOTOS}
    for t in data.TEST_PHOTOS:       # the same scene resized or re-encoded differs by a few grey levels at 32 x 32
        nearest = min(float(np.abs(small[t] - small[n]).mean()) for n in data.TRAIN_PHOTOS)
        assert nearest > 8.0, (t, nearest)


def test_a_missing_photograph_is_named():
    from cellsim.apps.gesture import data
    with pytest.raises(CellsimError, match="mvtb:no-such.png"):
        data._load("mvtb:no-such.png")
    with pytest.raises(CellsimError, match=r"'mvtbdata:campus/no-such.png': .*mvtbdata/images/campus/no-such.png"):
        data._load("mvtbdata:campus/no-such.png")
    # a video's frame past its end (the traffic video has 351) is named with the frame
    with pytest.raises(CellsimError, match="traffic_sequence.mpg#351.*with a frame 351"):
        data._load("mvtb:traffic_sequence.mpg#351")
    last = data._load("mvtb:traffic_sequence.mpg#350")
    assert last.ndim == 3 and last.shape[2] == 3 and last.std() > 10     # a real frame, not a blank one


def test_scales_made_by_area_are_made_on_the_spes_and_timed_as_what_ran(cell, device):
    """``pyramid="area"`` scans scales made by area averaging (as the training windows are), not OpenCV's
    bilinear taps: the SPEs make them, a band of rows each, with host.cl fn 29 and 30 run in their local
    stores, and the scaled images the detection then reads are ``area_resize``'s exactly (the kernels'
    bytes, not a copy: the functional run fills only the frame). The timed graph charges those steps, with
    the units they count; the PPE only pads the frame. It is the app's; OpenCV's pyramid stays the default
    of ``detect`` (OpenCV's cascades give detectMultiScale's boxes)."""
    from cellsim.apps.gesture.app import PYRAMID, SCALE_FACTOR, SCALES, detectors, pyramid_of, scene
    from cellsim.apps.gesture.detect import area_resize, pyramid_level
    from cellsim.runtime import run_functional
    assert PYRAMID == "area" and pyramid_of(detectors()) == "area"
    for size in ((320, 240), (333, 251)):
        gray = cv2.resize(cv2.cvtColor(scene(320, 240), cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA)
        det = detect(cell, detectors(), gray, scale_factor=SCALE_FACTOR, max_scales=SCALES, min_neighbors=0,
                     device=device, pyramid="area")
        plan = det.plan
        assert plan.pyramid == "area" and len(plan.scales) == SCALES
        res = run_functional(det.graph, device)
        for si in range(1, SCALES):
            sc = plan.scales[si]
            img = res.read(plan.levels[si]).reshape(-1, plan.strides[si])[:sc.size[1], :sc.size[0]]
            assert np.array_equal(img, area_resize(gray, *sc.size)), (size, si)
        assert not np.array_equal(img, pyramid_level(gray, sc.size, "linear"))
        ppe = next(t for t in det.graph.tasks if t.name == "pyramid")
        assert [c.kernel for c in ppe.calls] == ["stream"]
        tasks = [t for t in det.graph.tasks if t.name.startswith("pyramid.spe")]
        assert len(tasks) == cell.spe.count and {t.kernel for t in tasks} == {"host"}
        steps = [s for t in tasks for s in t.plan.steps if s.op.name == "COMPUTE"]
        units29 = sum(s.units for s in steps if s.fn == 29)
        W, H = size
        # every scale's rows are made once; a band's first and last input rows are read by both neighbours
        assert sum(sc.size[1] for sc in plan.scales[1:]) <= units29 / W <= (SCALES - 1) * (H + 2 * cell.spe.count)
    linear = detect(cell, detectors(), gray, scale_factor=SCALE_FACTOR, max_scales=SCALES, device=device)
    assert linear.plan.pyramid == "linear" and {c.fn for c in next(
        t for t in linear.graph.tasks if t.name == "pyramid").calls if c.kernel == "host"} == {9}
