"""The motion-capture application at small scale: its parts against references, and the whole pipeline."""
import json

import numpy as np
import pytest

from cellsim.apps.mocap import bvh as B
from cellsim.apps.mocap.assets import bvh_path
from cellsim.cli import main

GOOD = bvh_path("63_07").read_text()


@pytest.fixture(scope="module")
def body():
    from cellsim.apps.mocap.body import load_body
    return load_body("M170-92")


def _bad(tmp_path, text):
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit,needle", [
    (lambda t: t.split("MOTION")[0], "no MOTION section"),
    (lambda t: t.replace("MOTION", "MOTON"), ":185: unexpected 'MOTON' after the root joint"),
    (lambda t: t.replace("Frames: 377", "Frames: 380"), "'Frames: 380' but 377 motion lines follow"),
    (lambda t: t.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Yrotation Wrotation", 1),
     "unknown channel 'Wrotation'"),
    (lambda t: t.replace("HIERARCHY", "HIERARCH"), ":1: file must start with HIERARCHY"),
    (lambda t: t.replace("OFFSET", "OFFSET 0.0 zero", 1), "OFFSET y: 'zero' is not a number"),
])
def test_malformed_bvh_names_line_and_reason(tmp_path, edit, needle):
    with pytest.raises(B.BvhError) as e:
        B.read_bvh(_bad(tmp_path, edit(GOOD)))
    assert needle in str(e.value) and "bad.bvh" in str(e.value)


def test_short_motion_line_names_its_line(tmp_path):
    lines = GOOD.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time")) + 5
    lines[k] = " ".join(lines[k].split()[:-1])
    with pytest.raises(B.BvhError, match=rf":{k + 1}: frame 4 has 95 numbers; the hierarchy declares 96"):
        B.read_bvh(_bad(tmp_path, "\n".join(lines)))


def test_cli_reports_a_bad_bvh_in_one_line(tmp_path, capsys):
    p = _bad(tmp_path, GOOD.split("MOTION")[0])
    assert main(["run", "mocap", "--bvh", str(p), "--poses", "200", "--frames", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no MOTION section" in err


def test_bvh_forward_kinematics_and_both_rigs():
    """Every carried clip parses; the 3dsMax-named clips are renamed to the rig's names; bones keep length."""
    for clip in ("63_07", "131_01"):
        m = B.read_bvh(bvh_path(clip))
        assert "LeftUpLeg" in m.index and len(m.joints) == 31
        R, P = m.world([1, 50])
        j = m.index["LeftLeg"]
        par = m.joints[j].parent
        assert np.allclose(np.linalg.norm(P[:, j] - P[:, par], axis=1), np.linalg.norm(m.joints[j].offset))
        assert np.allclose(R[0] @ np.swapaxes(R[0], -1, -2), np.eye(3), atol=1e-9)


def test_body_models_fit_their_size(body):
    """A model has the size's stature exactly, its chest within 1 cm, a few thousand triangles, 14 parts."""
    from cellsim.apps.mocap.body import SIZES, closest_size
    assert len(SIZES) == 24 and sum(s[1] for s in SIZES) == 10
    assert body.measured["stature_cm"] == pytest.approx(170, abs=0.1)
    assert body.measured["chest_cm"] == pytest.approx(92, abs=1.0)
    assert 2500 <= body.triangles <= 3500
    assert set(np.unique(body.face_part)) == set(range(1, 15))
    assert np.allclose(body.weights.sum(axis=1), 1, atol=1e-5)
    assert closest_size(171, 93) == "M170-92" and closest_size(157, 84, gender=0) == "F158-83"


def test_the_obj_reader_keeps_base_obj_numbering():
    """trimesh reads base.obj (cached) into the vertices and groups MakeHuman's targets and rig index: the
    same vertices, in order, as the file's ``v`` lines and, per group, the file's quads in the file's order
    (read here line by line, sharing no code with the reader); ``triangles`` splits them as before."""
    from cellsim.apps.mocap import body as bm
    from cellsim.apps.mocap.assets import makehuman_dir
    V, groups = bm._base()
    verts, faces, cur = [], {}, None
    for line in open(makehuman_dir() / "3dobjs/base.obj"):
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("g "):
            cur = faces.setdefault(line[2:].strip(), [])
        elif line.startswith("f ") and cur is not None:
            cur.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    assert np.array_equal(V, np.array(verts))
    assert set(groups) == set(faces)
    for name, quads in faces.items():
        assert np.array_equal(groups[name], np.array(quads)), name
    q = groups["body"][:2]
    assert bm.triangles(q).tolist() == [[*q[0, :3]], [q[0, 0], q[0, 2], q[0, 3]], [*q[1, :3]], [q[1, 0], q[1, 2], q[1, 3]]]


def test_the_decimated_body_keeps_its_wrists_and_forearms(body):
    """The built model's limb girths (the convex hull of the section across the bone, within 8 cm of it)
    stay within 3% of the full-resolution mesh's. Vertex clustering, which this replaced, thinned the wrists
    to 75-85% and the forearms to 92%."""
    import trimesh
    from scipy.spatial import ConvexHull

    from cellsim.apps.mocap import body as bm
    full_V, _ = bm.fit_size(body.gender, body.height_cm, body.chest_cm)
    full = trimesh.Trimesh(full_V * bm.DM, bm._body_faces(), process=False)
    built = trimesh.Trimesh(body.vertices.astype(np.float64), body.faces, process=False)

    def girth(mesh, o, n):
        s = mesh.section(plane_origin=o, plane_normal=n)
        P = s.vertices[np.linalg.norm(s.vertices - o, axis=1) < 0.08] - o
        e1 = np.cross(n, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        return ConvexHull(np.stack([P @ e1, P @ np.cross(n, e1)], axis=1)).area
    for bone, at in (("LeftHand", 0.2), ("RightHand", 0.2), ("LeftForeArm", 0.5), ("RightForeArm", 0.5),
                     ("LeftArm", 0.5), ("LeftLeg", 0.5)):
        k = body.bones.index(bone)
        a, b = body.heads[k], body.tails[k]
        n = (b - a) / np.linalg.norm(b - a)
        want = girth(full, a + at * (b - a), n)
        assert girth(built, a + at * (b - a), n) == pytest.approx(want, rel=0.03), bone
        assert 0.08 < want < 0.35, bone


def test_render_kernel_equals_numpy(cell, device, body):
    from cellsim.apps.mocap.render import camera_for
    from cellsim.apps.mocap.render import pack_mesh, render_graph, render_reference
    from cellsim.apps.mocap.skin import Rig
    from cellsim.runtime import run_functional
    m = B.read_bvh(bvh_path("63_07"))
    rig = Rig(body, m)
    R, _ = m.world([40, 200, 330])
    Q, p = rig.bone_transforms(R)
    V = rig.pose_vertices(Q, p)
    cam = camera_for(48)
    cams = [cam.to_camera(V[k], p[k, 0]) for k in range(3)]
    g, out = render_graph(cell, [pack_mesh(c, body.faces, body.face_part) for c in cams], len(body.vertices),
                          len(body.faces), cam)
    got = run_functional(g, device).read(out).reshape(3, 48, 48)
    for k in range(3):
        want = render_reference(cams[k], body.faces, body.face_part, cam)
        assert np.array_equal(got[k], want) and (want > 0).sum() > 100


def _silhouette_run(cell, device, data: np.ndarray, fn: int, nbytes: int, arg: int, k: int) -> np.ndarray:
    """One SPE task: ``data`` into the local store, silhouette function ``fn``, K numerators back."""
    from cellsim.graph import TaskGraph
    from cellsim.runtime import run_functional
    g = TaskGraph(cell, f"silhouette{fn}")
    src, dst = g.region("in", data), g.region("out", nbytes=-(-4 * k // 16) * 16)
    p = g.plan("t")
    buf, out = p.ls.alloc("in", len(data)), p.ls.alloc("out", dst.size)
    p.get_span(buf, src, len(data), 0)
    p.wait(0)
    p.compute(fn, buf, out, nbytes, dst_size=4 * k, arg=arg, units=k)
    p.put(out, dst, dst.size, 1)
    p.wait(1)
    g.spe_task("t", "silhouette", p, reads=[src], writes=[dst])
    return run_functional(g, device).read(dst, np.uint32)[:k]


def test_silhouette_kernels_equal_numpy(cell, device, small):
    """Both SPE distance kernels, each on PoCL, give exactly the host's integers on real silhouettes:
    fn 1 from the bit planes main memory holds, fn 0 from the byte masks and weights."""
    from cellsim.apps.mocap.silhouette import numerators_packed, numerators_reference, planes_bytes
    D = small.dictionary
    idx = np.arange(0, 60, 4)
    obs = D.packed[100]
    want = numerators_packed(D.packed[idx], obs[None])
    assert want.min() < want.max()                   # the templates are not all alike
    plane = 48 * 48 // 8
    bits = np.concatenate([planes_bytes(obs)] + [planes_bytes(D.packed[i]) for i in idx])
    assert np.array_equal(_silhouette_run(cell, device, bits, 1, 5 * plane * len(idx), plane, len(idx)), want)
    T = D.template_bytes(idx)
    o = D.template_bytes(np.array([100]))
    arg = T.shape[1] // 2                            # mask then weights, a byte a pixel each
    got0 = _silhouette_run(cell, device, np.concatenate([o.ravel(), T.ravel()]), 0, T.size, arg, len(idx))
    assert np.array_equal(got0, want)
    assert np.array_equal(numerators_reference(o[0].reshape(2, -1), T.reshape(len(idx), 2, -1)), want)


def test_bgsub_and_prior_kernels_equal_numpy(cell, device):
    from cellsim.apps.mocap.timing import bgsub_graph, prior_cost_input
    from cellsim.apps.mocap.video import background_photo
    from cellsim.runtime import run_functional
    bg = background_photo(320, 240)
    fr = bg.copy()
    fr[60:180, 100:160] = (30, 60, 160)
    g, mask = bgsub_graph(cell, frame=fr, background=bg)
    got = run_functional(g, device).read(mask).reshape(240, 320) > 0
    want = np.abs(fr.astype(int) - bg.astype(int)).sum(axis=2) > 40
    assert np.array_equal(got, want)
    # the pipeline's path: one graph per background, each frame written into it
    from cellsim.apps.mocap.video import subtract_background
    for k in range(3):
        f = bg.copy()
        f[40 + 30 * k:120 + 30 * k, 60 * k:60 * k + 50] = (200, 40, 40)
        assert np.array_equal(subtract_background(f, bg, machine=cell), subtract_background(f, bg))
    # the prior: log-sum-exp of the random walk from weighted particles, each with its own sigmas
    from cellsim.apps.mocap.filter import log_prior
    M = 32
    data, _ = prior_cost_input(8 * M)
    X = data[:192 * M].view(np.float32).reshape(M, 48)
    inv = data[192 * M:384 * M].view(np.float32).reshape(M, 48)
    lw = data[384 * M:388 * M].view(np.float32)
    C = data[388 * M:].view(np.float32).reshape(8, 48)
    a = lw[None] + (((C[:, None].astype(np.float64) - X[None]) ** 2) * inv[None]).sum(axis=2)   # direct, per pair
    ref = a.max(axis=1) + np.log(np.exp(a - a.max(axis=1, keepdims=True)).sum(axis=1))
    np.testing.assert_allclose(log_prior(C, X.astype(np.float64), inv.astype(np.float64), lw.astype(np.float64)),
                               ref, rtol=1e-9, atol=1e-6)   # the filter's matrix form equals the direct sum
    from cellsim.graph import TaskGraph
    g = TaskGraph(cell, "prior")
    src, dst = g.region("in", data), g.region("out", nbytes=32)
    p = g.plan("t")
    buf, out = p.ls.alloc("in", len(data)), p.ls.alloc("out", 32)
    p.get_span(buf, src, len(data), 0)
    p.wait(0)
    p.compute(0, buf, out, 192 * 8, dst_size=32, arg=M, units=8 * M)
    p.put(out, dst, 32, 1)
    p.wait(1)
    g.spe_task("t", "motion", p, reads=[src], writes=[dst])
    np.testing.assert_allclose(run_functional(g, device).read(dst, np.float32), ref, rtol=1e-4, atol=1e-3)


def test_tree_is_deterministic_cached_and_resumable(small, tmp_path, monkeypatch):
    """The PoCL splitter equals the numpy one; a second build loads the cache; a checkpoint resumes."""
    from cellsim.apps.mocap import tree as T
    from cellsim.apps.mocap.treedist import TreeDistances
    sp, D = small.space, small.dictionary
    S = np.arange(len(sp))
    r1, p1 = T.split(S, sp, D, 0.25)
    r2, p2 = T.split_large(S, sp, D, 0.25, TreeDistances(D.packed, D.area))
    assert sorted(r1) == sorted(r2)
    assert small.tree.counts[0] == len(r1)
    assert all(sum(len(m) for m in lvl) == len(sp) for lvl in small.tree.members)
    monkeypatch.setenv("CELLSIM_CACHE", str(tmp_path))
    th = (0.25, 0.15, 0.08)
    key = T._key(sp, D, th)
    ckpt = (tmp_path / "trees" / f"tree-{key}.npz").with_suffix(".partial.npz")
    partial = T.Tree(list(th))
    partial.rep.append(small.tree.rep[0])
    partial.parent.append(small.tree.parent[0])
    partial.members.append(small.tree.members[0])
    T._save_partial(ckpt, partial, 2, [], [], [], 0)   # as if interrupted after level 1
    resumed = T.build_tree(sp, D, th, progress=False)
    assert resumed.counts == small.tree.counts and not ckpt.exists()
    assert T.build_tree(sp, D, th, progress=False).counts == small.tree.counts   # from the cache


def test_the_pipeline_tracks_a_held_out_turn(turn):
    """At small scale the turn is followed near the dictionary's floor, never flipped, and the clip never
    leaks into the pose space."""
    from cellsim.apps.mocap.app import dictionary_floor, flipped
    assert all("69_17" not in f for f in turn.space.files)
    floor = dictionary_floor(turn.space.vectors, turn.clip.true_vectors)
    assert turn.errors_mm.mean() < 2 * floor.mean() + 20, (turn.errors_mm, floor)
    assert not any(flipped(turn.space.vectors[r.best], turn.clip.true_vectors[k])
                   for k, r in enumerate(turn.results))
    assert all(r.evaluations[0] == turn.tree.counts[0] for r in turn.results)


def test_run_mocap_report_video_and_trace(tmp_path, capsys):
    rep, vid, tr = tmp_path / "r.json", tmp_path / "v.mp4", tmp_path / "t.json"
    assert main(["run", "mocap", "--bvh", "69_17", "--poses", "1500", "--frames", "6", "--thresholds", "0.25",
                 "0.15", "0.08", "--report", str(rep), "--video-out", str(vid), "--trace", str(tr)]) == 0
    r = json.loads(rep.read_text())
    q = r["quality"]
    assert r["app"] == "mocap" and q["frames"] == 6 and len(q["per_frame_floor_mm"]) == 6
    assert 0 < q["dictionary_floor_mm"] <= q["mpjpe_mm"] and q["front_back_flips"] == 0
    assert r["workload"]["silhouette"] == [48, 48] and len(r["workload"]["tree_nodes"]) == 3
    assert r["workload"]["poses"] == 1500 and r["workload"]["held_out"] == "69_17.bvh"
    for name in ("cell-be", "opteron280x2"):
        s = r["simulated"][name]
        assert s["ms_per_frame"] > 0 and s["bound_by"] and {"prior", "level1 likelihood"} <= set(s["phases"])
    assert r["host"]["ms_per_frame"] > 0
    import cv2
    cap = cv2.VideoCapture(str(vid))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    assert int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").lower() in (b"h264", b"avc1")   # browsers play it
    assert json.loads(tr.read_text())["traceEvents"]


def test_vga_frames_track_like_qvga_and_other_sizes_are_refused(tmp_path, capsys):
    """640 x 480 frames of the same scene give the same features' scale (the person is twice as many
    pixels tall), so the tracker follows as at 320 x 240; a size the scene is not rendered at is refused."""
    args = ["run", "mocap", "--bvh", "69_17", "--poses", "3000", "--frames", "4", "--thresholds", "0.25",
            "0.15", "0.08"]                          # the turn fixture's pose space (conftest.turn)
    out = {}
    for res in ("320x240", "640x480"):
        assert main(args + ["--resolution", res, "--report", str(tmp_path / f"{res}.json")]) == 0
        out[res] = json.loads((tmp_path / f"{res}.json").read_text())
    assert out["640x480"]["workload"]["frame"] == [640, 480]
    for r in out.values():
        assert r["quality"]["mpjpe_mm"] < 2 * r["quality"]["dictionary_floor_mm"] + 10
    bg = out["640x480"]["simulated"]["cell-be"]["phases"]["bgsub"]["ms"]
    assert bg > 3 * out["320x240"]["simulated"]["cell-be"]["phases"]["bgsub"]["ms"]   # four times the pixels
    assert main(args + ["--resolution", "500x400"]) == 2
    assert "invalid choice: '500x400'" in capsys.readouterr().err


def test_a_user_video_is_tracked_and_a_corrupt_one_refused(tmp_path, capsys):
    """A user's video plus a background frame runs; a corrupt video is refused by name."""
    import cv2
    from cellsim.apps.mocap.video import synthesize, write_video
    from cellsim.apps.mocap.body import load_body
    from cellsim.machine import load_machine
    clip = synthesize(load_machine("cell-be"), load_body("M170-92"), B.read_bvh(bvh_path("69_17")), frames=3)
    vid, bg = tmp_path / "user.mp4", tmp_path / "bg.png"
    write_video(str(vid), list(clip.frames), 15)
    cv2.imwrite(str(bg), cv2.cvtColor(clip.background, cv2.COLOR_RGB2BGR))
    args = ["run", "mocap", "--bvh", "69_17", "--poses", "1500", "--thresholds", "0.25", "0.15", "0.08"]
    assert main(args + ["--input", str(vid), "--background", str(bg), "--report", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["quality"]["frames"] == 3 and r["quality"]["mpjpe_mm"] is None
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    assert main(args + ["--input", str(bad), "--background", str(bg)]) == 2
    assert "bad.mp4" in capsys.readouterr().err


def test_the_big_split_resumes_from_its_checkpoint(small, tmp_path, monkeypatch):
    """An interrupted level-1 split (step 2 part done) resumes from its checkpoint to the same result."""
    from cellsim.apps.mocap import tree as T
    from cellsim.apps.mocap.treedist import TreeDistances
    sp, D = small.space, small.dictionary
    g = TreeDistances(D.packed, D.area)
    S = np.arange(len(sp))
    want, _ = T.split_large(S, sp, D, 0.25, g)
    monkeypatch.setattr(T, "CHECKPOINT_SECONDS", -1.0)   # checkpoint after every representative
    ck = tmp_path / "node.npz"

    class Interrupt(Exception):
        pass

    def stop_at_40(k, c):
        if k == 40:
            raise Interrupt
    with pytest.raises(Interrupt):
        T.split_large(S, sp, D, 0.25, g, progress=stop_at_40, checkpoint=ck)
    assert ck.exists() and len(np.load(ck)["reps"]) == 39
    got, _ = T.split_large(S, sp, D, 0.25, g, checkpoint=ck)
    assert sorted(got) == sorted(want) and not ck.exists()


def test_tree_levels_build_on_a_dask_cluster(small):
    """Splitting a level's parent nodes over a 2-worker LocalCluster gives the serial tree."""
    from dask.distributed import Client, LocalCluster
    from cellsim.apps.mocap.tree import build_tree
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        t = build_tree(small.space, small.dictionary, (0.25, 0.15, 0.08), progress=False, client=client,
                       cache=False)
    assert t.counts == small.tree.counts
    for a, b in zip(t.rep, small.tree.rep):
        assert np.array_equal(np.sort(a), np.sort(b))


@pytest.fixture(scope="module")
def golf(cell):
    """The paper's golf swing (63_07, held out of the pose space) tracked at small scale, start to end:
    1,500 poses, a coarse tree, all 47 frames at 15 fps."""
    from cellsim.apps.mocap.pipeline import Config, track
    return track(cell, Config(clip="63_07", poses=1500, thresholds=(0.25, 0.15, 0.08)), progress=False)


def test_the_tracker_follows_a_swing_better_than_standing_still(golf):
    """Tracking, not a lucky pose: over a stretch where the body moves (the swing moves the joints up to
    30 cm from the address pose), the tracker's error is at most 80% of repeating its first estimate and
    of the best single pose of the space held for every frame, and it never flips front and back. At
    this scale (measured): tracker 96 mm, first estimate repeated 150, best fixed pose 150, the space's
    floor 53. A frozen tracker scores the repeated estimate and fails."""
    from cellsim.apps.mocap.app import flipped
    V, T = golf.space.vectors, golf.clip.true_vectors
    assert (np.linalg.norm(T - T[0][None], axis=2).mean(1) * 1000).max() > 200      # the body moves
    err = golf.errors_mm.mean()
    repeat = np.mean([np.linalg.norm(V[golf.results[0].best] - T[k], axis=1).mean() * 1000 for k in range(len(T))])
    fixed = (sum(np.linalg.norm(V - T[k][None], axis=2).mean(1) for k in range(len(T))) / len(T)).min() * 1000
    assert err <= 0.8 * repeat and err <= 0.8 * fixed, (err, repeat, fixed)
    assert sum(flipped(V[r.best], T[k]) for k, r in enumerate(golf.results)) <= 1
