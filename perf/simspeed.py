"""Simulating against executing: `python perf/simspeed.py [--frames N]` (or `make bench-simspeed`).

For each app (mocap, gesture, face), in one run, on the same frames:

1. executing a frame on the host: the app's own task graphs on PoCL plus its numpy steps, the median frame
   (the first frame builds the kernels and is not counted): the baseline;
2. modelling the same frame on cell-be: building the frame's graphs for the machine and simulating them,
   with the compiled engine (the default) and with the reference engine (pure Python, bit-identical);
3. the ratio of each to executing: below 1, simulating a frame is cheaper than running it.

Both come from the app's own report (``host.ms_per_frame`` and ``host.model_ms_per_frame``), so what is timed
is what `cellsim run APP` does. Mocap tracks at paper scale (57,136 poses; the dictionary and tree come from
the cache, built first when missing: about 25 minutes once). This machine is noisy: compare the ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.machine import load_machine  # noqa: E402


def _run(app: str, frames: int, engine: str) -> dict:
    os.environ["CELLSIM_ENGINE"] = engine
    cell = load_machine("cell-be")
    if app == "mocap":
        from cellsim.apps.mocap.app import run
        return run(cell, frames=frames, progress=False, compare=[])
    if app == "gesture":
        from cellsim.apps.gesture.app import run
        return run(cell, frames=frames, quality=False, progress=False, compare=[])
    from cellsim.apps.face.app import run
    return run(cell, frames=frames, progress=False, compare=[])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="frames per app (default 12)")
    ap.add_argument("--apps", default="mocap,gesture,face", help="comma-separated (default all three)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    from cellsim.runtime import get_device
    print(f"host: {os.cpu_count()} CPUs; OpenCL device {get_device().description}")
    out = {}
    for app in args.apps.split(","):
        rows = {}
        for engine in ("compiled", "python"):
            rep = _run(app, args.frames, engine)
            h = rep["host"]
            assert h["model_engine"] == engine
            rows[engine] = {"execute_ms": h["ms_per_frame"], "model_ms": h["model_ms_per_frame"]["cell-be"],
                            "predicted_ms": rep["simulated"]["cell-be"]["ms_per_frame"]}
        c, p = rows["compiled"], rows["python"]
        assert c["predicted_ms"] == p["predicted_ms"], "the two engines must predict the same frame time"
        ex = c["execute_ms"]
        print(f"{app:8s} executing a frame {ex:8.1f} ms (baseline) | modelling it on cell-be: compiled "
              f"{c['model_ms']:8.1f} ms = {c['model_ms'] / ex:5.2f}x, reference {p['model_ms']:8.1f} ms = "
              f"{p['model_ms'] / ex:5.2f}x (compiled {p['model_ms'] / c['model_ms']:.1f}x faster) | "
              f"predicted {c['predicted_ms']:.3f} ms a frame on cell-be")
        out[app] = rows
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
