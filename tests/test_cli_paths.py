"""The command-line paths a user takes that the app tests do not: each one's output and exit status."""
import json

import numpy as np
import pytest

from cellsim.cli import main


def test_calibrate_status_says_every_profile_is_current(capsys):
    from cellsim.kernels.registry import FUNCTIONS
    assert main(["calibrate", "--status"]) == 0
    out = capsys.readouterr().out
    for k in sorted({k for k, _ in FUNCTIONS}):
        assert f"{k:10s} ok" in out, k


def test_calibrate_status_names_a_stale_profile(capsys, monkeypatch):
    """A kernel edited since its profile was counted: --status says which and exits 1."""
    from cellsim.cost import profile
    real = profile.kernel_source_hash
    monkeypatch.setattr(profile, "kernel_source_hash", lambda k: "0" * 16 if k == "haar" else real(k))
    profile.load_profile.cache_clear()          # a process reads a profile once; this one has read them
    try:
        assert main(["calibrate", "--status", "haar", "stream"]) == 1
    finally:
        monkeypatch.undo()
        profile.load_profile.cache_clear()
    out = capsys.readouterr().out
    assert "haar       StaleProfile" in out and "cellsim calibrate haar" in out and "stream     ok" in out


def test_sweep_list_keys_prints_the_workload_and_machine_keys(capsys):
    assert main(["sweep", "mocap", "--list-keys"]) == 0
    out = capsys.readouterr().out
    assert "workload keys of mocap:" in out and "machine keys of cell-be" in out
    assert "spe.count" in out and "aliases: " in out and "spes=spe.count" in out


def test_a_sweep_without_out_is_refused(capsys):
    assert main(["sweep", "stream", "--set", "spes=1,2"]) == 2
    assert "give --out DIR" in capsys.readouterr().err


def test_a_sweep_without_out_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "stream", "--set", "spes=1,2"]) == 2
    assert list(tmp_path.iterdir()) == []


def test_study_report_on_a_folder_that_is_not_a_study(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("not a study")
    assert main(["study", "report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: not a study directory (no study.json)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]      # nothing written into it


def test_roofline_with_an_unknown_kernel_names_it(capsys):
    assert main(["roofline", "--kernel", "nosuchkernel"]) == 2
    assert "nosuchkernel" in capsys.readouterr().err


def test_bench_sgemm_prints_and_writes_its_table(tmp_path, capsys):
    out = tmp_path / "sgemm.json"
    assert main(["bench", "sgemm", "--n", "64", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    r = json.loads(out.read_text())
    assert r["provenance"]["machines"][0]["name"] == "cell-be"
    assert r["results"] and all(row["n"] == 64 and 0 < row["gflops"] <= row["peak_gflops"] for row in r["results"])
    assert len(text.strip().splitlines()) == 1 + len(r["results"])      # the header and a row per result


def test_train_gesture_writes_a_detector_and_resumes(tmp_path, capsys):
    """A tiny training run end to end through the CLI: a detector file with its stages; the same command
    again finds it finished and trains nothing."""
    args = ["train", "gesture", "--detector", "palm", "--stages", "2", "--pool", "60", "--positives", "80",
            "--negatives", "80", "--out", str(tmp_path)]
    assert main(args) == 0
    f = tmp_path / "palm.cascade.json"
    assert f"palm: {f}" in capsys.readouterr().out
    first = json.loads(f.read_text())
    assert 1 <= len(first["stages"]) <= 2 and first["meta"]["positives"] == 80
    assert not (tmp_path / ".train-gesture.json").exists()
    assert main(args) == 0        # finished: the run file is gone, so it trains again, identically
    assert json.loads(f.read_text())["stages"] == first["stages"]


def test_demo_runs_the_runtime_graphs_and_writes_its_reports(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for g in ("stream", "read", "gather", "exchange", "sgemm"):
        assert f"{g}" in out
        assert (tmp_path / f"{g}.report.json").is_file()
    assert "equals numpy: False" not in out


def test_a_runtime_graph_that_differs_from_numpy_exits_1(capsys, monkeypatch):
    """A kernel or runtime fault (here: the result read back corrupted) is reported as such, exit 1."""
    from cellsim import examples
    real = examples.matches
    monkeypatch.setattr(examples, "matches", lambda fr, expected: False and real(fr, expected))
    assert main(["run", "stream", "--repeat", "1", "--quiet"]) == 1
    cap = capsys.readouterr()
    assert "result equals numpy: False" in cap.out
    assert "differs from numpy's" in cap.err and "not an input error" in cap.err


def test_a_face_run_that_stops_mid_clip_exits_2_and_keeps_its_report(tmp_path, capsys, face_stops_at_frame_3):
    rep = tmp_path / "f.json"
    assert main(["run", "face", "--frames", "6", "--hair", "none", "--quiet", "--report", str(rep)]) == 2
    err = capsys.readouterr().err
    assert f"stopped at frame 3: {face_stops_at_frame_3}" in err
    r = json.loads(rep.read_text())
    assert r["quality"]["stopped"]["frame"] == 3 and r["workload"]["frames"] == 3
    assert np.isfinite(r["simulated"]["cell-be"]["ms_per_frame"])


@pytest.mark.parametrize("argv, needle", [
    (["run", "gesture", "--held-out-clip", "--input", "x.mp4"], "x.mp4"),
    (["run", "gesture", "--kernel-variant", "fast"], "--kernel-variant"),
])
def test_gesture_options_that_do_not_go_together_are_refused(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
