"""Design-space sweeps and study reports: the design language, points on the model, Dask, resume, analysis."""
import json
import pickle

import pytest

from cellsim.cli import main
from cellsim.errors import CellsimError
from cellsim.sweep import (Relative, Sweep, cross_product, parse_set, parse_value, point_id, read_design,
                           read_results, run_sweep)


def _rows(out):
    """Results keyed by point, without the per-point wall time (the only field that may differ run to run)."""
    return {r["point"]: {k: v for k, v in r.items() if k != "wall_s"} for r in read_results(out)[1]}


def test_values_ranges_units_and_relative():
    assert parse_value("16") == 16 and parse_value("256KB") == 262144 and parse_value("1.6G") == 1.6e9
    assert parse_value("12.8e9") == 12.8e9 and parse_value("640x480") == "640x480"
    assert parse_value("x0.5") == Relative(0.5) and parse_value("2K") == 2000
    k, v = parse_set("spe.count=1..4")
    assert k == "spe.count" and list(v) == [1, 2, 3, 4]
    assert parse_set("local_store=128KB,512KB") == ("local_store", [131072, 524288])
    assert len(cross_product([parse_set("a=1,2"), parse_set("b=x,y,z")])) == 6
    for bad in ("spe.count", "=1,2", "spe.count=4..1", "k=1,,2"):
        with pytest.raises(CellsimError, match="--set"):
            parse_set(bad)
    assert point_id({"a": 1, "b": 2}) == point_id({"b": 2, "a": 1}) != point_id({"a": 1, "b": 3})


def test_listed_designs_csv_and_json(tmp_path):
    (tmp_path / "d.csv").write_text("spes,local_store\n4,128KB\n8,\n")     # empty: the base value
    assert read_design(str(tmp_path / "d.csv")) == [{"spes": 4, "local_store": 131072}, {"spes": 8}]
    (tmp_path / "d.json").write_text(json.dumps([{"spes": 2, "memory_bandwidth": "x0.5"}]))
    assert read_design(str(tmp_path / "d.json")) == [{"spes": 2, "memory_bandwidth": Relative(0.5)}]
    (tmp_path / "bad.csv").write_text("spes,local_store\n4\n")
    with pytest.raises(CellsimError, match="line 2 has 1 values for 2 keys"):
        read_design(str(tmp_path / "bad.csv"))
    (tmp_path / "bad2.csv").write_text("spes,memory_bandwidth\n4,x1\n8,x1e\n")
    with pytest.raises(CellsimError, match="bad2.csv: line 3: value .x1e."):
        read_design(str(tmp_path / "bad2.csv"))


def test_an_unknown_key_is_refused_before_any_work(tmp_path):
    with pytest.raises(CellsimError, match="unknown key 'spe.cuont'.*aliases"):
        run_sweep(Sweep("stream", tmp_path / "s", [{"spe.cuont": 4}]), workers=0, progress=False)
    assert not (tmp_path / "s" / "results.csv").exists()


def test_half_the_memory_bandwidth_doubles_a_bandwidth_bound_stream(tmp_path):
    """The model's semantics through a sweep: 8 SPEs streaming are memory-bound, so x0.5 bandwidth is 2x."""
    sw = Sweep("stream", tmp_path / "s", cross_product([parse_set("memory_bandwidth=x0.5,x1"),
                                                        parse_set("nbytes=2MB")]))
    c = run_sweep(sw, workers=0, progress=False)
    assert c["ok"] == 2
    rows = {r["memory_bandwidth"]: r for r in read_results(tmp_path / "s")[1]}
    assert rows["x1"]["bound_by"] == rows["x0.5"]["bound_by"] == "memory_bandwidth"
    assert rows["x0.5"]["ms_per_frame"] / rows["x1"]["ms_per_frame"] == pytest.approx(2.0, rel=0.02)
    assert rows["x1"]["util:memory_bandwidth"] > 0.9


@pytest.fixture(scope="module")
def workload(small):
    from cellsim.apps.mocap.study import MocapStudy
    return MocapStudy.from_run(small, frames=3)


def _seeded(tmp_path, name, workload):
    d = tmp_path / name
    d.mkdir()
    with open(d / "workload.pkl", "wb") as f:
        pickle.dump(workload, f)
    return d


DESIGN = [{"spes": n} for n in (1, 2, 4, 8, 16)] + [
    {"spes": 65},                                     # the machine schema allows 1..64 SPEs
    {"spes": 1, "local_store": 16384, "spe.reserved_bytes": 14336},   # 2 KB of data: not even one bgsub row pair
    {"spes": 8, "silhouette": 40},                    # 5 x 40 x 40 / 8 = 1,000-byte templates break DMA rules
]


def test_a_mocap_sweep_serial_equals_dask_and_resumes(tmp_path, workload):
    serial = _seeded(tmp_path, "serial", workload)
    c = run_sweep(Sweep("mocap", serial, list(DESIGN)), workers=0, progress=False)
    assert (c["ok"], c["invalid"], c["failed"]) == (5, 3, 0)
    rows = _rows(serial)
    by = {(r["spes"], r["local_store"], r["silhouette"]): r for r in rows.values()}
    assert all(r["spe.reserved_bytes"] in ("", 14336) for r in rows.values())
    assert "MachineFileError" in by[(65, "", "")]["error"] and "1..64" in by[(65, "", "")]["error"]
    assert "LocalStoreOverflow" in by[(1, 16384, "")]["error"]
    assert "Dma" in by[(8, "", 40)]["error"]
    ms = [by[(n, "", "")]["ms_per_frame"] for n in (1, 2, 4, 8, 16)]
    assert all(a > b for a, b in zip(ms, ms[1:])), ms           # more SPEs, less time ...
    assert ms[0] / ms[-1] < 16                                   # ... but less than proportionally
    one = by[(1, "", "")]        # on one SPE its phases are compute-bound (the PPE's features, fixed, lead here)
    assert one["bound:prior"] == "compute" and one["bound:level1 likelihood"] == "compute"
    assert float(one["ms:prior"]) > 4 * float(by[(16, "", "")]["ms:prior"])

    dask = _seeded(tmp_path, "dask", workload)
    c = run_sweep(Sweep("mocap", dask, list(DESIGN)), workers=2, progress=False)
    assert c["ok"] == 5
    assert _rows(dask) == rows                                  # same numbers, any order of completion

    # interrupted: the last row half-written and one row missing; a rerun does only what is missing
    res = serial / "results.csv"
    lines = res.read_text().splitlines(keepends=True)
    res.write_text("".join(lines[:-2]) + lines[-1][: len(lines[-1]) // 2])
    c = run_sweep(Sweep("mocap", serial, list(DESIGN)), workers=0, progress=False)
    assert c["resumed"] == len(DESIGN) - 2 and c["ok"] + c["invalid"] == 2
    assert _rows(serial) == rows
    c = run_sweep(Sweep("mocap", serial, list(DESIGN)), workers=0, progress=False)
    assert c["resumed"] == len(DESIGN) and c["ok"] == 0          # nothing recomputed

    # a different study in the same directory is refused, naming both
    with pytest.raises(CellsimError, match="holds a study of 'mocap'.*new --out"):
        run_sweep(Sweep("mocap", serial, list(DESIGN), record={"clip": "63_07"}), workers=0, progress=False)

    from cellsim.study import report
    r = report(serial)
    names = {p.split("/")[-1] for p in r["files"]}
    assert {"time_vs_spes.png", "breakdown.png", "bounds.png", "roofline.png", "summary.md"} <= names
    md = (serial / "report" / "summary.md").read_text()
    assert "## Scaling" in md and "Elasticity" in md and "## Invalid points" in md and "LocalStoreOverflow" in md
    spes = [f for f in r["findings"] if f.startswith("**spes** 1 to 16")]
    assert spes and ("bound by" in spes[0])


def test_cli_sweep_records_the_workload_and_reports(tmp_path, small, capsys):
    out = tmp_path / "study"
    args = ["sweep", "mocap", "--set", "spes=2,8", "--set", "memory_bandwidth=x0.5,x1", "--serial", "--quiet",
            "--out", str(out), "--track-poses", "1500", "--thresholds", "0.25", "0.15", "0.08", "--clip", "69_17",
            "--track-frames", "4", "--frames", "2"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "4 points (0 already done, 4 ok" in text
    meta = json.loads((out / "study.json").read_text())
    assert meta["workload"]["timed_frames"] == 2 and meta["workload"]["poses"] == 1500
    assert meta["paper_ms"]["cell-be"] == 86.0
    assert main(args) == 0 and "(4 already done, 0 ok" in capsys.readouterr().out
    assert main(["study", "report", str(out)]) == 0
    assert "memory_bandwidth" in capsys.readouterr().out
    assert main(["sweep", "mocap", "--set", "spes=4", "--out", str(tmp_path / "x"), "--serial",
                 "--set", "nope=1"]) == 2
    assert "unknown key 'nope'" in capsys.readouterr().err


def test_a_gesture_sweep_measures_and_times_each_point(tmp_path):
    """Gesture points run the detectors for real at the point's local store, then time them: half the
    local store gives smaller tiles, so more DMA commands and a slower frame."""
    pts = [{"spes": 2}, {"spes": 8}, {"spes": 8, "local_store": 131072}, {"spes": 8, "scales": 6}]
    c = run_sweep(Sweep("gesture", tmp_path / "g", pts, record={"frames": 2}), workers=0, progress=False)
    assert c["ok"] == 4 and c["failed"] == 0
    rows = {(r["spes"], r["local_store"], r["scales"]): r for r in read_results(tmp_path / "g")[1]}
    assert rows[(2, "", "")]["ms_per_frame"] > rows[(8, "", "")]["ms_per_frame"]
    assert rows[(8, "", 6)]["ms_per_frame"] < rows[(8, "", "")]["ms_per_frame"]
    assert rows[(8, 131072, "")]["ms_per_frame"] > rows[(8, "", "")]["ms_per_frame"]
    assert rows[(8, "", "")]["bound_by"] in ("compute", "parallelism", "ppe")


def test_an_existing_scheduler_runs_the_points_and_a_bad_one_fails_first(tmp_path):
    from dask.distributed import LocalCluster
    pts = cross_product([parse_set("spe.count=2,4"), parse_set("nbytes=1MB")])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        c = run_sweep(Sweep("stream", tmp_path / "remote", list(pts)), scheduler=cluster.scheduler_address,
                      progress=False)
    assert c["ok"] == 2
    local = run_sweep(Sweep("stream", tmp_path / "local", list(pts)), workers=0, progress=False)
    assert local["ok"] == 2 and _rows(tmp_path / "remote") == _rows(tmp_path / "local")
    with pytest.raises(CellsimError, match="cannot connect"):
        run_sweep(Sweep("stream", tmp_path / "never", list(pts)), scheduler="tcp://127.0.0.1:9", progress=False)
    assert not (tmp_path / "never").exists()      # refused before anything was recorded
