"""Motion-capture host speed: `python perf/mocap.py [CLIP]` (or `make bench-mocap`).

Tracks the held-out clip (default 63_07, the golf swing) at paper scale (57,136 poses, 320 x 240, the
paper-scale tree; dictionary and tree from the cache, built first if missing) and prints the host's
milliseconds per frame against the paper's 15 fps budget (66.7 ms), split into background subtraction
(the bgsub SPE graph on PoCL), features and the filter (priors, tree levels, leaves). The clip is tracked
once untimed (PoCL builds its kernels, caches load) and again, timed. This machine is noisy: compare the
ratio to the baseline printed in the same run. Baseline, measured in the same run on the same observations: an
exhaustive search, the silhouette distance to all 57,136 templates per frame (what the tree avoids).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.apps.mocap.pipeline import Config, track  # noqa: E402
from cellsim.apps.mocap.silhouette import distance_packed, observed_features, pack  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402

BUDGET_MS = 1000 / 15


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    clip = argv[0] if argv else "63_07"
    from cellsim.runtime import get_device
    dev = get_device()
    cell = load_machine("cell-be")
    track(cell, Config(clip=clip), progress=sys.stderr.isatty())   # builds caches and PoCL's kernels
    r2 = track(cell, Config(clip=clip), progress=False)                       # timed, warm
    n = len(r2.results)
    s = r2.seconds
    per = {k.split(".", 1)[1]: v * 1e3 / n for k, v in s.items() if k.startswith("tracking.")}
    total = s["tracking"] * 1e3 / n
    print(f"host: {dev.description}, {n} frames of {clip} at 320 x 240, "
          f"{len(r2.space):,} poses")
    print(f"tracking: {total:.1f} ms/frame = {1000 / total:.1f} fps; {total / BUDGET_MS:.2f}x the paper's "
          f"15 fps budget ({BUDGET_MS:.1f} ms)")
    for k in ("bgsub", "features", "filter", "filter.prior and level 1 likelihoods", "filter.levels",
              "filter.leaves"):
        print(f"  {k:38s} {per.get(k, 0.0):6.1f} ms/frame")
    # baseline: exhaustive search over every template, same observations
    scale = r2.scale
    obs = []
    from cellsim.apps.mocap.video import subtract_background
    for k in range(min(n, 10)):
        f = observed_features(subtract_background(r2.clip.frames[k], r2.clip.background), r2.dictionary.S, scale)
        obs.append(pack(f.mask, f.weight))
    t = time.perf_counter()
    for o in obs:
        d = distance_packed(r2.dictionary.packed, o[None], r2.dictionary.area)
        int(np.argmin(d))
    ex = (time.perf_counter() - t) * 1e3 / len(obs)
    print(f"baseline, exhaustive search over {len(r2.space):,} templates: {ex:.1f} ms/frame "
          f"(the whole tree filter, priors included, takes {per.get('filter', 0.0) / ex:.2f}x that)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
