"""Sweep throughput: `python perf/sweep.py [--points N] [--frames F] [--workers W]` (or `make bench-sweep`).

Times the same mocap sweep (SPE count 1..N on cell-be, the paper-scale workload recorded once, F timed
frames a point) three ways in one run and prints points per second with ratios to the serial baseline:

1. serial: `run_sweep(..., workers=0)`, the baseline;
2. Dask, end to end: a fresh `LocalCluster` of W worker processes, its start-up included;
3. Dask, warm: the same cluster's throughput once started (points over the time from the first submit).

It also checks that all three give identical results (every field but the per-point wall time).
"""
from __future__ import annotations

import argparse
import os
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.sweep import Sweep, read_results, run_sweep  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"


def _rows(d):
    return {r["point"]: {k: v for k, v in r.items() if k != "wall_s"} for r in read_results(d)[1]}


def _warm():
    from cellsim.cost.profile import load_profile
    from cellsim.sweep import load_app
    load_app("mocap")
    for k in ("bgsub", "motion", "silhouette"):
        load_profile(k)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16, help="SPE counts 1..N (default 16)")
    ap.add_argument("--frames", type=int, default=8, help="timed frames per point (default 8)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2, help="LocalCluster workers (default: cores)")
    args = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    record = {"clip": "63_07", "frames": args.frames}
    seed = OUT / f"sweep-bench-workload-f{args.frames}.pkl"
    tmp = Path(tempfile.mkdtemp(prefix="cellsim-sweep-bench-"))
    try:
        if not seed.exists():   # recorded once (tracking the clip at paper scale), then reused
            t = time.perf_counter()
            run_sweep(Sweep("mocap", tmp / "record", [{"spes": 8}], record=record), workers=0, progress=False)
            shutil.copy(tmp / "record" / "workload.pkl", seed)
            print(f"recorded the workload in {time.perf_counter() - t:.1f} s -> {seed}")
        with open(seed, "rb") as f:
            wl = pickle.load(f)
        points = [{"spes": n} for n in range(1, args.points + 1)]

        def fresh(name):
            d = tmp / name
            d.mkdir()
            shutil.copy(seed, d / "workload.pkl")
            return d

        d_serial = fresh("serial")
        c = run_sweep(Sweep("mocap", d_serial, list(points), record=record), workers=0, progress=False)
        t_serial = c["seconds"]

        d_dask = fresh("dask")
        c = run_sweep(Sweep("mocap", d_dask, list(points), record=record), workers=args.workers, progress=False)
        t_dask = c["seconds"]

        # warm: a cluster already up, timed from the first submit to the last result
        from dask.distributed import Client, LocalCluster, as_completed
        from cellsim.machine import load_machine
        from cellsim.sweep import evaluate_point
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            ms = {"cell-be": load_machine("cell-be")}
            wf, mf = client.scatter(wl, broadcast=True), client.scatter(ms, broadcast=True)
            client.run(_warm)          # every worker imports the app and its profiles before the clock starts
            t = time.perf_counter()
            futs = [client.submit(evaluate_point, "mocap", wf, mf, "cell-be", p, pure=False) for p in points]
            warm_rows = [f.result() for f in as_completed(futs)]
            t_warm = time.perf_counter() - t
        same = _rows(d_serial) == _rows(d_dask)
        warm = {r["point"]: r["ms_per_frame"] for r in warm_rows}
        same_warm = all(warm[p] == r["ms_per_frame"] for p, r in _rows(d_serial).items())
        n = len(points)
        print(f"mocap sweep: {n} points (spes=1..{args.points}), {len(wl.frames)} timed frames each, "
              f"{os.cpu_count()} cores here")
        print(f"  {'serial (baseline)':28s} {t_serial:7.2f} s  {n / t_serial:6.2f} points/s  1.00x")
        print(f"  {f'Dask {args.workers} workers, with start-up':28s} {t_dask:7.2f} s  {n / t_dask:6.2f} points/s  "
              f"{t_serial / t_dask:.2f}x")
        print(f"  {f'Dask {args.workers} workers, warm':28s} {t_warm:7.2f} s  {n / t_warm:6.2f} points/s  "
              f"{t_serial / t_warm:.2f}x")
        print(f"  results identical, serial vs Dask: {same}; serial vs warm cluster: {same_warm}")
        return 0 if same and same_warm else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
