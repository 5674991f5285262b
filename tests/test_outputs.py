import json

import pytest

from cellsim.cli import main
from cellsim.report import SCHEMA, atomic_write, validate_report


def test_run_writes_report_and_trace(tmp_path, capsys):
    """`cellsim run` writes a schema-valid report and a Perfetto-loadable trace."""
    rep, tr = tmp_path / "r.json", tmp_path / "t.json"
    assert main(["run", "stream", "--size", str(1 << 20), "--report", str(rep), "--trace", str(tr)]) == 0
    r = json.loads(rep.read_text())
    validate_report(r)
    assert r["schema"] == SCHEMA and r["app"] == "stream" and r["quality"]["matches_numpy"] is True
    assert set(r["simulated"]) == {"cell-be", "opteron280x2"}
    for sim in r["simulated"].values():
        assert sim["ms_total"] > 0 and sim["bytes_moved"] == 2 << 20 and sim["bound_by"]
    assert r["host"]["device"] and r["host"]["ms_total"] > 0
    t = json.loads(tr.read_text())
    ev = t["traceEvents"]
    names = {e["args"]["name"] for e in ev if e.get("name") == "process_name"}
    assert names == {"cell-be", "opteron280x2"}
    threads = {e["args"]["name"] for e in ev if e.get("name") == "thread_name" and e["pid"] == 1}
    assert {"PPE thread 0", "SPE0", "SPE7", "SPE0 MFC slot 0"} <= threads
    # the PC's tracks in PC terms: cores, their transfers, the OS scheduler; no SPE, MFC or local store
    pc = {e["args"]["name"] for e in ev if e.get("name") == "thread_name" and e["pid"] == 2}
    assert {"OS scheduler 0", "core0", "core3", "core0 transfers 0"} <= pc
    pc_names = pc | {e["name"] for e in ev if e["ph"] == "C" and e["pid"] == 2}
    assert not any(w in n for n in pc_names for w in ("SPE", "MFC", "local store", "PPE"))
    assert min(e["tid"] for e in ev if "tid" in e) >= 1           # tids start at 1
    # what the trace covers, and where it came from
    meta = t["metadata"]
    assert meta["app"] == "stream" and "stream graph" in meta["covers"]
    assert meta["cellsim_version"] and meta["command_line"].startswith("cellsim run stream")
    assert len(meta["machines"][0]["file_sha256"]) == 64
    # flow arrows from each get to the compute it feeds: one start and one end per arrow, the end on an SPE
    starts = [e for e in ev if e["ph"] == "s" and e["pid"] == 1]
    ends = {e["id"]: e for e in ev if e["ph"] == "f" and e["pid"] == 1}
    assert starts and {e["id"] for e in starts} == set(ends)
    assert all(100 <= ends[e["id"]]["tid"] < 1000 and ends[e["id"]]["ts"] >= e["ts"] for e in starts)
    phases = {e["ph"] for e in ev}
    assert {"X", "C", "M"} <= phases
    cats = {e.get("cat") for e in ev if e["ph"] == "X"}
    assert {"task", "compute", "dma"} <= cats
    counters = {(e["name"], k) for e in ev if e["ph"] == "C" for k in e["args"]}
    assert ("SPE0 local store", "bytes") in counters and ("XDR bandwidth", "GB/s") in counters
    assert not any(n.endswith(k) for n, k in counters)           # Perfetto shows "name key": no doubled unit
    for e in ev:
        if e["ph"] == "X":
            assert e["dur"] >= 0 and e["ts"] >= 0
    # slices on one MFC-slot track never overlap, so they nest in Perfetto
    by_tid = {}
    for e in ev:
        if e["ph"] == "X" and e.get("cat") == "dma" and e["pid"] == 1:
            by_tid.setdefault(e["tid"], []).append((e["ts"], e["ts"] + e["dur"]))
    for spans in by_tid.values():
        spans.sort()
        assert all(b[0] >= a[1] - 1e-9 for a, b in zip(spans, spans[1:]))


def test_plan_error_is_one_line_and_keeps_earlier_output(tmp_path, capsys):
    """A DMA plan breaking an MFC rule exits 2 with one line, and an existing report is left intact."""
    rep = tmp_path / "r.json"
    rep.write_text('{"kept": true}')
    assert main(["run", "stream", "--chunk", "20000", "--report", str(rep)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "argument --chunk: 20000: must be an integer in 16..16,384" in err
    assert json.loads(rep.read_text()) == {"kept": True}
    # the same rule from the plan itself (the API has no argument parser in front of it)
    from cellsim.errors import DmaSizeError
    from cellsim.examples import stream_graph
    from cellsim.machine import load_machine
    with pytest.raises(DmaSizeError, match="task 'xor0'.*20000 B exceeds the MFC limit of 16384 B"):
        stream_graph(load_machine("cell-be"), chunk=20000)


def test_local_store_overflow_from_the_cli(capsys):
    assert main(["run", "stream", "--chunk", "16384", "--buffers", "16"]) == 2
    err = capsys.readouterr().err
    assert "LocalStore" not in err and "does not fit" in err and "local store 262144 B" in err


def test_atomic_write_leaves_the_old_file_on_failure(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("old")

    class Boom:
        def __str__(self):
            raise RuntimeError("boom")
    with pytest.raises(TypeError):
        atomic_write(p, Boom())  # not a str: the write fails before the rename
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["x.json"]


def test_report_validation_names_the_key():
    with pytest.raises(ValueError, match="missing key 'simulated'"):
        validate_report({"schema": SCHEMA, "app": "a", "provenance": {}, "config": {}, "workload": {}, "host": {},
                         "quality": {}})


def test_bench_dma_json_shape(capsys):
    """`cellsim bench dma --json` covers every pattern, size, SPE count and depth the issue lists."""
    assert main(["bench", "dma", "--machine", "cell-be", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["machine"] == "cell-be"
    res = out["results"]
    for r in res:
        assert set(r) >= {"pattern", "spes", "size", "depth", "gbps", "ns"}
        assert r["gbps"] > 0 and r["ns"] > 0
    got = {(r["pattern"], r["spes"], r["size"], r["depth"]) for r in res}
    for pat in ("get", "put"):
        for spes in (1, 2, 4, 6, 8):
            for depth in (1, 16):
                for size in (128, 256, 512, 1024, 2048, 4096, 8192, 16384):
                    assert (pat, spes, size, depth) in got
    pats = {r["pattern"] for r in res}
    assert pats == {"get", "put", "ls-ls", "exchange", "fan-out", "hotspot", "latency"}
    assert {r["spes"] for r in res if r["pattern"] in ("ls-ls", "exchange")} == {2, 4, 6, 8}
    assert {r["spes"] for r in res if r["pattern"] == "fan-out"} == set(range(1, 8))
    lat = {(r["source"], r["size"]): r for r in res if r["pattern"] == "latency"}
    assert set(lat) == {(src, 16 << k) for src in ("memory", "local-store") for k in range(11)}
    # each figure beside the physical limit it is bounded by, and within it
    for r in res:
        if r["pattern"] == "latency":
            assert r["ns"] >= r["floor_ns"] and r["bound"]
        else:
            assert 0 < r["gbps"] <= r["peak_gbps"] + 1e-9 and r["bound"]
    # a latency grows with the size, and from memory it is the larger
    for src in ("memory", "local-store"):
        ns = [lat[(src, 16 << k)]["ns"] for k in range(11)]
        assert ns == sorted(ns)
    assert all(lat[("memory", s)]["ns"] > lat[("local-store", s)]["ns"] for s in (16, 1024, 16384))


def test_bench_dma_refuses_an_smp(capsys):
    assert main(["bench", "dma", "--machine", "opteron280x2"]) == 2
    assert "no MFC" in capsys.readouterr().err


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for c in ("info", "run", "bench", "demo"):
        assert c in out
