"""Face tracking groundwork: the SPE template-matching kernel against OpenCV on real photographs."""
import cv2
import numpy as np
import pytest

from cellsim.apps.face.match import POS, match, match_graph
from cellsim.errors import CellsimError


@pytest.mark.parametrize("photo", ["astronaut", "coffee"])
def test_sqdiff_scores_equal_cv2_match_template(cell, device, photo):
    """500 points' 169 scores each equal cv2.matchTemplate(TM_SQDIFF). The kernel's integers are exact;
    OpenCV's are the same integers up to its floating-point rounding (under 1e-6), so compare to them
    rounded."""
    from skimage import data
    g = cv2.cvtColor(getattr(data, photo)(), cv2.COLOR_RGB2GRAY)
    g = np.ascontiguousarray(g[:, : g.shape[1] // 16 * 16])
    rng = np.random.default_rng(1)
    n = 500
    c = np.stack([rng.integers(0, g.shape[1] - 20, n), rng.integers(0, g.shape[0] - 20, n)], 1)
    off = rng.integers(0, POS, (n, 2))
    t = np.stack([g[y + oy: y + oy + 8, x + ox: x + ox + 8] for (x, y), (ox, oy) in zip(c, off)])
    got = match(cell, g, t, c, device=device)
    assert np.array_equal(match(cell, g, t, c, device=device, fn=1), got)     # the scalar baseline agrees
    assert np.array_equal(match(cell, g, t, c, device=device, variant="host"), got)   # and the host build
    want = np.stack([cv2.matchTemplate(g[y:y + 20, x:x + 20], tt, cv2.TM_SQDIFF) for (x, y), tt in zip(c, t)])
    assert np.abs(want - np.rint(want)).max() < 1e-6
    assert np.array_equal(got, np.rint(want))
    best = np.array([np.unravel_index(s.argmin(), s.shape) for s in got])   # the template's true place
    assert (best == off[:, ::-1]).mean() > 0.95


def test_matching_is_timed_and_refuses_windows_outside_the_frame(cell, pc):
    from cellsim.sim import simulate, summarise
    g = np.zeros((64, 64), np.uint8)
    t = np.zeros((3, 8, 8), np.uint8)
    graph, _ = match_graph(cell, g, t, np.array([[0, 0], [17, 30], [44, 44]]))
    for m in (cell, pc):
        s = summarise(simulate(graph, m))
        assert s["ms_total"] > 0 and s["bound_by"]
    with pytest.raises(CellsimError, match="point 1 at .* leaves the 64x64 frame"):
        match_graph(cell, g, t, np.array([[0, 0], [50, 0], [1, 1]]))


# ------------------------------------------------------------------------------------------ the models
def test_eleven_size_normalised_face_models_of_about_6000_triangles():
    from cellsim.apps.face.model import MODELS, all_models
    ms = all_models()
    assert len(ms) == 11 == len(MODELS)
    for m in ms:
        assert 5500 <= m.triangles <= 7000 and np.array_equal(m.faces, ms[0].faces)
        # size-normalised: the eyes' mid-point at the origin, the same eye-to-mouth height
        assert np.allclose((m.landmarks["eye_l"] + m.landmarks["eye_r"]) / 2, 0, atol=1e-12)
        assert m.landmarks["mouth"][1] == pytest.approx(ms[0].landmarks["mouth"][1], abs=1e-9)
        for k in ("jaw", "blink", "smile"):
            assert np.abs(m.blend[k]).max() > 0.005                  # metres at full weight
    widths = {m.name: np.ptp(m.vertices[:, 0]) for m in ms}
    assert widths["thin"] < widths["neutral"] < widths["wide"]      # the shapes differ as named


def test_each_model_is_selected_from_its_own_chin_contour_and_detection_noise(cell):
    from cellsim.apps.face.model import MODELS, chin_contour, load_model, select_model
    from cellsim.apps.face.render import Camera, project, rotation, to_camera
    cam = Camera()
    for name in MODELS:
        m = load_model(name)
        R, t = rotation(0, 0, 0), np.array([0.0, 0.0, 0.6])
        X = np.array([m.landmarks["eye_r"], m.landmarks["eye_l"], m.landmarks["mouth"]])
        lm = project(to_camera(X, R, t), cam)
        chin = chin_contour(project(to_camera(m.vertices, R, t), cam), lm[2], m)
        eyes = lm[:2] + [[-2.5, 0.0], [2.5, 0.0]]                      # Haar boxes' typical error
        got, scores = select_model(eyes, lm[2] + [0, 2.5], chin, cam.focal)
        assert got.name == name, (name, sorted(scores.items(), key=lambda kv: kv[1])[:3])


# ------------------------------------------------------------------------------------------ make-up, hair
def _posed(yaw=20.0, pitch=6.0, roll=8.0, expr=(0.3, 0.0, 0.5)):
    from cellsim.apps.face.clip import background, face_texture, render_face
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import Camera, rotation, to_camera
    cam = Camera()
    m = load_model("round")
    R, t = rotation(yaw, pitch, roll), np.array([0.02, -0.01, 0.62])
    frame = render_face(m, R, t, np.array(expr), cam, background(cam), face_texture())
    return m, cam, R, t, frame, to_camera(m.shape(dict(zip(("jaw", "blink", "smile"), expr))), R, t)


@pytest.mark.parametrize("variant", ["spu", "host"])
def test_makeup_rasteriser_on_the_spes_equals_the_numpy_reference(cell, device, variant):
    """The make-up's SPE program, and its host build (kernels/raster.cl), paint the numpy reference's pixels,
    at the frame's 32-pixel tiles and at the quarters a smaller local store takes."""
    from cellsim.apps.face.makeup import apply_makeup, makeup_layers, makeup_reference, plan_tiles, records, drawn
    m, cam, R, t, frame, P = _posed()
    tex = makeup_layers("glam")
    assert [L.region for L in tex.layers] == ["cheeks", "eyelids", "lips"] and tex.nbytes < 64 * 1024
    got, g = apply_makeup(cell, frame, P, m, cam, tex, device, variant)
    want = makeup_reference(frame, P, m, cam, tex)
    assert np.array_equal(got, want)
    assert (want != frame).any(axis=2).sum() > 5000                  # lips, lids and cheeks were painted
    assert len([t for t in g.tasks if t.is_spe]) == cell.spe.count
    # a smaller local store draws the dense tiles as quarters, with the same pixels
    small = cell.with_overrides({"spe.local_store_bytes": 131072})
    got_small, _ = apply_makeup(small, frame, P, m, cam, tex, device, variant)
    assert np.array_equal(got_small, want)
    rec = records(P, m, cam)
    sizes = {ts for _, _, ts, _, _ in plan_tiles(rec[drawn(rec, m)], cam, 20_000)}
    assert 32 in sizes and sizes & {16, 8}


def test_a_face_outside_the_frame_gets_no_make_up(cell, device):
    """A pose that puts the whole face outside the frame draws no tile: the frame comes back as it was
    and the graph is the PPE's projection and binning alone (it raised an IndexError in the binning)."""
    from cellsim.apps.face.makeup import apply_makeup, makeup_layers, makeup_plan
    from cellsim.apps.face.render import rotation, to_camera
    m, cam, *_ = _posed()
    P = to_camera(m.vertices, rotation(0, 0, 0), np.array([5.0, 5.0, 0.6]))
    tex = makeup_layers("glam")
    assert makeup_plan(cell, P, m, cam, tex).tiles == 0
    frame = np.random.default_rng(0).integers(0, 256, (cam.height, cam.width, 3), np.uint8)
    got, g = apply_makeup(cell, frame, P, m, cam, tex, device)
    assert np.array_equal(got, frame) and [t.is_spe for t in g.tasks] == [False]


@pytest.fixture(scope="module")
def hair_views():
    """The long style's four views around a posed head (the longest hair: the most tiles), rendered once."""
    from cellsim.apps.face import hair
    m, cam, R, t, frame, _ = _posed()
    views, w = hair.nearest_views(*hair.angles(R)[:2])
    db = np.zeros((len(hair.PITCHES), len(hair.YAWS), hair.HS, hair.HS, 4), np.uint8)
    for pi, yi in views:                                              # only the four views it reads
        db[pi, yi] = hair.render_view("long", hair.YAWS[yi], hair.PITCHES[pi])
    return db, views, w


@pytest.mark.parametrize("variant", ["spu", "host"])
def test_hair_blend_and_composite_on_the_spes_equal_the_numpy_reference(cell, device, hair_views, variant):
    """Tile by tile, each SPE blends the box of texels its tile samples and composites the tile from it:
    the frame equals the whole blended image's composite (numpy), with either build of the kernel."""
    from cellsim.apps.face import hair
    m, cam, R, t, frame, _ = _posed()
    db, views, w = hair_views
    assert w.sum() == pytest.approx(1) and (w > 0).sum() == 4
    rgba = np.concatenate([frame, np.full(frame.shape[:2] + (1,), 255, np.uint8)], axis=2)
    got, g = hair.apply_hair(cell, rgba, db, R, t, cam, device, variant)
    A = hair.placement(R, t, cam)
    want = hair.composite_reference(rgba, hair.blend_reference(db, views, w), A, cam)
    assert np.array_equal(got, want) and (want != rgba).any(axis=2).sum() > 50_000
    # the texels it blends are about those its tiles sample (the boxes overlap, and are widened for the
    # bilinear sample and to whole quadwords), the tiles those where the hair is
    blended = sum(s.units for t_ in g.tasks if t_.is_spe for s in t_.plan.steps if s.op == 6 and s.fn == 0)
    tiles = sum(s.units for t_ in g.tasks if t_.is_spe for s in t_.plan.steps if s.op == 6 and s.fn == 1) / 1024
    sampled = tiles * 1024 * abs(np.linalg.det(A[:, :2]))
    assert 100 < tiles < 0.6 * cam.width * cam.height / 1024 and sampled < blended < 2 * sampled


def test_the_hair_database_is_at_screen_resolution_and_fits_memory(cell):
    """A texel of the database is no larger than a frame pixel over the built-in clip (the views were
    upscaled about 4.5 times before), and one style's views fit the smallest reference system's memory
    (a PS3's 256 MB) beside everything else a face frame holds."""
    from cellsim.apps.face import hair
    from cellsim.apps.face.clip import CLIP_FRAMES, builtin_clip
    _, truth, cam = builtin_clip(n=CLIP_FRAMES, progress=False)
    texels_per_pixel = hair.HPX * truth.t[:, 2] / cam.focal
    assert texels_per_pixel.min() >= 1.0
    style_bytes = len(hair.PITCHES) * len(hair.YAWS) * hair.HS * hair.HS * 4
    assert style_bytes <= 128 * 2 ** 20


def test_a_head_far_from_the_camera_takes_a_coarser_level_of_the_hair(cell, device, hair_views):
    """A head 1.5 m away, rolled 30 degrees: at full resolution a frame pixel would cover 2.8 texels, and two
    tiles' boxes of four views would not fit a local store. The frame takes the half-resolution level
    (each view area-averaged), and equals the numpy composite of that level's blend; the hair is drawn."""
    from cellsim.apps.face import hair
    from cellsim.errors import LocalStoreOverflow
    m, cam, R, t, frame, _ = _posed()
    db, views, w = hair_views
    R, t = hair.rotation(*hair.angles(R)[:2], 30.0), np.array([0.0, 0.0, 1.5])
    A = hair.placement(R, t, cam)
    assert hair.mip_level(A) == 1 and hair.mip_level(hair.placement(R, np.array([0.0, 0, 0.6]), cam)) == 0
    rgba = np.concatenate([frame, np.full(frame.shape[:2] + (1,), 255, np.uint8)], axis=2)
    got, g = hair.apply_hair(cell, rgba, db, R, t, cam, device, "host")
    lv = hair.level(db, 1)
    assert lv.shape[2] == hair.HS // 2
    want = hair.composite_reference(rgba, hair.blend_reference(lv, views, w), A / 2, cam)
    assert np.array_equal(got, want) and (want != rgba).any(axis=2).sum() > 5000
    # at full resolution it would not have fitted: the error says what did not
    cover = np.ones((hair.HS // hair.COVER_BLOCK,) * 2, bool)
    small = cell.with_overrides({"spe.local_store_bytes": 65536})
    with pytest.raises(LocalStoreOverflow, match="level 0 of the hair database"):
        hair.hair_graph(small, None, None, views, w, hair.placement(R, np.array([0.0, 0, 0.6]), cam), cam,
                        cover=cover)


@pytest.mark.parametrize("yaw, pitch", [(3.75, 5.0), (33.75, -15.0)])
def test_the_blended_hair_is_opaque_where_its_views_are(cell, device, yaw, pitch):
    """Between database views the blend keeps the hair as opaque as its views: wherever views carrying
    half the weight or more are opaque, the blend is opaque (a weighted sum left 14 to 24% of those pixels
    partly transparent with these views, 30 to 45% with views 15 degrees apart, and the frame showed
    through); where only views carrying less have hair it fades,
    and nothing is drawn where no view has hair. The SPEs' composite of it, at one texel a pixel, is it."""
    from cellsim.apps.face import hair
    from cellsim.apps.face.makeup import from_tiles, to_tiles
    from cellsim.apps.face.render import Camera
    from cellsim.runtime import run_functional
    views, w = hair.nearest_views(yaw, pitch)
    db = np.zeros((len(hair.PITCHES), len(hair.YAWS), hair.HS, hair.HS, 4), np.uint8)
    for pi, yi in views:
        db[pi, yi] = hair.render_view("bob", hair.YAWS[yi], hair.PITCHES[pi])
    got = hair.blend_reference(db, views, w)
    # the SPEs composite it over black at one texel a frame pixel: the frame is the blend's colour
    cam = Camera(hair.HS, hair.HS, 800.0)
    A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    frame = np.zeros((hair.HS, hair.HS, 4), np.uint8)
    frame[..., 3] = 255
    g, fr = hair.hair_graph(cell, to_tiles(frame), db, views, w, A, cam)
    spe = from_tiles(run_functional(g, device, variant="host").read(fr, np.uint8), hair.HS, hair.HS)
    assert np.array_equal(spe[..., :3], got[..., :3])
    a = np.stack([db[pi, yi][..., 3] for pi, yi in views]).astype(float)
    wt = np.asarray(w, float)[:, None, None]
    opaque_weight = ((a == 255) * wt).sum(0)
    covered_weight = ((a > 0) * wt).sum(0)
    solid = opaque_weight >= 0.5
    assert solid.sum() > 50_000 and (got[..., 3][solid] == 255).all()
    plain = np.clip((a * wt).sum(0) + 0.5, 0, 255).astype(np.uint8)       # what a weighted sum gives
    assert (plain[solid] < 250).mean() > 0.1
    thin = (covered_weight > 0) & (covered_weight < 0.5)
    assert (got[..., 3][thin] <= np.ceil(a.max(0)[thin] * covered_weight[thin] / 0.5) + 1).all()
    assert (got[covered_weight == 0] == 0).all()


def test_the_hair_views_are_close_enough_not_to_ghost(cell):
    """Halfway between two neighbouring database views, their blend is close to the view rendered there:
    the outlines (alpha over 128) overlap by 0.9 or more (intersection over union), and the colour is
    within 4 grey levels on average (views 15 degrees apart gave 0.86 and 2.2 for the bob)."""
    from cellsim.apps.face import hair
    for k in (6, 8):                                    # 0 to 7.5 and 15 to 22.5 degrees of yaw
        lo, hi = hair.YAWS[k], hair.YAWS[k + 1]
        views = [(2, k), (2, k + 1)]
        db = np.zeros((len(hair.PITCHES), len(hair.YAWS), hair.HS, hair.HS, 4), np.uint8)
        for pi, yi in views:
            db[pi, yi] = hair.render_view("bob", hair.YAWS[yi], hair.PITCHES[pi])
        blend = hair.blend_reference(db, views, np.array([0.5, 0.5], np.float32))
        there = hair.render_view("bob", (lo + hi) / 2, 0.0)
        a, b = blend[..., 3] > 128, there[..., 3] > 128
        assert (a & b).sum() / (a | b).sum() >= 0.9
        assert np.abs(blend[..., :3].astype(int) - there[..., :3]).mean() < 4


def test_hair_placement_follows_the_head():
    """The composite's map sends a head point's frame position to where the view renders it."""
    from cellsim.apps.face import hair
    from cellsim.apps.face.render import Camera, project, rotation, to_camera
    cam = Camera()
    R, t = rotation(10, 5, 12), np.array([0.02, 0.01, 0.6])
    A = hair.placement(R, t, cam)
    for X in (np.zeros(3), np.array([0.05, 0.05, 0.0]), np.array([-0.05, -0.08, 0.0])):
        f = project(to_camera(X[None], R, t), cam)[0]
        pv = rotation(10, 5, 0) @ X
        want = [pv[0] * hair.HPX + hair.HS / 2, (pv[1] - hair.CY) * hair.HPX + hair.HS / 2]
        # the view is orthographic, the frame perspective: within a millimetre on the head
        assert np.allclose(A[:, :2] @ f + A[:, 2], want, atol=1e-3 * hair.HPX)


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def face_trace(tmp_path_factory):
    return tmp_path_factory.mktemp("face") / "face.trace.json"


@pytest.fixture(scope="module")
def face_video(tmp_path_factory):
    return tmp_path_factory.mktemp("face") / "face.mp4"


@pytest.fixture(scope="module")
def face_report(cell, face_trace, face_video):
    from cellsim.apps.face.app import run
    return run(cell, frames=10, trace=str(face_trace), video_out=str(face_video), show_points=True, progress=False)


def test_the_lipstick_stays_on_the_lips_on_every_frame(cell, device):
    """The make-up is anchored to the model's own lip region, so it follows the tracked mouth: over all 90
    frames of the built-in clip (the jaw opens to 0.5 mid-clip), the lipstick the SPEs paint (the lips layer
    alone, kept to the first frame's lips as the app keeps it: ``fit_lips``) falls inside the true lip
    region (the clip's model at its true pose and expression, the region's support widened by 2 px) for at
    least 97% of its pixels on every frame. Painting with the first frame's pose throughout gives 18% at
    worst (median 45%)."""
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.makeup import apply_makeup, fit_lips, makeup_layers
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, rasterise, to_camera
    from cellsim.apps.face.track import EXPR, Tracker
    frames, truth, cam = builtin_clip(progress=False)
    tm = load_model(truth.model)
    tr = Tracker(cell, frames[0], cam, first_chin(truth, cam), device=device, variant="host")
    st = tr.st
    lips = fit_lips(makeup_layers("glam", regions=("lips",)), frames[0], st.posed(), st.model, cam)
    assert lips.fit.fitted
    rolled = np.clip((tm.regions["lips"] - 0.4) / 0.4, 0, 1)
    inside = []
    for k in range(len(frames)):
        if k:
            tr.step(frames[k])
        st = tr.st
        out, _ = apply_makeup(cell, frames[k], st.posed(), st.model, cam, lips, device, "host")
        stick = np.abs(out.astype(int) - frames[k]).sum(2) >= 6
        Pt = to_camera(tm.shape(dict(zip(EXPR, truth.expr[k]))), truth.R[k], truth.t[k])
        tri, bary = rasterise(Pt, tm.faces, cam)
        hit = tri >= 0
        w = np.zeros(tri.shape)
        w[hit] = (rolled[tm.faces[tri[hit]]] * bary[hit]).sum(1)
        region = cv2.dilate((w > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert stick.sum() > 800, k          # the lips' pixels (1,244 at least; 2,567 before the fit)
        inside.append((stick & region).sum() / stick.sum())
    assert min(inside) >= 0.97, (int(np.argmin(inside)), min(inside))


def test_the_lipstick_is_on_the_photographed_lips_not_the_teeth(cell):
    """The built-in clip's photograph smiles with her teeth showing where the model's lips are, so the
    model's lip region alone paints her teeth pink. Kept to the first frame's lips (``fit_lips``, an a*
    split), the lipstick's strength on teeth-coloured pixels of the frame (HSV saturation under 50 and value
    over 225: a cue the fit does not use) falls from 0.10-0.15 of it to under 0.06 on every tenth frame at
    the true pose (measured 0.054 at most), and the frame under the lipstick is redder (CIELAB a*) on
    both clips; the model's region without the fit fails both."""
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.makeup import apply_makeup, fit_lips, makeup_layers
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import to_camera
    from cellsim.apps.face.track import EXPR, Tracker
    for clip_name, n in (("builtin", 90), ("second", 10)):
        frames, truth, cam = builtin_clip(n=n, progress=False, clip=clip_name)
        tm = load_model(truth.model)
        st = Tracker(cell, frames[0], cam, first_chin(truth, cam), variant="host").st
        region = makeup_layers("glam", regions=("lips",))
        fitted = fit_lips(region, frames[0], st.posed(), st.model, cam)
        assert fitted.fit.fitted and 0.1 < fitted.fit.kept < 0.9, fitted.fit
        for k in range(0, n, 10):
            f = frames[k]
            P = to_camera(tm.shape(dict(zip(EXPR, truth.expr[k]))), truth.R[k], truth.t[k])
            hsv = cv2.cvtColor(f, cv2.COLOR_RGB2HSV).astype(int)
            teeth = (hsv[..., 1] < 50) & (hsv[..., 2] > 225)
            red = cv2.cvtColor(f, cv2.COLOR_RGB2LAB)[..., 1].astype(float)
            got = {}
            for name, mk in (("region", region), ("fitted", fitted)):
                out, _ = apply_makeup(cell, f, P, tm, cam, mk, None, "host")
                d = np.abs(out.astype(int) - f).sum(2).astype(float)      # the lipstick's strength
                got[name] = ((d * teeth).sum() / d.sum(), (d * red).sum() / d.sum())
            if clip_name == "builtin":
                assert got["region"][0] > 0.09 and got["fitted"][0] < 0.06, (k, got)
            assert got["fitted"][1] > got["region"][1] + 3, (clip_name, k, got)


def test_the_first_frame_is_located_in_a_compressed_frame(cell):
    """A user's video is compressed. Both clips' first frames, saved as JPEG at qualities 90 to 20, are
    located with both eyes and the mouth within 10 px of the truth. The two largest eye boxes were once
    taken as the eyes: on the second clip (Grace Hopper, in spectacles) that gave one eye twice at
    quality 90 and 50, and no second eye at 70, 30 and 20."""
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, to_camera
    from cellsim.apps.face.track import eye_pair, locate
    for clip_name in ("builtin", "second"):
        frames, truth, cam = builtin_clip(n=1, progress=False, clip=clip_name)
        tm = load_model(truth.model)
        X = np.array([tm.landmarks["eye_r"], tm.landmarks["eye_l"], tm.landmarks["mouth"]])
        g = project(to_camera(X, truth.R[0], truth.t[0]), cam)
        for q in (90, 70, 50, 30, 20):
            ok, b = cv2.imencode(".jpg", frames[0][..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
            gray = cv2.cvtColor(cv2.imdecode(b, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
            loc = locate(cell, gray)
            err = np.linalg.norm(np.vstack([loc.eyes, loc.mouth]) - g, axis=1)
            assert err.max() < 10, (clip_name, q, err)
    # the pair: one each side, level, a face's eye gap apart; one eye twice, or a rim beside it, is none
    eye = (40, 50, 30, 30)
    assert eye_pair([eye, (120, 52, 30, 30)], 200) == (eye, (120, 52, 30, 30))
    assert eye_pair([eye, (44, 50, 28, 28)], 200) is None          # the same eye twice
    assert eye_pair([eye, (150, 50, 30, 30)], 200) is None         # 0.55 of the face apart
    assert eye_pair([eye, (120, 90, 30, 30)], 200) is None         # not level
    assert eye_pair([(120, 52, 30, 30), eye], 200) == (eye, (120, 52, 30, 30))


def test_the_second_clip_is_tracked_too(cell):
    """The second built-in clip (another photograph, Grace Hopper in spectacles, on the oval model over
    another background): the model is recovered, the mouth located (a face box reaching past the chin once
    put it on the collar's shadow, 46 px off, and the wrong model was chosen), and the points tracked."""
    from cellsim.apps.face.app import run
    rep = run(cell, frames=10, makeup=None, hair=None, progress=False, clip_name="second")
    q = rep["quality"]
    assert q["true_model"] == "oval" and q["model_correct"]
    assert q["locate_error_px"]["mouth"] < 10 and q["locate_error_px"]["eyes"] < 8
    assert q["tracking_error_px"] < 1.5 and q["pose_error_deg"] < 1.5
    assert "grace_hopper" in rep["config"]["source"]


def _track_clip(cell, device, frames=90):
    """Track the built-in clip (tracking only): every kept point's error against the clip's truth, each
    frame's blink error."""
    from cellsim.apps.face.app import rotation_error_deg
    from cellsim.apps.face.clip import Anchors, builtin_clip, first_chin
    from cellsim.apps.face.track import Tracker
    clip, truth, cam = builtin_clip(n=frames, progress=False)
    tr = Tracker(cell, clip[0], cam, first_chin(truth, cam), device=device, variant="host")
    anchors = Anchors(truth, cam)
    anchors.add(0, tr.st.ids, tr.st.pos)
    errs, blink, pose = [], [], []
    for k in range(1, frames):
        r = tr.step(clip[k])
        g, have = anchors.where(k, r.ids)
        errs.append(np.linalg.norm(r.tracked[have] - g, axis=1))
        anchors.add(k, r.seeded_ids, r.seeded_pos)
        blink.append(abs(r.expr[1] - truth.expr[k][1]))
        pose.append(rotation_error_deg(r.R, truth.R[k]))
    return np.concatenate(errs), np.array(blink), np.array(pose)


def test_the_points_keep_their_seeded_templates_and_follow_the_blink(cell, device, monkeypatch):
    """Over the whole built-in clip the points are tracked to under 1 px (median) and 2 px (90th
    percentile), the issue's targets. Each keeps the template cut where it was seeded; the templates that
    stop matching (the eyelids as the eye closes) are re-cut, so the blink is followed; a point the fit
    leaves more than 2 px from its reprojection is re-seeded, and seeds are only where the template lies
    on the face. Re-cutting every template every frame (the old way) drifts to 1.07 px; never re-cutting
    loses the blink (0.11 mean error against 0.014); without the 2 px cut and the seeds' support the 90th
    percentile is 2.47 px."""
    err, blink, pose = _track_clip(cell, device)
    assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.0, (np.median(err), np.percentile(err, 90))
    assert blink.mean() < 0.05 and np.median(pose) < 0.4, (blink.mean(), np.median(pose))


def test_new_points_are_seeded_where_their_templates_lie_on_the_face(cell, device):
    """Every point seeded, on the first frame and after, has its template's four corners on the fitted
    face's own skin (the nearest surface there a face triangle, not an eyeball's or nothing): none
    straddles the face's outline, an eye or the open mouth. Seeding by texture and visibility alone put 60
    of the first frame's 500 there, and 7 to 16 of each later frame's 21 to 56 seeds."""
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import surface_at, to_camera
    from cellsim.apps.face.track import EXPR, SUPPORT_PX, Tracker
    clip, truth, cam = builtin_clip(n=12, progress=False)
    tr = Tracker(cell, clip[0], cam, first_chin(truth, cam), device=device, variant="host")
    m = tr.st.model
    off = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]]) * SUPPORT_PX

    def off_face(pos, R, t, e):            # the seeds whose template has a corner off the fitted face
        q = (pos[:, None] + off[None]).reshape(-1, 2).astype(int)
        tri, _ = surface_at(to_camera(m.shape(dict(zip(EXPR, e))), R, t), m.faces, cam, q[:, 0], q[:, 1])
        return int((~((tri >= 0) & ~m.eye_faces[np.maximum(tri, 0)])).reshape(-1, 4).any(1).sum())
    st = tr.st
    assert len(st.idx) == 500 and off_face(st.pos, st.R, st.t, st.expr) == 0
    seeded = 0
    for k in range(1, 12):
        r = tr.step(clip[k])
        seeded += len(r.seeded_pos)
        assert off_face(r.seeded_pos, r.R, r.t, r.expr) == 0, (k, off_face(r.seeded_pos, r.R, r.t, r.expr))
    assert seeded > 100



def test_the_video_shows_the_camera_beside_the_result(face_report, face_video):
    """The demo video: 10 frames, each the camera's frame beside the result, in H.264."""
    cap = cv2.VideoCapture(str(face_video))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == 10 and frames[0].shape == (480, 1280, 3)
    assert open(face_video, "rb").read(64).find(b"ftyp") > 0
    from cellsim.apps.face.clip import builtin_clip
    clip, _, _ = builtin_clip(n=10, progress=False)
    left = cv2.cvtColor(frames[5][80:, :630], cv2.COLOR_BGR2RGB).astype(int)
    right = cv2.cvtColor(frames[5][80:, 650:], cv2.COLOR_BGR2RGB).astype(int)
    cam = clip[5][80:, :630].astype(int)
    assert np.median(np.abs(left - cam)) < 4            # the camera's side is the input (H.264 rounding)
    assert np.abs(right - clip[5][80:, 10:]).mean() > 3 * np.abs(left - cam).mean()   # the other is not


def test_the_video_frame_labels_its_sides_and_draws_the_points_when_asked():
    """``compose``: the camera's frame and the result side by side, both labelled; the tracked points (green
    kept, red lost) and the model's name only with ``points``. Outside the labels and points each side is
    its image unchanged."""
    from cellsim.apps.face.app import compose
    rng = np.random.default_rng(2)
    frame = rng.integers(60, 200, (128, 128, 3), dtype=np.uint8)
    result = rng.integers(60, 200, (128, 128, 4), dtype=np.uint8)
    pts = np.array([[40.2, 100.6], [100.0, 110.0]])
    plain = compose(frame, result, makeup="glam", hair="bob")
    drawn = compose(frame, result, makeup="glam", hair="bob", points=pts, ok=np.array([True, False]), model="round")
    assert plain.shape == drawn.shape == (128, 256, 3)
    below = slice(80, 128)                                  # under the labels
    assert np.array_equal(plain[below, :127], frame[below, :127])
    assert np.array_equal(plain[below, 129:], result[below, 1:, :3])
    assert not np.array_equal(plain[:50, 129:], result[:50, 1:, :3])          # the styles' labels
    assert np.array_equal(drawn[below, 129:], plain[below, 129:])
    assert tuple(drawn[101, 40]) == (40, 230, 40) and tuple(drawn[110, 100]) == (230, 40, 40)
    changed = np.argwhere((drawn[below, :127] != plain[below, :127]).any(2)) + [80, 0]
    assert len(changed) and all(min(np.hypot(*(c[::-1] - pts).T)) < 3 for c in changed)
    assert not np.array_equal(drawn[:70, :127], plain[:70, :127])            # the model's name


def test_face_run_tracks_the_builtin_clip_against_ground_truth(face_report):
    from cellsim.report import validate_report
    validate_report(face_report)
    q, w = face_report["quality"], face_report["workload"]
    assert q["model_correct"] and q["model"] == "round"
    assert q["tracking_error_px"] < 1.5 and q["pose_error_deg"] < 1.0
    assert q["points"] >= 450 and w["positions_per_point"] == 169
    assert max(q["locate_error_px"].values()) < 5
    from cellsim.apps.face import hair
    assert w["triangles"] == 6300 and w["hair_images"] == len(hair.STYLES) * len(hair.YAWS) * len(hair.PITCHES) == 195
    assert face_report["host"]["ms_per_frame"] > 0
    assert face_report["host"]["kernel_variant"] == "host"


def test_the_surface_at_the_vertices_is_the_full_rasterisers(cell):
    """The tracker's visibility reads the z-buffer at its vertices' pixels only (``surface_at``): the same
    triangles and barycentrics as rasterising the whole frame, over the clip's poses and expressions and at
    pixels the mesh does not cover; the texture scores over the points' box are the whole frame's (to float
    rounding)."""
    from cellsim.apps.face.clip import CLIP_FRAMES, builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, rasterise, surface_at, to_camera
    from cellsim.apps.face.track import EXPR, texture_score
    frames, truth, cam = builtin_clip(n=CLIP_FRAMES, progress=False)
    m = load_model(truth.model)
    rng = np.random.default_rng(5)
    for k in range(0, CLIP_FRAMES, 15):
        P = to_camera(m.shape(dict(zip(EXPR, truth.expr[k]))), truth.R[k], truth.t[k])
        x = project(P, cam)
        px = np.r_[np.clip(x[:, 0].astype(int), 0, cam.width - 1), rng.integers(0, cam.width, 300)]
        py = np.r_[np.clip(x[:, 1].astype(int), 0, cam.height - 1), rng.integers(0, cam.height, 300)]
        tri, bary = rasterise(P, m.faces, cam)
        t2, b2 = surface_at(P, m.faces, cam, px, py)
        assert (t2 >= 0).mean() > 0.8 and (t2 < 0).any()
        assert np.array_equal(t2, tri[py, px]) and np.array_equal(b2, bary[py, px])
        gray = cv2.cvtColor(frames[k], cv2.COLOR_RGB2GRAY)
        pts = x[(x[:, 0] > 20) & (x[:, 1] > 20) & (x[:, 0] < cam.width - 20) & (x[:, 1] < cam.height - 20)]
        whole = cv2.cornerMinEigenVal(gray, 8, 3)[pts[:, 1].astype(int), pts[:, 0].astype(int)]
        # the same measure; the box filter's float sums start elsewhere, so the last bits may differ
        np.testing.assert_allclose(texture_score(gray, pts), whole, rtol=1e-4, atol=1e-9)


def test_face_frames_are_timed_on_both_machines_with_a_bound_per_phase(face_report):
    sims = face_report["simulated"]
    assert set(sims) == {"cell-be", "opteron280x2"}
    for s in sims.values():
        assert set(s["phases"]) == {"frame prep", "track", "pose", "makeup", "hair"}
        assert all(p["bound_by"] and p["ms"] > 0 for p in s["phases"].values())
        assert s["ms_per_frame"] == pytest.approx(sum(p["ms"] for p in s["phases"].values()))
    assert sims["cell-be"]["ms_per_frame"] <= 1000 / 30                # the paper's claim holds in the model


def test_the_face_trace_lays_one_frames_phases_end_to_end(face_report, face_trace):
    import json
    ev = json.loads(face_trace.read_text())["traceEvents"]
    for pid, name in ((1, "cell-be"), (2, "opteron280x2")):
        spans = [e for e in ev if e.get("pid") == pid and e.get("tid") == 99 and e["ph"] == "X"]
        assert [e["name"] for e in spans] == ["frame prep", "track", "pose", "makeup", "hair"]
        for a, b in zip(spans, spans[1:]):
            assert b["ts"] == pytest.approx(a["ts"] + a["dur"])
        assert any(e.get("pid") == pid and e["ph"] == "X" and e.get("tid", 0) >= 100 for e in ev)  # SPE work
        assert any(e.get("pid") == pid and e["ph"] == "M" and e["args"].get("name") == name for e in ev)


def test_a_user_video_runs_with_the_neutral_model(cell, tmp_path):
    from cellsim.apps.face.app import run
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.mocap.video import write_video
    frames, _, _ = builtin_clip(n=4, progress=False)
    path = tmp_path / "me.mp4"
    write_video(str(path), list(frames), 30)
    rep = run(cell, video=str(path), frames=3, makeup="natural", hair=None, progress=False)
    assert rep["quality"]["model"] == "neutral" and "tracking_error_px" not in rep["quality"]
    assert "hair" not in rep["simulated"]["cell-be"]["phases"]


def test_the_simulated_camera_adds_noise_and_the_tracker_holds(cell):
    """Through the simulated camera's noise, over the first 45 frames (the first blink at frame 30), the
    points stay within the tracking targets and the blink is followed, closing and opening again. With
    eyelid points cut at 2 px like the rest, the lids' replacements were seeded at the fit's half-closed
    lid and held the blink near 0.13 after the eye reopened (blink error 0.049)."""
    from cellsim.apps.face.app import run
    rep = run(cell, frames=45, camera_sim=True, makeup=None, hair=None, progress=False)
    q = rep["quality"]
    assert "camera noise" in rep["config"]["source"] and rep["workload"]["hair_images"] == 0
    assert q["model_correct"] and q["tracking_error_px"] < 1.0 and q["tracking_error_p90_px"] < 2.0
    assert q["pose_error_deg"] < 1.0 and q["expression_error"]["blink"] < 0.035, q
    assert set(rep["simulated"]["cell-be"]["phases"]) == {"frame prep", "track", "pose"}


def test_bad_face_inputs_are_named(cell, tmp_path):
    from cellsim.apps.face.app import run
    with pytest.raises(CellsimError, match="no make-up style 'goth'"):
        run(cell, makeup="goth", progress=False)
    with pytest.raises(CellsimError, match="no hairstyle 'mohawk'"):
        run(cell, hair="mohawk", progress=False)
    bad = tmp_path / "chin.json"
    bad.write_text("[[1, 2], [3]]")
    with pytest.raises(CellsimError, match="chin.json: chin points"):
        run(cell, frames=2, chin=str(bad), progress=False)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all")
    with pytest.raises(CellsimError, match="junk.mp4"):
        run(cell, video=str(junk), progress=False)


def test_face_is_sweepable(tmp_path):
    from cellsim.sweep import Sweep, read_results, run_sweep
    sw = Sweep("face", tmp_path / "s", [{"spes": 4}, {"spes": 8}, {"points": 200}],
               record={"frames": 2, "track_frames": 4})
    c = run_sweep(sw, workers=0, progress=False)
    assert c["ok"] == 3
    rows = {r["index"]: r for r in read_results(tmp_path / "s")[1]}
    assert rows[0]["ms_per_frame"] > rows[1]["ms_per_frame"]           # more SPEs, less time
    assert rows[2]["ms:track"] < rows[1]["ms:track"]                  # fewer points, less matching


@pytest.mark.parametrize("procs, flight, chunk", [(2, 1, None), (2, 2, 2), (1, 1, None)])
def test_a_failure_mid_clip_keeps_the_frames_done(cell, tmp_path, face_stops_at_frame_3, monkeypatch,
                                                  procs, flight, chunk):
    """A frame that cannot be tracked stops the run with its error, and the report and the video keep
    every frame before it: in one process, and in two with one frame in flight or two (in runs of two
    frames here, so that the frame fails in the second run, with the first already timed)."""
    from cellsim.apps.face import app
    if chunk:
        monkeypatch.setattr(app, "CHUNK", chunk)
    out = tmp_path / "partial.mp4"
    rep = app.run(cell, frames=6, hair=None, video_out=str(out), progress=False, host_procs=procs,
                  frames_in_flight=flight)
    assert rep["host"]["frames_in_flight"] == flight and rep["host"]["host_procs"] == procs
    assert rep["quality"]["stopped"] == {"frame": 3, "error": face_stops_at_frame_3}
    assert rep["workload"]["frames"] == 3 and rep["simulated"]["cell-be"]["ms_per_frame"] > 0
    cap = cv2.VideoCapture(str(out))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 3


def test_two_frames_in_flight_give_the_same_run_and_time_nothing_while_a_frame_renders(cell, monkeypatch):
    """``cellsim run face`` with two frames in flight (in runs of three frames here) gives the report of
    one frame in flight: the same quality, the same simulated frames, each frame timed once and in
    order. Every frame is timed on the models with nothing in the render stage, with one frame in flight
    or two (a render working on beside the models' timing would make the loop's frames look faster)."""
    from cellsim.apps.face import app, stages
    monkeypatch.setattr(app, "CHUNK", 3)
    made, seen = [], []
    real_renderer, real_phases = app.renderer, app.frame_phases

    def renderer(*a, **k):
        made.append(real_renderer(*a, **k))
        return made[-1]

    def phases(gm, **k):
        if gm is cell:                          # (the compared PC times the same frames)
            seen.append((len(made[-1]._pending), k["gray"].copy()))
        return real_phases(gm, **k)
    monkeypatch.setattr(app, "renderer", renderer)
    monkeypatch.setattr(app, "frame_phases", phases)
    reps, grays = {}, {}
    for flight in (1, 2):
        seen.clear()
        reps[flight] = app.run(cell, frames=8, progress=False, host_procs=2, frames_in_flight=flight)
        assert isinstance(made[-1], stages.Worker) and made[-1].depth == flight
        assert [n for n, _ in seen] == [0] * 7, flight               # frames 1 to 7, none rendering meanwhile
        grays[flight] = [g for _, g in seen]
    one, two = reps[1], reps[2]
    assert one["quality"] == two["quality"] and one["simulated"] == two["simulated"]
    assert all(np.array_equal(a, b) for a, b in zip(grays[1], grays[2]))     # the same frames, in order
    assert not np.array_equal(grays[2][0], grays[2][1])
    assert two["host"]["frames_in_flight"] == 2 and one["host"]["frames_in_flight"] == 1
    # runs of three (0-2, 3-5, 6-7): each run's last two frames come back with nothing left to track (not
    # timed); one frame in flight times every frame but the clip's last
    assert one["host"]["frames_timed"] == 7 and two["host"]["frames_timed"] == 2
    for rep in (one, two):
        assert rep["host"]["steady_ms_per_frame"] > 0
    with pytest.raises(CellsimError, match="second process"):
        app.run(cell, frames=2, progress=False, host_procs=1, frames_in_flight=2)


def test_pose_normal_equations_on_the_spes_equal_numpy_and_converge(cell, device):
    """One Gauss-Newton iteration's parts from the SPE tasks equal the numpy reference; iterating from the
    previous frame's pose recovers this frame's within a fraction of a degree, outliers and all."""
    from cellsim.apps.face import pose
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, rotation_error_deg, to_camera
    m = load_model("round")
    _, tr, cam = builtin_clip(n=12, progress=False)
    rng = np.random.default_rng(1)
    idx = rng.choice(len(m.vertices), 500, replace=False)
    V = m.shape(dict(zip(("jaw", "blink", "smile"), tr.expr[10])))
    obs = project(to_camera(V[idx], tr.R[10], tr.t[10]), cam) + rng.normal(0, 1, (500, 2))
    obs[:20] += 15                                                   # outliers: Huber weights them down
    recs = pose.records(m, idx, obs)
    run = pose.SpePose(cell, device)
    h = pose.header(tr.R[9], tr.t[9], tr.expr[9], cam)
    got = run(h, recs).sum(axis=0)
    per = -(-500 // cell.spe.count)
    want = sum(pose.normals_reference(h, recs[a:a + per]) for a in range(0, 500, per))
    assert np.abs(got - want).max() <= 1e-5 * np.abs(want).max()
    R, t, e = tr.R[9], tr.t[9], tr.expr[9]
    for _ in range(4):
        R, t, e, _ = pose.solve_step(run(pose.header(R, t, e, cam), recs), R, t, e)
    assert rotation_error_deg(R, tr.R[10]) < 0.3 and np.linalg.norm(t - tr.t[10]) < 2e-3
    # the graph kept for 500 points serves other points of that count: refilled, it gives their sums
    other = pose.records(m, rng.choice(len(m.vertices), 500, replace=False), obs)
    assert np.array_equal(run(h, other), pose.SpePose(cell, device)(h, other))
    assert len(run._graphs) == 1


def _independent_makeup(frame, P, model, cam, mk):
    """Make-up drawn by code that shares nothing with the SPE path or its numpy twin: triangles chosen by
    their 3-D normals, a per-triangle rasteriser in float64 (pixel centres, perspective-correct texture
    coordinates, nearest surface by interpolated 1/z), each layer sampled by cv2.remap."""
    import cv2
    f, W, H = cam.focal, cam.width, cam.height
    S = np.stack([f * P[:, 0] / P[:, 2] + W / 2, f * P[:, 1] / P[:, 2] + H / 2], 1)
    F = model.faces
    n = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    facing = np.einsum("ij,ij->i", n, P[F].mean(1)) < 0         # towards the camera at the origin
    tris = np.nonzero(facing & ~model.eye_faces & (P[F, 2] > 0).all(1))[0]
    depth = np.full((H, W), -np.inf)
    U, V = np.zeros((H, W)), np.zeros((H, W))
    iz = 1.0 / P[:, 2]
    for t in tris:
        a, b, c = S[F[t]]
        x0, x1 = int(max(0, np.floor(min(a[0], b[0], c[0])))), int(min(W - 1, np.ceil(max(a[0], b[0], c[0]))))
        y0, y1 = int(max(0, np.floor(min(a[1], b[1], c[1])))), int(min(H - 1, np.ceil(max(a[1], b[1], c[1]))))
        if x1 < x0 or y1 < y0:
            continue
        yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1] + 0.5
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(d) < 1e-9:
            continue
        l1 = ((xx - a[0]) * (c[1] - a[1]) - (yy - a[1]) * (c[0] - a[0])) / d
        l2 = ((b[0] - a[0]) * (yy - a[1]) - (b[1] - a[1]) * (xx - a[0])) / d
        l0 = 1 - l1 - l2
        ins = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        w = np.stack([l0, l1, l2], -1) * iz[F[t]]
        z = w.sum(-1)
        sub = depth[y0:y1 + 1, x0:x1 + 1]
        win = ins & (z > sub)
        uv = model.uv[F[t]]
        sub[win] = z[win]
        U[y0:y1 + 1, x0:x1 + 1][win] = (w @ uv[:, 0])[win] / z[win]
        V[y0:y1 + 1, x0:x1 + 1][win] = (w @ uv[:, 1])[win] / z[win]
    hit = np.isfinite(depth)
    out = frame.astype(np.float64)
    for L in mk.layers:
        h, w = L.rgba.shape[:2]
        lx, ly = U * L.res - L.x0, V * L.res - L.y0
        ins = hit & (lx >= 0) & (ly >= 0) & (lx < w) & (ly < h)
        mx = np.clip(lx - 0.5, 0, w - 1).astype(np.float32)
        my = np.clip(ly - 0.5, 0, h - 1).astype(np.float32)
        c = cv2.remap(L.rgba.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        a = (c[..., 3:] / 255.0) * ins[..., None]
        out = out * (1 - a) + c[..., :3] * a
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("expr", [(0.0, 0.0, 0.0), (0.9, 0.0, 0.6)])
def test_makeup_against_a_reference_that_shares_no_code(cell, device, expr):
    """The SPE make-up and an independent drawing agree: the same pixels painted, the same colours within
    the rounding of two float orders, with the mouth closed and open."""
    from cellsim.apps.face.makeup import apply_makeup, makeup_layers
    m, cam, R, t, frame, P = _posed(expr=expr)
    tex = makeup_layers("glam")
    got, _ = apply_makeup(cell, frame, P, m, cam, tex, device)
    ref = _independent_makeup(frame, P, m, cam, tex)
    painted_got, painted_ref = (got != frame).any(2), (ref != frame).any(2)
    assert painted_ref.sum() > 5000
    assert (painted_got != painted_ref).sum() <= 0.01 * painted_ref.sum()
    diff = np.abs(got.astype(int) - ref.astype(int)).max(2)
    assert (diff > 2).sum() <= 0.01 * painted_ref.sum(), np.bincount(diff.ravel())[:8]


def test_hair_against_a_reference_that_shares_no_code(cell, device, hair_views):
    """The SPE hair blend and composite against OpenCV: the views blended in float64 (the densest covering
    view's alpha faded below half the weight, the weighted mean colour), the blended image warped onto the frame by
    cv2.warpAffine (the placement's inverse map, OpenCV's pixel-centre convention) and laid over it
    premultiplied."""
    import cv2
    from cellsim.apps.face import hair
    m, cam, R, t, frame, _ = _posed()
    db, views, w = hair_views
    rgba = np.concatenate([frame, np.full(frame.shape[:2] + (1,), 255, np.uint8)], axis=2)
    got, _ = hair.apply_hair(cell, rgba, db, R, t, cam, device)
    stack = np.stack([db[pi, yi].astype(np.float64) for pi, yi in views])
    wt = np.asarray(w, np.float64)[:, None, None]
    covering = (stack[..., 3] > 0) & (wt > 0)
    alpha = np.where(covering, stack[..., 3], 0).max(0) * np.minimum(1, (covering * wt).sum(0) / 0.5)
    weighted = (stack * wt[..., None]).sum(0)
    mix = np.zeros_like(weighted)
    has = weighted[..., 3] > 0
    mix[has, :3] = weighted[has, :3] / weighted[has, 3:] * alpha[has, None]
    mix[..., 3] = np.where(has, alpha, 0)
    blended = np.rint(mix)                                    # a blended image, as one would store it
    A = hair.placement(R, t, cam).astype(np.float64)            # frame pixel centre -> hair texel centre
    M = np.hstack([A[:, :2], (A[:, :2] @ [0.5, 0.5] + A[:, 2] - 0.5)[:, None]])
    warped = cv2.warpAffine(blended.astype(np.float32), M, (cam.width, cam.height),
                            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT)
    a = warped[..., 3:] / 255.0
    ref = np.clip(np.rint(frame * (1 - a) + warped[..., :3]), 0, 255).astype(np.uint8)
    covered = a[..., 0] > 0
    assert covered.sum() > 5000
    diff = np.abs(got[..., :3].astype(int) - ref.astype(int)).max(2)
    assert (diff > 2).sum() <= 0.01 * covered.sum(), np.bincount(diff.ravel())[:8]
    assert ((got[..., :3] != frame).any(2) & ~covered).sum() <= 0.01 * covered.sum()   # nothing drawn elsewhere


def test_a_frame_goes_tile_major_in_one_pass():
    """The app keeps its frame tile-major from the camera's frame to the hair's composite: ``rgb_to_tiles``
    is ``to_tiles`` of the frame with an opaque alpha, and ``from_tiles`` turns it back."""
    from cellsim.apps.face.makeup import from_tiles, rgb_to_tiles, to_tiles
    f = np.random.default_rng(3).integers(0, 256, (96, 160, 3), np.uint8)
    rgba = np.concatenate([f, np.full((96, 160, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(rgb_to_tiles(f), to_tiles(rgba))
    assert np.array_equal(from_tiles(rgb_to_tiles(f), 160, 96), rgba)
    # written into the caller's buffers (the render stage's shared frame slots)
    flat, rows = np.zeros(96 * 160 * 4, np.uint8), np.zeros((96, 160, 4), np.uint8)
    assert rgb_to_tiles(f, out=flat) is flat and np.array_equal(flat, to_tiles(rgba))
    assert from_tiles(flat, 160, 96, out=rows) is rows and np.array_equal(rows, rgba)


def test_vertex_normals_equal_a_loop_over_the_triangles():
    """``render.vertex_normals`` (coordinate columns, bincount) gives, on the posed models, the area-weighted
    normals of a plain loop over the triangles (np.cross, np.add.at): the same to 1e-12, and the normals
    face the camera on the front of the face (the visibility's facing test reads them)."""
    from cellsim.apps.face.clip import builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import to_camera, vertex_normals
    from cellsim.apps.face.track import EXPR
    _, truth, cam = builtin_clip(n=3, progress=False)
    for name in ("round", "oval"):
        m = load_model(name)
        P = to_camera(m.shape(dict(zip(EXPR, truth.expr[2]))), truth.R[2], truth.t[2])
        acc = np.zeros_like(P)
        fn = np.cross(P[m.faces[:, 1]] - P[m.faces[:, 0]], P[m.faces[:, 2]] - P[m.faces[:, 0]])
        for c in range(3):
            np.add.at(acc, m.faces[:, c], fn)
        want = acc / np.linalg.norm(acc, axis=1, keepdims=True)
        got = vertex_normals(P, m.faces)
        assert np.abs(got - want).max() < 1e-12
        front = (got * P / np.linalg.norm(P, axis=1, keepdims=True)).sum(1) < -0.25
        assert 0.3 < front.mean() < 0.9


def test_visibility_at_the_candidates_is_the_whole_frames():
    """``track.visible`` reads the z-buffer only at the candidate vertices' pixels (facing, not an eyeball,
    among those wanted): over the clip's poses it gives what reading the whole frame's rasterisation at
    every vertex gives."""
    from cellsim.apps.face.clip import CLIP_FRAMES, builtin_clip
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import project, rasterise, to_camera, vertex_normals
    from cellsim.apps.face.track import EXPR, _inside, visible
    _, truth, cam = builtin_clip(n=CLIP_FRAMES, progress=False)
    m = load_model(truth.model)
    eye = np.zeros(len(m.vertices), bool)
    eye[np.unique(m.faces[m.eye_faces])] = True
    for k in range(0, CLIP_FRAMES, 30):
        V = m.shape(dict(zip(EXPR, truth.expr[k])))
        P = to_camera(V, truth.R[k], truth.t[k])
        x = project(P, cam)
        n = vertex_normals(P, m.faces)
        facing = (n * P / np.linalg.norm(P, axis=1, keepdims=True)).sum(1) < -0.25
        xi = np.clip(x[:, 0].astype(int), 0, cam.width - 1)
        yi = np.clip(x[:, 1].astype(int), 0, cam.height - 1)
        tri, bary = rasterise(P, m.faces, cam)
        t_at, b_at = tri[yi, xi], bary[yi, xi]
        ok = t_at >= 0
        F = m.faces[np.maximum(t_at, 0)]
        owner = ok & (F == np.arange(len(V))[:, None]).any(1)
        near = ok & (np.abs((P[F, 2] * b_at).sum(1) - P[:, 2]) < 0.004)
        want = facing & ~eye & (owner | near) & _inside(x, cam)
        got = visible(m, V, truth.R[k], truth.t[k], cam, among=_inside(x, cam))
        assert np.array_equal(got, want) and 500 < got.sum() < len(V)


def test_the_seeding_candidates_on_the_device_are_numpys(cell, device):
    """``track.seed_candidates`` on the device (the PPE's counted steps: the z-buffer read, SURFACE, and the
    gap test, GAP) offers the candidates its numpy path (``render.surface_at``, a k-d tree's nearest
    distances) offers, in the same order, with the same visibility, on tracked frames of the clip, with
    and without points kept (the gap test then refuses candidates)."""
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.track import PROBES, Tracker, _posed, seed_candidates
    clip, truth, cam = builtin_clip(n=5, progress=False)
    tr = Tracker(cell, clip[0], cam, first_chin(truth, cam), device=device, variant="host")
    for k in range(1, 5):
        tr.step(clip[k])
        st = tr.st
        gray = cv2.cvtColor(clip[k], cv2.COLOR_RGB2GRAY)
        posed = _posed(st, cam)
        for keep in (slice(None), slice(0, 0)):
            got = [seed_candidates(st, gray, cam, st.idx[keep], st.pos[keep], PROBES, posed, dev)
                   for dev in (None, device)]
            assert np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[0][1], got[1][1])
            assert len(got[1][1]) > 50
    # with every point kept, the gap test leaves fewer candidates than with none
    assert len(seed_candidates(st, gray, cam, st.idx, st.pos, None, posed, device)[1]) < \
        len(seed_candidates(st, gray, cam, st.idx[:0], st.pos[:0], None, posed, device)[1])


# ------------------------------------------------------------------------------------------ the two host stages
@pytest.fixture(scope="module")
def stage_setup(cell, device):
    from cellsim.apps.face import hair as hairmod
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.makeup import makeup_layers
    clip, truth, cam = builtin_clip(n=6, progress=False)
    return clip, cam, first_chin(truth, cam), makeup_layers("glam"), hairmod.database("bob", progress=False)


def test_the_renders_ppe_work_is_counted_at_the_frames_sizes(cell, pc, stage_setup):
    """The render's PPE work is charged as the kernels that do it (host.cl), at the sizes the frame's
    own graphs were built from: the make-up's binning (BIN, per triangle, its (tile, triangle) entries
    those of the tiles the plan draws) and, before any hair tile, the hair's placement, the four views'
    cover and the tiles tested (fns 26 to 28: one pose, the level's blocks, the cover's footprint's
    tiles, as ``hair_footprint`` gives them), which the hair's SPE tasks wait for."""
    from cellsim.apps.face import hair as hairmod
    from cellsim.apps.face.makeup import makeup_graph, makeup_plan
    from cellsim.apps.face.model import load_model
    from cellsim.machine import graph_machine
    from cellsim.sim import simulate
    _, cam, _, tex, db = stage_setup
    m, _, R, t, _, P = _posed()
    for mach in (cell, graph_machine(pc)):
        L = makeup_plan(mach, P, m, cam, tex)
        g = makeup_graph(mach, None, P, m, cam, tex, plan=L)[0]
        calls = g["project and bin"].calls
        assert [(c.fn, c.units) for c in calls] == [(19, len(P)), (14, len(P)), (15, len(m.faces))]
        assert L.binned == ((32, int(L.desc[:, 2].sum())),) and L.binned[0][1] > len(L.R)
        views, w, A = hairmod.hair_place(R, t, cam)
        fp = hairmod.hair_footprint(db, views, A, cam)
        h = hairmod.hair_graph(mach, None, db, views, w, A, cam, footprint=fp)[0]
        step = h.tasks[0]
        assert not step.is_spe and all(step.index in x.deps for x in h.tasks if x.is_spe)
        blocks = (hairmod.HS >> fp[0]) // hairmod.COVER_BLOCK
        assert [(c.fn, c.units) for c in step.calls] == [(26, 1), (27, blocks ** 2), (28, fp[3])]
        assert fp[3] > len(fp[1]) > 50
        timed = cell if mach is cell else pc
        spans = {r["task"]: r for r in simulate(h, timed).tasks}
        ppe = spans[step.name]
        assert ppe["end"] > ppe["start"] + 1000, mach.name          # microseconds of PPE work, counted
        assert all(spans[x.name]["start"] >= ppe["end"] for x in h.tasks if x.is_spe)
        binning = {r["task"]: r for r in simulate(g, timed).tasks}["project and bin"]
        assert binning["end"] > binning["start"] + 10_000, mach.name


def test_the_render_stage_in_a_second_process_gives_the_same_frames(cell, device, stage_setup):
    """With the render stage in a worker process (``stages.Worker``), with one frame in flight or two, each
    frame comes back in order with the pixels, placement and graphs that rendering it here gives
    (``stages.Inline``); the worker is another process. With two in flight the last two frames are
    collected after the clip's last is tracked (no frame time)."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.track import Tracker
    from cellsim.sim import simulate
    clip, cam, chin, tex, db = stage_setup
    got = {}
    for procs, depth in ((1, 1), (2, 1), (2, 2)):
        tr = Tracker(cell, clip[0], cam, chin, device=device, variant="host")
        with stages.renderer(procs, cell, tr.st.model, cam, tex, db, device, "host", depth=depth) as stage:
            if procs == 2:
                assert stage._proc.pid != __import__("os").getpid() and stage._proc.poll() is None
            got[procs, depth] = [(fr.k, fr.rendered, fr.job, fr.seconds, stage.graphs(), fr.latency)
                                 for fr in stages.frames(tr, stage, clip)]
    for depth in (1, 2):
        two = got[2, depth]
        assert [g[0] for g in two] == list(range(len(clip))) == [g[0] for g in got[1, 1]]
        for (k, a, ja, sa, ga, la), (_, b, jb, sb, gb, lb) in zip(got[1, 1], two):
            assert np.array_equal(a.rgba, b.rgba) and np.array_equal(a.P, b.P) and np.array_equal(ja.R, jb.R)
            # a frame's latency runs from the start of its own tracking, its frame time from a later one's
            assert la > 0 and lb > 0 and (sb is None or lb >= sb) and (sa is None or la >= sa)
            assert a.views == b.views and np.array_equal(a.A, b.A)
            assert (sa is None) == (k == len(clip) - 1) and (sb is None) == (k >= len(clip) - depth)
            assert set(ga) == set(gb) == {"makeup", "hair"}
            for name in ga:
                assert simulate(ga[name], cell).makespan_ns == simulate(gb[name], cell).makespan_ns
        # the frames differ from one another (a stage that rendered one pose throughout would pass the above)
        assert not np.array_equal(two[1][1].rgba, two[4][1].rgba)


def test_the_render_graphs_built_again_are_the_graphs_that_ran(cell, device, stage_setup):
    """The app times a worker's frame on graphs built again from the frame's set-up
    (``stages.render_graphs``) instead of the worker's own: over frames of the clip at tracked poses they
    are the graphs ``render_frame`` ran, task by task (name, kernel, dependencies, declared regions, the
    PPE's calls, the parameters, every record and list element of every plan), and time the same."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.track import Tracker
    from cellsim.runtime.executor import encode_plan
    from cellsim.sim import simulate
    clip, cam, chin, tex, db = stage_setup
    tr = Tracker(cell, clip[0], cam, chin, device=device, variant="host")
    model = tr.st.model
    compared = 0
    for k in range(1, len(clip)):
        res = tr.step(clip[k])
        job = stages.prepare(cell, stages.Job(k, clip[k], res.R.copy(), res.t.copy(), np.array(res.expr, float)),
                             model, cam, tex, db)
        _, ran = stages.render_frame(cell, job, model, cam, tex, db, device, "host")
        again = stages.render_graphs(cell, job, model, cam, tex, db)
        assert set(ran) == set(again) == {"makeup", "hair"}
        for name in ran:
            a, b = ran[name], again[name]
            assert len(a.tasks) == len(b.tasks) > 1
            for ta, tb in zip(a.tasks, b.tasks):
                assert (ta.name, ta.kernel, ta.deps, ta.calls) == (tb.name, tb.kernel, tb.deps, tb.calls)
                assert [(r.ea, r.size) for r in ta.reads] == [(r.ea, r.size) for r in tb.reads]
                assert [(r.ea, r.size) for r in ta.writes] == [(r.ea, r.size) for r in tb.writes]
                if ta.is_spe:
                    assert all(np.array_equal(x, y) for x, y in zip(encode_plan(ta, 0), encode_plan(tb, 0))), ta.name
                    assert np.array_equal(np.asarray(ta.params), np.asarray(tb.params))
            assert simulate(a, cell).makespan_ns == simulate(b, cell).makespan_ns
            compared += 1
    assert compared == 2 * (len(clip) - 1)


def test_the_hairs_kept_arena_renders_what_a_new_one_renders(cell, device, stage_setup):
    """A render stage keeps the hair's main memory from frame to frame (``runtime.Arena``), so that the
    database views two frames share are not copied again: over frames whose views repeat, change and come
    back, each frame's pixels are those a new arena gives, and the views were held where they repeat: also
    when the frame's hair tiles differ (the views are laid out before the tile list)."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import rotation
    from cellsim.runtime import Arena
    clip, cam, chin, tex, db = stage_setup
    model = load_model("round")
    arena = Arena()
    held, kept, tiles = [], [], []
    # the same views at another roll and place (other tiles, so another tile list), then new views
    for k, (yaw, roll, x) in enumerate(((-2, 0, 0.0), (-4, 6, 0.01), (27, 0, 0.0), (29, -5, -0.01), (-2, 0, 0.0))):
        job = stages.Job(k, clip[k], rotation(yaw, 5, roll), np.array([x, 0.0, 0.6]), np.zeros(3))
        got, g = stages.render_frame(cell, job, model, cam, tex, db, device, "host", arena)
        held.append(sorted(arena.held))
        kept.append(sorted(arena.kept))
        tiles.append(g["hair"].memory.regions["tiles"].size)
        want, _ = stages.render_frame(cell, job, model, cam, tex, db, device, "host")
        assert np.array_equal(got.rgba, want.rgba), k
    assert len(held[0]) == 4 and held[0] == held[1] != held[2]
    assert tiles[0] != tiles[1] and tiles[2] != tiles[3]
    assert kept[0] == [] and kept[1] == held[0] and kept[2] == [] and kept[3] == held[2] and kept[4] == []


def test_the_render_worker_holds_at_most_its_frames_in_flight(cell, stage_setup):
    """``Worker.submit`` refuses a frame beyond its ``depth`` in flight (its frame slot would be the
    uncollected frame's), and ``result`` gives the frames back oldest first."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.model import load_model
    clip, cam, chin, tex, db = stage_setup
    with pytest.raises(CellsimError, match="1 or 2"):
        stages.Worker(cell, load_model("round"), cam, tex, None, "host", graphs=False, depth=3)
    with stages.Worker(cell, load_model("round"), cam, tex, None, "host", graphs=False, depth=2) as w:
        jobs = [stages.Job(k, clip[k], np.eye(3), np.array([0.0, 0.0, 0.5]), np.zeros(3)) for k in range(3)]
        w.submit(jobs[0])
        w.submit(jobs[1])
        with pytest.raises(CellsimError, match="2 frames in flight"):
            w.submit(jobs[2])
        first = w.result().rgba
        w.submit(jobs[2])
        second, third = w.result().rgba, w.result().rgba
    with stages.Worker(cell, load_model("round"), cam, tex, None, "host", graphs=False) as w:
        for want, job in zip((first, second, third), jobs):
            w.submit(job)
            assert np.array_equal(w.result().rgba, want)
    assert not np.array_equal(first, second)
    # a render that fails is collected with its error, and the frame behind it still comes back; a worker
    # that dies names the oldest frame in flight
    with stages.Worker(cell, load_model("round"), cam, tex, None, "host", graphs=True, depth=2) as w:
        w.submit(stages.Job(7, clip[1][:10], jobs[1].R, jobs[1].t, jobs[1].expr))   # not a frame of this camera
        w.submit(jobs[1])
        with pytest.raises(CellsimError, match="render worker failed at frame 7"):
            w.result()
        assert np.array_equal(w.result().rgba, second) and set(w.graphs()) == {"makeup"}
        w.submit(jobs[0])
        w.submit(jobs[2])
        w._proc.kill()
        with pytest.raises(CellsimError, match="ended at frame 0"):
            w.result()


def test_the_graphs_from_the_trackers_set_up_are_the_graphs_from_the_pose(cell, pc, stage_setup):
    """The render's set-up made in the tracker's process (``stages.prepare``: the make-up's task layout, the
    hair's footprint) and pickled to the worker builds the make-up and hair graphs that the pose alone
    builds (what ``timing.py`` builds when it is not handed the graphs that ran): every task's steps,
    regions and dependencies, and the models' times, on both machines and three poses."""
    import pickle
    from cellsim.apps.face import hair as hairmod, stages
    from cellsim.apps.face.makeup import makeup_graph
    from cellsim.apps.face.model import load_model
    from cellsim.apps.face.render import rotation
    from cellsim.machine import graph_machine
    from cellsim.sim import simulate
    clip, cam, chin, tex, db = stage_setup
    model = load_model("round")

    def same(a, b, m):
        assert [(t.name, t.deps, t.reads, t.writes, t.plan.steps if t.plan else None) for t in a.tasks] == \
            [(t.name, t.deps, t.reads, t.writes, t.plan.steps if t.plan else None) for t in b.tasks]
        assert simulate(a, m).makespan_ns == simulate(b, m).makespan_ns
    for m, timed in ((cell, cell), (graph_machine(pc), pc)):
        for k, (yaw, pitch, roll) in enumerate(((0, 0, 0), (25, -8, 12), (-30, 10, -20))):
            job = stages.Job(k, clip[0], rotation(yaw, pitch, roll), np.array([0.0, 0.0, 0.6]),
                             np.array([0.2, 0.0, 0.4]))
            prep = pickle.loads(pickle.dumps(stages.prepare(m, job, model, cam, tex, db).prep))
            P = prep["P"]
            got = makeup_graph(m, None, P, model, cam, tex, plan=prep["makeup"])[0]
            same(got, makeup_graph(m, None, P, model, cam, tex)[0], timed)
            views, w, A = prep["place"]
            got = hairmod.hair_graph(m, None, db, views, w, A, cam, footprint=prep["footprint"])[0]
            assert len([t for t in got.tasks if t.is_spe]) == m.spe.count and not got.tasks[0].is_spe
            same(got, hairmod.hair_graph(m, None, db, views, w, A, cam)[0], timed)


def test_a_set_up_the_tracker_refuses_names_its_frame(cell, device, stage_setup, monkeypatch):
    """The render's set-up is made in the tracker's process before a job goes to the worker
    (``stages.prepare``, while the frame before is rendered): one that fails is an error naming that
    frame, after every frame before it, with one frame in flight or two."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.track import Tracker
    clip, cam, chin, tex, db = stage_setup
    real = stages.prepare

    def refuse(machine, job, *a):
        if job.k == 3:
            raise CellsimError("no tiles for this pose")
        return real(machine, job, *a)
    monkeypatch.setattr(stages, "prepare", refuse)
    for depth in (1, 2):
        tr = Tracker(cell, clip[0], cam, chin, device=device, variant="host")
        seen = []
        with stages.Worker(cell, tr.st.model, cam, tex, db, "host", graphs=False, depth=depth) as w:
            with pytest.raises(stages.FrameError, match="no tiles") as e:
                for fr in stages.frames(tr, w, clip[:6]):
                    seen.append(fr.k)
        assert e.value.frame == 3 and seen == [0, 1, 2], depth


def test_a_render_that_fails_in_the_worker_names_its_frame(cell, device, stage_setup):
    """A render that fails in the worker is this process's error, naming the frame; the worker serves the
    next frame. A worker that dies is an error naming the frame in flight."""
    from cellsim.apps.face import stages
    from cellsim.apps.face.model import load_model
    clip, cam, chin, tex, db = stage_setup
    with stages.Worker(cell, load_model("round"), cam, tex, db, "host", graphs=False) as w:
        good = stages.Job(1, clip[1], np.eye(3), np.array([0.0, 0.0, 0.5]), np.zeros(3))
        w.submit(stages.Job(7, clip[1][:10], good.R, good.t, good.expr))         # not a frame of this camera
        with pytest.raises(CellsimError, match="render worker failed at frame 7"):
            w.result()
        w.submit(good)
        assert w.result().rgba.shape == (cam.height, cam.width, 4)
        w.submit(good)
        w._proc.kill()
        with pytest.raises(CellsimError, match="ended at frame 1"):
            w.result()


def test_the_trackers_visibility_is_counted_on_the_models(cell, pc, device):
    """The z-buffer read at the tracker's points and candidates runs every frame: the models time it as
    the PPE's (a PC core's) step, the expression's blend shapes (host.cl fn 19), the facing test (fn 17),
    the vertices projected (fn 14) and SURFACE (fn 16) at the frame's own size, before the re-seeding that
    uses it; the re-seeding's gap test (fn 20) is charged for the candidates it measured against the kept
    points, and its Shi-Tomasi scores for every candidate scored, not only the points seeded; the matched
    points' sub-pixel peaks (fn 18) come first. The bookkeeping between is charged at the sizes the
    frame ran: each round's records (fn 25), every matched point's residual and their median (fns 12 and
    21) after each round, the kept points taken out of the candidates (fn 22), the candidates' order (fn
    23), the keep test's median (fn 21) and the greedy placement over the candidates it examined (fn 24)."""
    from cellsim.apps.face.clip import builtin_clip, first_chin
    from cellsim.apps.face.pose import timing_graph
    from cellsim.apps.face.track import Tracker
    from cellsim.machine import graph_machine
    from cellsim.sim import simulate
    clip, truth, cam = builtin_clip(n=4, progress=False)
    tr = Tracker(cell, clip[0], cam, first_chin(truth, cam), device=device, variant="host")
    res = tr.step(clip[1])
    nv, nt, npx = res.visibility
    assert (nv, nt) == (len(tr.st.model.vertices), len(tr.st.model.faces)) and 1000 < npx < 4000
    for m in (cell, pc):
        gm = graph_machine(m)
        g = timing_graph(gm, res.pose_points, 3, res.reseeded, len(res.templates), visibility=res.visibility,
                         width=cam.width, height=cam.height, scored=res.scored, gap=res.gap, seeding=res.seeding)
        step = g["pose visibility"]
        assert [(c.kernel, c.fn, c.units) for c in step.calls] == [("host", 19, nv), ("host", 17, nt),
                                                                   ("host", 14, nv), ("host", 16, nt)]
        assert step.index in g.ancestors(g["pose re-seed"].index)
        kept, cands, cells = res.gap
        assert 400 < kept <= len(res.templates) and cands > res.scored and cells > 1000
        kept_v, facing_c, nv_s, examined, fitted = res.seeding
        assert kept_v == kept and facing_c > cands and nv_s == nv and 0 < res.reseeded <= examined <= 400
        assert kept <= fitted <= len(res.templates) and fitted >= int(res.ok.sum())
        c = g["pose re-seed"].calls
        assert [(x.kernel, x.fn, x.units) for x in c] == [
            ("host", 22, facing_c), ("host", 20, cands), ("host", 13, res.scored), ("host", 23, res.scored),
            ("host", 21, fitted), ("host", 24, examined), ("stream", 0, 64 * len(res.templates))]
        assert res.scored > res.reseeded
        pk = g["pose peaks"].calls
        assert [(x.kernel, x.fn, x.units) for x in pk] == [("host", 18, len(res.templates)),
                                                           ("host", 25, res.pose_points[0])]
        for r, n in enumerate(res.pose_points):         # every matched point's residual, and their median
            calls = [(x.kernel, x.fn, x.units) for x in g[f"pose residuals {r}"].calls]
            nxt = [("host", 25, res.pose_points[r + 1])] if r + 1 < len(res.pose_points) else []
            assert calls == [("host", 12, res.pose_points[0]), ("host", 21, res.pose_points[0]), *nxt]
        assert g["pose peaks"].index in g.ancestors(g[f"pose0.0 solve"].index)
        bare = timing_graph(gm, res.pose_points, 3, res.reseeded, len(res.templates))
        ms, ms_bare = (simulate(x, m).makespan_ns / 1e6 for x in (g, bare))
        assert ms > ms_bare + 0.2, m.name              # about 6,300 triangles' worth of PPE work
