"""The tool's interfaces: bad input refused up front in one line, outputs never destroyed, provenance in every
result, the OpenCL device chosen the ecosystem's way, a scheduler that scales, and a house without import
cycles. Each test was checked to fail with its mechanism removed (docs/INTERFACES.md)."""
import ast
import errno
import hashlib
import heapq
import json
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cellsim
from cellsim.cli import main
from cellsim.errors import CellsimError, InputError, MachineFileError, OutputError
from cellsim.outputs import VideoWriter, check_target, transaction, write_text

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ validation: one line, exit 2, no work
class Reached(Exception):
    """Raised by the patched applications: the arguments got past validation."""


@pytest.fixture
def no_work(monkeypatch):
    """Every command's expensive entry point replaced by one that raises Reached."""
    import cellsim.apps.face.app as face
    import cellsim.apps.gesture.app as gesture
    import cellsim.apps.gesture.detect as detect
    import cellsim.apps.mocap.app as mocap
    import cellsim.bench as bench
    import cellsim.examples as examples
    import cellsim.sweep as sweep

    def stop(*a, **k):
        raise Reached()
    for mod in (mocap, gesture, face):
        monkeypatch.setattr(mod, "run", stop)
    monkeypatch.setattr(detect, "detect", stop)
    monkeypatch.setattr(sweep, "run_sweep", stop)
    monkeypatch.setattr(bench, "bench_sgemm", stop)
    monkeypatch.setattr(examples, "BUILDERS", {k: stop for k in examples.BUILDERS})


def _one_line_or_reached(argv, capsys) -> str:
    try:
        rc = main(argv)
    except Reached:
        capsys.readouterr()
        return "reached"
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cellsim: error: "), (argv, err)
    assert "Traceback" not in err
    return lines[0]


NUMBER = st.one_of(st.integers(-10**12, 10**12).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.sampled_from(["nan", "inf", "-inf", "1e-300", "1e300", "0", "-0", "", "x", "1.5", "0x10"]))
FLAGS = {
    ("run", "mocap"): ["--frames", "--poses", "--silhouette", "--height", "--chest"],
    ("run", "face"): ["--frames"],
    ("run", "gesture"): ["--frames"],
    ("run", "stream"): ["--size", "--chunk", "--buffers", "--spes", "--repeat"],
    ("run", "sgemm"): ["--n", "--repeat"],
    ("detect",): ["--scale-factor", "--min-neighbors"],
    ("bench", "sgemm"): ["--n"],
    ("sweep", "stream"): ["--max-points", "--workers", "--pocl-threads", "--frames"],
}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cmd=st.sampled_from(sorted(FLAGS)), data=st.data())
def test_cli_fuzz_refuses_in_one_line_or_runs(cmd, data, no_work, capsys, tmp_path_factory):
    """Property: any values for a command's numeric flags either pass validation (the command's work is
    reached) or are refused with one line and exit 2. Never a traceback, never work on a bad value."""
    img = tmp_path_factory.getbasetemp() / "img.png"
    if not img.exists():
        import cv2
        cv2.imwrite(str(img), np.zeros((32, 32), np.uint8))
    argv = list(cmd)
    if cmd == ("detect",):
        argv += ["--cascade", "palm", "--image", str(img)]
    if cmd[0] == "sweep":
        argv += ["--set", "spes=1", "--out", str(tmp_path_factory.getbasetemp() / "sw")]
    picked = data.draw(st.lists(st.sampled_from(FLAGS[cmd]), min_size=1, max_size=3, unique=True))
    values = {}
    for f in picked:
        values[f] = data.draw(NUMBER)
        argv += [f, values[f]]
    if cmd == ("run", "mocap") and ("--height" in values) != ("--chest" in values):
        argv += ["--chest" if "--height" in values else "--height", "170" if "--chest" in values else "90"]
    line = _one_line_or_reached(argv, capsys)
    if line != "reached":
        assert any(f in line for f in picked) or "--height" in line or "--chest" in line or "--size" in line, line


@pytest.mark.parametrize("argv, says", [
    (["run", "mocap", "--frames", "0"], "--frames: 0: must be an integer in 1..100,000"),
    (["run", "face", "--frames", "-2"], "--frames: -2"),
    (["run", "mocap", "--poses", "0"], "--poses: 0"),
    (["run", "mocap", "--height", "-158", "--chest", "90"], "--height: -158"),
    (["run", "mocap", "--height", "nan", "--chest", "90"], "--height: nan: must be a finite number"),
    (["run", "mocap", "--height", "170"], "--height and --chest go together"),
    (["run", "mocap", "--thresholds", "-1", "-1", "-1"], "--thresholds: -1"),
    (["run", "mocap", "--thresholds", "nan", "nan", "nan"], "--thresholds: nan"),
    (["run", "mocap", "--thresholds", "0.1", "0.2", "0.05"], "must decrease level by level"),
    (["run", "stream", "--buffers", "0"], "--buffers: 0"),
    (["run", "stream", "--size", "8"], "--size: 8"),
    (["run", "stream", "--spes", "-1"], "--spes: -1"),
    (["run", "stream", "--size", "1024", "--spes", "100"], "at least 16 bytes per SPE task"),
    (["run", "stream", "--makeup", "bold", "--bvh", "nonsense"], "run stream: unrecognized arguments: --makeup"),
    (["run", "gesture", "--bvh", "x"], "run gesture: unrecognized arguments: --bvh"),
    (["detect", "--cascade", "palm", "--image", "IMG", "--scale-factor", "nan"], "--scale-factor: nan"),
    (["detect", "--cascade", "palm", "--image", "IMG", "--scale-factor", "1.0001"], "--scale-factor: 1.0001: must be in 1.01..4"),
    (["detect", "--cascade", "palm", "--image", "IMG", "--min-neighbors", "-5"], "--min-neighbors: -5"),
    (["bench", "sgemm", "--n", "0"], "--n: 0"),
    (["run", "gesture", "--input", "MISSING"], "missing.mp4: no such file"),
    (["run", "gesture", "--detectors", "DIR"], "has no palm.cascade.json, fist.cascade.json"),
    (["run", "stream", "--report", "DIR"], "is a directory"),
    (["sweep", "mocap", "--set", "spes=1..100000000", "--out", "DIR/s"], "100,000,000 points"),
    (["run", "stream", "--device", "9:9"], "no such OpenCL device"),
])
def test_bad_values_get_one_line_naming_the_flag(argv, says, tmp_path, no_work, capsys):
    import cv2
    cv2.imwrite(str(tmp_path / "i.png"), np.zeros((32, 32), np.uint8))
    subs = {"IMG": str(tmp_path / "i.png"), "MISSING": str(tmp_path / "missing.mp4"), "DIR": str(tmp_path)}
    argv = [re.sub("|".join(subs), lambda m: subs[m.group(0)], a) for a in argv]
    line = _one_line_or_reached(argv, capsys)
    assert says in line, line


def test_read_only_places_are_refused_up_front(tmp_path, no_work, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert "not a directory" in _one_line_or_reached(["run", "stream", "--report", str(f / "sub/r.json")],
                                                     capsys).lower()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        assert "not writable" in _one_line_or_reached(["run", "stream", "--report", str(ro / "r.json")], capsys)
        assert "not a writable directory" in _one_line_or_reached(
            ["sweep", "stream", "--set", "spes=1", "--out", str(ro / "s")], capsys)
    finally:
        ro.chmod(0o755)


def test_bad_input_files_are_read_first(tmp_path, monkeypatch, capsys):
    """A malformed BVH or a corrupt video fails before any dictionary, tree or tracking is built."""
    import cellsim.apps.face.app as face
    import cellsim.apps.mocap.pipeline as pipeline

    def never(*a, **k):
        raise AssertionError("work started on a bad input")
    monkeypatch.setattr(pipeline, "track", never)
    monkeypatch.setattr(face, "run", never)
    bad = tmp_path / "bad.bvh"
    for text, says in (("HIERARCHY\nROOT Hips\n{\n", "bad.bvh"),
                       ((ROOT / "apps/mocap/data/69_17.bvh").read_text().replace("Frames:", "Frames: inf #", 1),
                        "Frames"),
                       ((ROOT / "apps/mocap/data/69_17.bvh").read_text().replace("Frame Time:", "Frame Time: nan #", 1),
                        "Frame")):
        bad.write_text(text)
        assert says in _one_line_or_reached(["run", "mocap", "--bvh", str(bad)], capsys)
    chin = tmp_path / "chin.json"
    for text in ("[[1, 2], [3", "[[1, 2], [3, 4]]", "[[1, 2], [3, 4], [NaN, 1]]"):
        chin.write_text(text)
        assert "chin points must be" in _one_line_or_reached(["run", "face", "--chin", str(chin)], capsys)
    vid, bg = tmp_path / "v.mp4", tmp_path / "bg.png"
    vid.write_bytes(os.urandom(4096))
    import cv2
    cv2.imwrite(str(bg), np.zeros((240, 320, 3), np.uint8))
    line = _one_line_or_reached(["run", "mocap", "--input", str(vid), "--background", str(bg)], capsys)
    assert "not a video OpenCV can open" in line or "no frame could be decoded" in line


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(0, 4000), junk=st.binary(max_size=40))
def test_bvh_content_fuzz_gives_a_bvh_error_or_a_motion(cut, junk):
    """Property: any truncation of a real clip with any bytes spliced in reads as a motion or raises
    BvhError (one line, naming the file); nothing else."""
    from cellsim.apps.mocap.bvh import BvhError, parse_bvh
    text = (ROOT / "apps/mocap/data/69_17.bvh").read_text()[:20000]
    text = text[:cut] + junk.decode("latin-1") + text[cut:]
    try:
        parse_bvh(text, "fuzz.bvh")
    except BvhError as e:
        assert "\n" not in str(e) and "fuzz.bvh" in str(e)


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(["clock.core_hz", "memory.bandwidth_bytes_per_s", "spe.count", "spe.local_store_bytes",
                            "mfc.queue_depth", "eib.rings"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
                       st.text(max_size=5), st.booleans()))
def test_machine_value_fuzz_gives_a_machine_error_or_a_finite_machine(key, value):
    """Property: any value for a machine key is refused naming the key, or gives a machine whose every
    derived figure is finite (no NaN or Infinity can reach a report)."""
    import math
    from cellsim.machine import load_machine
    base = load_machine("cell-be")
    try:
        m = base.with_overrides({key: value})
    except MachineFileError as e:
        assert key in str(e) or "derived" in str(e) or "ring_stops" in str(e)
        return
    for v in m.effective()["derived"].values():
        assert not isinstance(v, float) or math.isfinite(v)


@pytest.mark.parametrize("body, says", [("core_hz = 1e-300", "a clock (Hz) must be in"),
                                        ("bandwidth_bytes_per_s = inf", "must be a finite number")])
def test_absurd_machine_values_are_refused(tmp_path, body, says, capsys):
    src = (ROOT / "cellsim/machines/cell-be.toml").read_text()
    key = body.split(" =")[0]
    p = tmp_path / "m.toml"
    p.write_text(re.sub(rf"(?m)^{key} = .*$", body, src, count=1))
    assert says in _one_line_or_reached(["info", "--machine", str(p)], capsys)
    p.write_bytes(b"\x00\xff" * 50)
    assert "not a text TOML file" in _one_line_or_reached(["info", "--machine", str(p)], capsys)
    assert "is a directory" in _one_line_or_reached(["info", "--machine", str(tmp_path)], capsys)


# ------------------------------------------------------------------ outputs
def test_a_failed_command_leaves_every_old_output(tmp_path, monkeypatch, capsys):
    """The report is written, then the trace hits a full disk: exit 2 naming the file and the cause, the
    old report and trace both as they were, no temporary file left."""
    import cellsim.outputs as outputs
    rep, tr = tmp_path / "r.json", tmp_path / "t.json"
    rep.write_text("old report")
    tr.write_text("old trace")
    calls = []
    real = os.fsync

    def full(fd):
        calls.append(fd)
        if len(calls) == 2:            # the second file written: the trace
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)
    monkeypatch.setattr(outputs.os, "fsync", full)
    line = _one_line_or_reached(["run", "stream", "--size", "65536", "--repeat", "1", "--report", str(rep),
                                 "--trace", str(tr)], capsys)
    assert "t.json" in line and "no space left" in line
    assert rep.read_text() == "old report" and tr.read_text() == "old trace"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "t.json"]


def test_targets_that_are_not_regular_files(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for p, says in ((fifo, "is a FIFO"), (tmp_path, "is a directory"), (Path("/dev/null"), "is a device")):
        with pytest.raises(OutputError, match=says):
            check_target(p)
        with pytest.raises(OutputError):
            write_text(p, "x")
    assert fifo.is_fifo()
    # a symlink is written through: the file it names changes, the link stays a link
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"


def test_transaction_commits_only_on_success(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("A")
    with pytest.raises(KeyboardInterrupt):
        with transaction():
            write_text(a, "A2")
            write_text(b, "B2")
            assert a.read_text() == "A" and not b.exists()      # nothing renamed before the end
            raise KeyboardInterrupt
    assert a.read_text() == "A" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    with transaction():
        write_text(a, "A3")
        write_text(b, "B3")
    assert a.read_text() == "A3" and b.read_text() == "B3"


def test_video_streams_h264_and_an_interrupted_one_leaves_the_old_file(tmp_path):
    import cv2
    v = tmp_path / "v.mp4"
    v.write_bytes(b"old video")
    with pytest.raises(RuntimeError):
        with transaction():
            w = VideoWriter(v, 15)
            for i in range(5):
                w.write(np.full((48, 64, 3), 40 * i, np.uint8))
            raise RuntimeError("the run failed after the video")
    assert v.read_bytes() == b"old video" and sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]
    with VideoWriter(v, 15) as w:
        for i in range(5):
            w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    cap = cv2.VideoCapture(str(v))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1").lower()
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5 and fourcc in ("avc1", "h264")


def test_results_csv_tolerates_a_corrupt_line(tmp_path):
    from cellsim.sweep import read_rows
    p = tmp_path / "results.csv"
    p.write_text('point,status,x\n'
                 'aaaaaaaaaaaa,ok,1\n'
                 'bbbbbbbbbbbb,"ok,2\n'           # a stray quote: must not swallow the lines after it
                 'cccccccccccc,ok,3\n'
                 'dddd,ok\n'                      # too few cells
                 'eeeeeeeeeeee,ok,5\n')
    head, rows, bad = read_rows(p)
    assert head == ["point", "status", "x"]
    assert [r["point"] for r in rows] == ["aaaaaaaaaaaa", "cccccccccccc", "eeeeeeeeeeee"] and bad == [3, 5]


# ------------------------------------------------------------------ provenance, schema and device
def test_report_has_provenance_and_matches_the_published_schema(tmp_path, capsys, monkeypatch):
    import jsonschema
    monkeypatch.setenv("PYOPENCL_CTX", "0:0")
    rep = tmp_path / "r.json"
    assert main(["run", "stream", "--size", "65536", "--repeat", "3", "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    schema = json.loads((ROOT / "cellsim/report.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(r)
    p = r["provenance"]
    assert p["cellsim_version"] == cellsim.__version__ and p["command_line"].startswith("cellsim run stream")
    cell = p["machines"][0]
    assert cell["name"] == "cell-be"
    assert cell["file_sha256"] == hashlib.sha256((ROOT / "cellsim/machines/cell-be.toml").read_bytes()).hexdigest()
    assert "stream" in p["cost_profiles"] and p["opencl"]["platform_version"]
    h = r["host"]
    assert h["ms_per_frame"] > 0 and h["frames_timed"] == 3 and "warm_up_ms" in h
    for s in r["simulated"].values():
        assert s["ms_per_frame"] == s["ms_total"]
    # a broken report is refused by the schema, naming the place
    from cellsim.report import validate_report
    r["simulated"]["cell-be"]["utilisation"]["workers_compute"] = 7
    with pytest.raises(ValueError, match="simulated/cell-be/utilisation/workers_compute"):
        validate_report(r)


def test_device_choice_follows_pyopencl_ctx(monkeypatch, capsys):
    from cellsim.runtime.ocl import choose_device, list_devices
    devices = list_devices()
    assert devices
    monkeypatch.setenv("PYOPENCL_CTX", devices[-1][0])
    assert choose_device(os.environ["PYOPENCL_CTX"]) == devices[-1][2]
    with pytest.raises(CellsimError, match="no such OpenCL device"):
        choose_device("99:0")
    assert main(["info", "--devices", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [k for k, _, _ in devices] and sum(r["chosen"] for r in rows) == 1


def test_study_refuses_to_resume_with_another_machine_file(tmp_path, capsys):
    """A study made with one machine file is not silently extended by another; --force resumes and says so."""
    m = tmp_path / "cell.toml"
    m.write_text((ROOT / "cellsim/machines/cell-be.toml").read_text())
    out = tmp_path / "study"
    args = ["sweep", "exchange", "--set", "spes=4,8", "--out", str(out), "--serial", "--quiet", "--machine", str(m)]
    assert main(args) == 0
    m.write_text(m.read_text() + "\n# edited\n")
    capsys.readouterr()
    more = ["--set" if a == "--set" else ("spes=2,4,8" if a == "spes=4,8" else a) for a in args]
    assert main(more) == 2
    assert "--force" in capsys.readouterr().err
    assert main(more + ["--force"]) == 0
    meta = json.loads((out / "study.json").read_text())
    assert meta["resumed_with_force"] and "cell-be description" in meta["resumed_with_force"][0]
    # a damaged study.json or workload.pkl is one line, not a traceback
    (out / "study.json").write_text("{not json")
    capsys.readouterr()
    line = _one_line_or_reached(args, capsys)
    assert "study.json: damaged" in line
    assert "not a study directory" in _one_line_or_reached(["study", "report", str(tmp_path)], capsys)


def test_sweep_of_only_invalid_points_fails(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["sweep", "exchange", "--set", "spe.local_store_bytes=1024", "--out", str(out), "--serial", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "no point of the design is valid" in err


# ------------------------------------------------------------------ the scheduler
def _old_schedule(self, _=None):
    """The scheduler as it was (every ready task re-queued on every event): the reference."""
    now = self.engine.now
    tasks = self.graph.tasks
    keep = []
    ready = self.ref_ready
    while ready:
        i = heapq.heappop(ready)
        t = tasks[i]
        if not t.is_spe and not self.host_on_worker:
            self._start_host(t, i, now)
            continue
        w = (self.workers[t.spe % len(self.workers)] if t.spe is not None
             else next((w for w in self.workers if w.task is None), None))
        if w is None or w.task is not None:
            keep.append(i)
            continue
        if t.is_spe:
            start = self._ppe_thread(now, self.dispatch_ns(), f"dispatch {t.name}")
            w.task = t
            self.engine.at(start, self._start, (w, i))
        else:
            w.task = t
            end = self.host_step(t, now, w.idx)
            self.records[i] = {"task": t.name, "unit": f"{self.worker_label}{w.idx}", "start": now, "end": end}
            self.engine.at(end, self._host_done, (w, i))
    for i in keep:
        heapq.heappush(ready, i)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 60), pins=st.lists(st.one_of(st.none(), st.integers(0, 7)), min_size=60, max_size=60),
       host=st.lists(st.booleans(), min_size=60, max_size=60), chain=st.integers(1, 7),
       machine=st.sampled_from(["cell-be", "opteron280x2"]))
def test_scheduler_equals_the_reference_on_random_graphs(n, pins, host, chain, machine):
    """Property: the heap-merged scheduler starts the same tasks at the same times as the old one that
    re-queued every ready task on each event, for pinned, unpinned and PPE tasks in random dependency
    chains, on both machines."""
    from cellsim.examples import FN_XOR
    from cellsim.graph import HostCall, TaskGraph
    from cellsim.machine import load_machine
    from cellsim.plan import stream_plan
    from cellsim.sim.model import make_model
    cell = load_machine("cell-be")
    g = TaskGraph(cell, "random")
    src = g.region("x", nbytes=n * 4096)
    dst = g.region("y", nbytes=n * 4096)
    for i in range(n):
        if host[i]:
            g.ppe_step(f"h{i}", None, calls=[HostCall("host", 6, 64, 4096)], reads=[dst.slice(4096 * (i - chain), 4096)]
                       if i >= chain else [])
            continue
        p = g.plan(f"t{i}")
        stream_plan(p, src, dst, 1024, fn=FN_XOR, src_off=4096 * i, dst_off=4096 * i, nbytes=4096)
        g.spe_task(f"t{i}", "stream", p, reads=[src.slice(4096 * i, 4096)], writes=[dst.slice(4096 * i, 4096)],
                   spe=pins[i], after=[f"t{i - chain}"] if i >= chain and not host[i - chain] else [])
    m = load_machine(machine)
    new = make_model(m).run(g)
    ref_model = make_model(m)
    ref_model.ref_ready = []
    ref_model._make_ready = lambda i: heapq.heappush(ref_model.ref_ready, i)
    ref_model._schedule = _old_schedule.__get__(ref_model)
    ref = ref_model.run(g)
    assert new.makespan_ns == ref.makespan_ns
    assert [(r["task"], r["unit"], r["start"], r["end"]) for r in new.tasks] == \
           [(r["task"], r["unit"], r["start"], r["end"]) for r in ref.tasks]


# ------------------------------------------------------------------ the house and the package
def _module_imports():
    roots = {"cellsim": ROOT / "cellsim", "cellsim.apps": ROOT / "apps", "cellsim.kernels": ROOT / "kernels"}
    mods = {}
    for pkg, d in roots.items():
        for f in d.rglob("*.py"):
            parts = [x for x in f.relative_to(d).with_suffix("").parts if x != "__init__"]
            mods[".".join([pkg] + parts)] = f
    graph = {}
    for name, f in mods.items():
        base = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
        out = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                m = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else [])) \
                    if node.level else node.module
                for a in node.names:
                    out.add(f"{m}.{a.name}" if f"{m}.{a.name}" in mods else m)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        graph[name] = {m for m in out if m in mods and m != name}
    return graph


def test_no_two_modules_import_each_other():
    g = _module_imports()
    pairs = sorted({tuple(sorted((a, b))) for a in g for b in g[a] if a in g.get(b, ())})
    assert pairs == []
    # the applications find the cache without the instruction counter
    assert not [m for m, deps in g.items() if m.startswith("cellsim.apps") and "cellsim.cost.counter" in deps]


def test_packaging_has_one_version_a_license_and_a_citation():
    pp = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in pp["project"] and "version" in pp["project"]["dynamic"]
    assert pp["tool"]["setuptools"]["dynamic"]["version"]["attr"] == "cellsim.__version__"
    assert pp["project"]["license"] == "MIT" and (ROOT / "LICENSE").read_text().startswith("MIT License")
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(rf"(?m)^version: {re.escape(cellsim.__version__)}$", cff) and "cff-version" in cff
    from importlib.metadata import version
    assert version("cellsim") == cellsim.__version__


def test_every_app_honours_compare_and_trace(tmp_path, capsys):
    """`--compare none` times on the main machine only, and `--trace` is written for gesture too (it used to
    be dropped), saying what it covers."""
    rep, tr = tmp_path / "g.json", tmp_path / "g.trace.json"
    assert main(["run", "gesture", "--frames", "3", "--no-quality", "--compare", "none", "--quiet",
                 "--report", str(rep), "--trace", str(tr)]) == 0
    r = json.loads(rep.read_text())
    assert set(r["simulated"]) == {"cell-be"} and r["config"]["compared"] == []
    assert set(r["simulated"]["cell-be"]["utilisation"]) >= {"workers_compute", "ppe", "links"}
    t = json.loads(tr.read_text())
    assert t["metadata"]["app"] == "gesture" and "frame 1 of 3" in t["metadata"]["covers"]
    assert {e["args"]["name"] for e in t["traceEvents"] if e.get("name") == "process_name"} == {"cell-be"}


def test_a_damaged_workload_is_one_line(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["sweep", "exchange", "--set", "spes=4", "--out", str(out), "--serial", "--quiet"]
    assert main(args) == 0
    (out / "workload.pkl").write_bytes(b"\x80\x04truncated")
    capsys.readouterr()
    assert "workload.pkl: the recorded workload cannot be read" in _one_line_or_reached(args, capsys)
