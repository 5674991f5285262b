import json

from cellsim.cli import main


def test_roofline_places_every_workload_under_its_roof(tmp_path, capsys):
    """`cellsim roofline --json --plot` gives each workload's intensity and performance, never above its
    roof, names the bandwidth-bound ones, and writes the plot."""
    png = tmp_path / "roof.png"
    assert main(["roofline", "--machine", "cell-be", "--json", "--plot", str(png)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["roofs"]["bandwidth_gbps"] == 25.6 and data["roofs"]["peak_gflops"] == 204.8
    by = {p["workload"]: p for p in data["kernels"]}
    assert set(by) == {"stream", "read", "gather", "exchange", "sgemm"}
    for p in by.values():
        assert p["gops"] <= p["roof_gops"] * (1 + 1e-9)
        assert p["intensity"] > 0 and p["bytes"] > 0
    assert by["stream"]["bound"] == "bandwidth" and by["stream"]["op"] == "int8-op"
    assert by["sgemm"]["op"] == "flop" and by["sgemm"]["intensity"] > 5
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_roofline_filters_by_kernel_and_runs_on_the_host(capsys):
    """--machine host measures PoCL performance and this machine's roofs."""
    assert main(["roofline", "--machine", "host", "--kernel", "sgemm", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [p["workload"] for p in data["kernels"]] == ["sgemm"]
    assert data["roofs"]["source"].startswith("measured now")
    assert data["kernels"][0]["gops"] > 0
