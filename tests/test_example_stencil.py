"""The worked example of a user's own kernel (examples/stencil/): source to study through the public API and
the CLI, as its README runs it."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

import cellsim
from cellsim.cli import main
from cellsim.machine import graph_machine, load_machine

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "stencil" / "stencil.py"


@pytest.fixture(scope="module")
def stencil():
    cellsim.load_plugin(PLUGIN)
    import sys
    return next(m for k, m in sys.modules.items() if k.startswith("cellsim_plugin_") and hasattr(m, "stencil_graph"))


def test_runs_on_pocl_and_equals_numpy(stencil, device):
    g, want = stencil.stencil_graph(load_machine("cell-be"), n=32)
    res = cellsim.run_functional(g, device)
    (region, expected), = want.items()
    got = res.read(region)
    assert np.array_equal(got, expected)
    # and the reference is an independent stencil: a plain triple loop at a few interior points
    u = np.frombuffer(g.memory._init["u"].tobytes(), np.float32).reshape(32, 32, 32)
    v = got.view(np.float32).reshape(32, 32, 32)
    for z, y, x in [(1, 1, 1), (5, 17, 30), (30, 30, 2), (16, 16, 16)]:
        s = (u[z, y, x - 1] + u[z, y, x + 1] + u[z, y - 1, x] + u[z, y + 1, x] + u[z - 1, y, x] + u[z + 1, y, x])
        assert abs(v[z, y, x] - (0.5 * u[z, y, x] + s / 12)) < 1e-5
    assert np.array_equal(v[0], u[0]) and np.array_equal(v[:, 0], u[:, 0])        # the boundary is kept


def test_broken_kernel_is_caught(stencil, device, monkeypatch):
    """The check fails when the answer is wrong: the same graph against a reference with c1 doubled."""
    g, want = stencil.stencil_graph(load_machine("cell-be"), n=16)
    monkeypatch.setattr(stencil, "C1", stencil.C1 * 2)
    u = np.frombuffer(g.memory._init["u"].tobytes(), np.float32).reshape(16, 16, 16)
    wrong = stencil.reference(u).view(np.uint8).reshape(-1)
    res = cellsim.run_functional(g, device)
    (region, _), = want.items()
    assert not np.array_equal(res.read(region), wrong)


def test_profile_is_current(stencil):
    """The committed profile was counted from the kernel as it is now (a stale one is refused by name)."""
    prof = cellsim.load_profile("stencil")
    assert prof["functions"]["0"]["check_error"] < 0.02
    from cellsim.runtime.ocl import kernel_source_hash
    assert prof["source_hash"] == kernel_source_hash("stencil")


def test_recount_equals_the_committed_profile(stencil, tmp_path, monkeypatch):
    from cellsim.cost.counter import missing as missing_tools
    if missing_tools():
        if os.environ.get("CELLSIM_REQUIRE_OCLGRIND"):
            pytest.fail(f"Oclgrind required: {missing_tools()}")
        pytest.skip(f"Oclgrind not installed: {missing_tools()}")
    from cellsim.cost import profile
    committed = json.loads(profile.profile_path("stencil").read_text())
    monkeypatch.setattr(profile, "profile_path", lambda k: tmp_path / f"{k}.json")
    fresh = profile.calibrate_kernel("stencil")
    assert fresh["functions"] == committed["functions"]


def test_timed_on_both_machines(stencil):
    out = {}
    for name in ("cell-be", "opteron280x2"):
        m = load_machine(name)
        g, _ = stencil.stencil_graph(graph_machine(m), n=64)
        out[name] = cellsim.summarise(cellsim.simulate(g, m))
        assert out[name]["ms_per_frame"] > 0 and out[name]["bytes_moved"] >= 2 * 62 * 64 * 64 * 4
    # the SPEs' count: more of them, less time (compute-bound at n = 64)
    few = cellsim.simulate(stencil.stencil_graph(load_machine("cell-be").with_overrides({"spe.count": 2}), n=64)[0],
                           load_machine("cell-be").with_overrides({"spe.count": 2}))
    assert few.makespan_ns > 1.5 * out["cell-be"]["ms_per_frame"] * 1e6


def test_sweep_and_report_through_the_cli(tmp_path, capsys):
    out = tmp_path / "study"
    rc = main(["--plugin", str(PLUGIN), "sweep", "stencil", "--set", "spes=2,8", "--set",
               "local_store=65536,262144", "--set", "memory_bandwidth=x0.5,x1", "--set", "n=32", "--serial",
               "--quiet", "--out", str(out)])
    assert rc == 0
    meta, rows = cellsim.read_results(out)
    assert str(PLUGIN) in meta["identity"]["plugins"]
    status = {(r["spes"], r["local_store"]): r["status"] for r in rows}
    assert status[(8, 262144)] == "ok" and status[(2, 262144)] == "ok"
    ok = {(r["spes"], str(r["memory_bandwidth"])): r["ms_per_frame"] for r in rows if r["status"] == "ok"}
    assert ok[(8, "x1")] < ok[(2, "x1")]
    capsys.readouterr()
    assert main(["study", "report", str(out)]) == 0       # loads the plugin from the study's identity
    assert (out / "report" / "summary.md").exists()


def test_a_bad_plugin_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("raise RuntimeError('oops')\n")
    assert main(["--plugin", str(bad), "info"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.py" in err[0] and "oops" in err[0]
    assert main(["--plugin", str(tmp_path / "none.py"), "info"]) == 2


def test_api_reference_is_current():
    from cellsim.apidoc import render
    assert (ROOT / "docs" / "API.md").read_text() == render(), "regenerate: python -m cellsim.apidoc > docs/API.md"
    for name in cellsim._API:
        assert (getattr(cellsim, name).__doc__ or "").strip(), f"{name} has no docstring"
