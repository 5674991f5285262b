"""Sweeps at scale: the graph cache that lets most points skip graph building gives exactly what building
afresh gives, points go to Dask in batches, and a large design runs through a LocalCluster."""
import pytest

from cellsim import graph_study
from cellsim.machine import load_machine
from cellsim.sweep import Sweep, batch_size, evaluate_point, read_results, run_sweep

POINTS = [  # keys the builders read (SPE count, local store, transfer size) and keys they do not
    {"spes": 4}, {"spes": 4, "queue_depth": 2}, {"spes": 4, "memory_bandwidth": 12.8e9},
    {"spes": 2, "queue_depth": 2}, {"spes": 4, "local_store": 131072}, {"spes": 4, "mfc.max_transfer_bytes": 4096},
    {"spes": 4, "memory_latency": 300}, {"spes": 4, "clock": 1.6e9}, {"spes": 4},
]


@pytest.mark.parametrize("app", ["stream", "gather", "exchange", "sgemm"])
def test_reused_graphs_equal_fresh_ones(app, monkeypatch):
    m = {"cell-be": load_machine("cell-be")}
    cached = graph_study.GraphCache()
    monkeypatch.setattr(graph_study, "_CACHE", cached)
    with_cache = [evaluate_point(app, None, m, "cell-be", p) for p in POINTS]
    assert cached.hits > 0, "points that change only timing keys must reuse the graph"
    fresh = []
    for p in POINTS:
        monkeypatch.setattr(graph_study, "_CACHE", graph_study.GraphCache())
        fresh.append(evaluate_point(app, None, m, "cell-be", p))
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in rows] for rows in (with_cache, fresh)]
    assert strip[0] == strip[1]
    assert all(r["status"] in ("ok", "invalid") for r in with_cache), [r["error"] for r in with_cache]
    assert sum(r["status"] == "ok" for r in with_cache) >= len(POINTS) - 1   # (16 KB commands on a 4 KB MFC)


def test_a_key_the_builder_reads_is_never_shared():
    """A change to a key the builder read (the local store size) builds again; one it did not read reuses."""
    base = load_machine("cell-be")
    c = graph_study.GraphCache()
    from cellsim.examples import stream_graph
    g1 = c.get(stream_graph, base, {"nbytes": 1 << 20})
    assert c.get(stream_graph, base.with_overrides({"memory.latency_cycles": 999}), {"nbytes": 1 << 20}) is g1
    assert c.get(stream_graph, base.with_overrides({"spe.local_store_bytes": 131072}), {"nbytes": 1 << 20}) is not g1
    assert c.get(stream_graph, base, {"nbytes": 2 << 20}) is not g1
    assert (c.hits, c.misses) == (1, 3)


def test_batches():
    assert batch_size(16, 2) == 1          # an app's few long points: one a task, spread over the workers
    assert batch_size(10_000, 2) == 64     # many cheap ones: batched
    assert batch_size(10_000, 64) == 9


def test_a_large_sweep_on_a_local_cluster(tmp_path):
    """1,200 points of the exchange graph through a 2-worker LocalCluster, batched: every point ok, and the
    rows equal a serial run of the same points."""
    points = [{"spes": s, "queue_depth": q, "memory_latency": lat}
              for s in (2, 4, 6, 8) for q in range(1, 16) for lat in range(200, 220)]
    assert len(points) == 1200
    c = run_sweep(Sweep("exchange", tmp_path / "dask", points), workers=2, progress=False)
    assert c["ok"] == 1200
    sample = points[::97]
    run_sweep(Sweep("exchange", tmp_path / "serial", sample), workers=0, progress=False)
    rows = {r["point"]: r for r in read_results(tmp_path / "dask")[1]}
    for r in read_results(tmp_path / "serial")[1]:
        assert {k: v for k, v in r.items() if k not in ("wall_s", "index")} == \
               {k: v for k, v in rows[r["point"]].items() if k not in ("wall_s", "index")}


def test_mocap_levels_shared_between_frames_time_as_rebuilt(monkeypatch):
    """A tree level that evaluates the same candidates in two frames is built and simulated once; the
    frames' timings equal those of rebuilding every level for every frame."""
    import numpy as np
    from cellsim.apps.mocap import timing
    from cellsim.apps.mocap.study import RecordedFrame
    rng = np.random.default_rng(0)
    top = rng.choice(4000, 300, replace=False).astype(np.int32)
    frames = [RecordedFrame([top, rng.choice(4000, 40, replace=False).astype(np.int32)],
                            [500 if k < 2 else 900, 60 + k], 30, 8 + k) for k in range(3)]   # frame 2: more members
    m = load_machine("cell-be")
    calls = []
    real = timing.level_graph
    monkeypatch.setattr(timing, "level_graph", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    shared = timing.time_frames(m, frames, 48, 4000)
    assert calls.count("level1") == 2 and calls.count("level2") == 3
    real_builders = timing._phase_builders
    monkeypatch.setattr(timing, "_phase_builders", lambda *a: [(n, None if "likelihood" in n else key, b)
                                                              for n, key, b in real_builders(*a)])
    assert timing.time_frames(m, frames, 48, 4000) == shared
