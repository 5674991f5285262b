"""How the filter's likelihood sharpness (lambda) and motion-model width (sigma scale) were chosen:
`python perf/mocap_tune.py`.

On *validation* clips only: 69_18 (a turn) and 63_03 (a golf swing), rendered in the paper's scene and
tracked against the paper-scale pose space that leaves out 63_07 (the default held-out clip). These two
clips are in that pose space (their frames, subsampled, are samples), so they measure the filter's lag,
noise and flips, not the dictionary's coverage; the held-out test clips 63_07 and 69_17 are never used
here. Prints MPJPE, median, flips and error over the dictionary's floor per point of the grid, and the
point chosen (the lowest mean MPJPE over both clips). docs/MOCAP.md has the table.
"""
from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.apps.mocap.app import dictionary_floor, flipped  # noqa: E402
from cellsim.apps.mocap.filter import FilterParams  # noqa: E402
from cellsim.apps.mocap.pipeline import Config, track  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402

CLIPS = ("69_18", "63_03")
HELD_OUT = "63_07"
LAMBDAS = (30.0, 100.0, 300.0)
SIGMA_SCALES = (1.0, 2.0, 3.0)


def main(argv=None) -> int:
    cell = load_machine("cell-be")
    rows = {}
    for lam, ss in itertools.product(LAMBDAS, SIGMA_SCALES):
        for clip in CLIPS:
            r = track(cell, Config(clip=clip, held_out=HELD_OUT, params=FilterParams(lam=lam, sigma_scale=ss)),
                      progress=False)
            floor = dictionary_floor(r.space.vectors, r.clip.true_vectors)
            flips = sum(flipped(r.space.vectors[f.best], r.clip.true_vectors[k]) for k, f in enumerate(r.results))
            rows[(lam, ss, clip)] = (r.errors_mm.mean(), np.median(r.errors_mm), flips, len(r.results), floor.mean())
            e = rows[(lam, ss, clip)]
            print(f"lambda {lam:5.0f} sigma x{ss:.0f} {clip}: MPJPE {e[0]:5.1f} mm (median {e[1]:5.1f}), "
                  f"flips {e[2]}/{e[3]}, floor {e[4]:.1f} mm, x{e[0] / e[4]:.2f} the floor", flush=True)
    best = min(itertools.product(LAMBDAS, SIGMA_SCALES), key=lambda k: np.mean([rows[(*k, c)][0] for c in CLIPS]))
    print(f"chosen: lambda {best[0]:.0f}, sigma scale {best[1]:.0f} "
          f"(mean MPJPE {np.mean([rows[(*best, c)][0] for c in CLIPS]):.1f} mm over {', '.join(CLIPS)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
