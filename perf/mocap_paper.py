"""The paper check: `python perf/mocap_paper.py` (or `make paper`).

1. Runs the paper-scale configuration (57,136 poses, the JIS body nearest 170 cm / 92 cm, 48 x 48
   silhouettes, the tree thresholds chosen for the paper's node counts) on both default held-out clips
   (a golf swing and a turn) and prints, per clip, the predicted Cell and PC milliseconds per frame next
   to the paper's 86 and 128 with the ratio, the tracking error, and this machine's own ms per frame
   against the paper's 15 fps (66.7 ms) as the host goal.
2. Sweeps silhouette resolution x evaluations per frame on the machine models (the recorded workload's
   other phases kept) and draws it with the paper's two figures marked: perf/results/mocap-sweep.png.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.apps.mocap.app import run  # noqa: E402
from cellsim.apps.mocap.pipeline import DEFAULT_CLIPS  # noqa: E402
from cellsim.apps.mocap.timing import frame_phases, time_frame  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"


class _Frame:
    """A synthetic frame workload: E level-1 evaluations, the rest as a typical tracked frame."""

    def __init__(self, evals: int, n_samples: int, rng):
        self.candidates = [rng.integers(0, n_samples, evals), rng.integers(0, n_samples, 200),
                           rng.integers(0, n_samples, 200), rng.integers(0, n_samples, 300)]
        self.prior_pairs = [evals * 64, 200 * 64, 200 * 64, 300 * 64]


def sweep(cell, pc, n_samples=57136):
    rng = np.random.default_rng(0)
    sizes = [32, 48, 64, 96, 128]
    evals = [2000, 8000, 32000, 128000]
    table = {}
    from cellsim.errors import CellsimError
    for S in sizes:
        for E in evals:
            fr = _Frame(E, n_samples, rng)
            try:
                t = time_frame(frame_phases(cell, fr, fr.candidates, S, n_samples), [cell, pc])
                table[(S, E)] = (t["cell-be"]["ms"], t["opteron280x2"]["ms"])
            except CellsimError as e:   # e.g. the dictionary does not fit the Cell's main memory
                table[(S, E)] = (float("nan"), float("nan"))
                print(f"  S={S} E={E}: invalid point: {e}")
    return sizes, evals, table


def plot(sizes, evals, table, marks, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, k, name, paper in ((axs[0], 0, "cell-be", 86), (axs[1], 1, "opteron280x2", 128)):
        for S in sizes:
            ys = [table[(S, E)][k] for E in evals]
            if all(np.isnan(ys)):
                continue
            ax.loglog(evals, ys, "o-", label=f"{S} x {S}")
        ax.axhline(paper, color="red", ls="--", label=f"paper: {paper} ms")
        for clip, (e, ms) in marks.get(name, {}).items():
            ax.plot([e], [ms], "k*", ms=12)
            ax.annotate(f"{clip} (predicted)", (e, ms), textcoords="offset points", xytext=(6, 4), fontsize=8)
        ax.set_title(f"{name}: ms per frame")
        ax.set_xlabel("silhouette evaluations per frame")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, title="silhouette")
    axs[0].set_ylabel("simulated ms per frame")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    OUT.mkdir(exist_ok=True)
    cell, pc = load_machine("cell-be"), load_machine("opteron280x2")
    marks: dict = {"cell-be": {}, "opteron280x2": {}}
    reports = {}
    for clip in DEFAULT_CLIPS:
        rep = run(cell, bvh=clip, progress=sys.stderr.isatty(), video=str(OUT / f"mocap-{clip}.mp4"))
        reports[clip] = rep
        w, q = rep["workload"], rep["quality"]
        print(f"{clip}: {q['frames']} frames, MPJPE {q['mpjpe_mm']:.0f} mm (median {q['median_error_mm']:.0f}), "
              f"front/back flips {q['front_back_flips']}, tree {w['tree_nodes']}, "
              f"{w['evaluations_per_frame']:.0f} evaluations/frame")
        for name, paper in (("cell-be", 86.0), ("opteron280x2", 128.0)):
            s = rep["simulated"][name]
            marks[name][clip] = (w["evaluations_per_frame"], s["ms_per_frame"])
            print(f"  {name:13s} predicted {s['ms_per_frame']:8.3f} ms/frame   paper {paper:5.0f} ms   "
                  f"ratio {s['ms_per_frame'] / paper:.4f}   slowest phase {s['bound_phase']} ({s['bound_by']})")
        print(f"  host (this machine) {rep['host']['ms_per_frame']:.1f} ms/frame; the paper's 15 fps is 66.7 ms "
              f"(ratio {rep['host']['ms_per_frame'] / 66.7:.2f})")
    sizes, evals, table = sweep(cell, pc)
    plot(sizes, evals, table, marks, OUT / "mocap-sweep.png")
    print(f"sweep: {OUT / 'mocap-sweep.png'}")
    for S in sizes:
        print(f"  {S:3d}x{S:<3d} " + "  ".join(f"E={E:6d}: cell {table[(S, E)][0]:7.2f} pc {table[(S, E)][1]:7.2f} ms"
                                              for E in evals)
              + ("   (the 57,136-template dictionary does not fit the 256 MB of cell-be)"
                 if np.isnan(table[(S, evals[0])][0]) else ""))
    (OUT / "mocap-paper.json").write_text(json.dumps(
        {c: {"quality": r["quality"], "workload": r["workload"], "simulated": r["simulated"], "host": r["host"]}
         for c, r in reports.items()}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
