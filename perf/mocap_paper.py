"""The paper check: `python perf/mocap_paper.py` (or `make paper`).

1. Runs the paper-scale configuration (57,136 poses, the JIS body nearest 170 cm / 92 cm, 48 x 48
   silhouettes, the tree thresholds chosen for the paper's node counts) on both default held-out clips
   (a golf swing and a turn) and prints, per clip, the predicted Cell and PC milliseconds per frame next
   to the paper's 86 and 128 with the ratio, the tracking error, and this machine's own ms per frame
   against the paper's 15 fps (66.7 ms) as the host goal.
2. Sweeps silhouette resolution x evaluations per frame on both machine models with `cellsim sweep`'s
   engine (the golf clip's recorded workload; results in perf/results/sweep-63_07/) and draws it with the
   paper's two figures marked: perf/results/mocap-sweep.png.
3. The SPE-count study: SPEs 1..16 on cell-be, all recorded frames, and its study report
   (perf/results/study-spes/report/summary.md), printing where the scaling flattens and why.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellsim.apps.mocap.app import run  # noqa: E402
from cellsim.apps.mocap.pipeline import DEFAULT_CLIPS  # noqa: E402
from cellsim.machine import load_machine  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"


SIZES = [32, 48, 64, 96, 128]
EVALS = [0.25, 1.0, 4.0, 16.0]      # multiples of the recorded candidates per level


def sweep(clip: str):
    """Silhouette side x evaluations per frame, on both machines, with the sweep engine (cellsim sweep):
    the clip's recorded workload, 8 of its frames timed per point. Returns {(S, E): (cell ms, pc ms)} and
    the recorded evaluations per frame."""
    from cellsim.sweep import Sweep, cross_product, read_results, run_sweep
    d = OUT / f"sweep-{clip}"
    pts = cross_product([("machine", ["cell-be", "opteron280x2"]), ("silhouette", SIZES), ("evaluations", EVALS)])
    run_sweep(Sweep("mocap", d, pts, record={"clip": clip, "frames": 8}), workers=None, progress=sys.stderr.isatty())
    meta, rows = read_results(d)
    e0 = meta["workload"]["evaluations_per_frame"]
    table = {}
    for S in SIZES:
        for E in EVALS:
            got = {r["machine"]: r for r in rows if r["silhouette"] == S and r["evaluations"] == E}
            ms = [got[m]["ms_per_frame"] if m in got and got[m]["status"] == "ok" else float("nan")
                  for m in ("cell-be", "opteron280x2")]
            for r in rows:
                if r["silhouette"] == S and r["evaluations"] == E and r["status"] != "ok":
                    print(f"  S={S} E={E * e0:.0f}: invalid point: {r['error']}")
            table[(S, round(E * e0))] = tuple(ms)
    return SIZES, [round(E * e0) for E in EVALS], table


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
    cell = load_machine("cell-be")
    marks: dict = {"cell-be": {}, "opteron280x2": {}}
    reports = {}
    for clip in DEFAULT_CLIPS:
        rep = run(cell, bvh=clip, progress=sys.stderr.isatty(), video=str(OUT / f"mocap-{clip}.mp4"))
        reports[clip] = rep
        w, q = rep["workload"], rep["quality"]
        print(f"{clip}: {q['frames']} frames, MPJPE {q['mpjpe_mm']:.0f} mm (median {q['median_error_mm']:.0f}); "
              f"the dictionary's floor {q['dictionary_floor_mm']:.0f} mm (x{q['error_over_floor']:.2f}); "
              f"front/back flips {q['front_back_flips']}/{q['frames']}; tree {w['tree_nodes']}")
        print(f"  per frame: {w['priors_per_frame']:,.0f} prior pairs ({w['particles_per_frame']:.0f} particles), "
              f"likelihoods per level {[round(e) for e in w['evaluations_per_level']]}, nodes kept per level "
              f"{[round(e) for e in w['nodes_kept_per_level']]}, {w['leaf_samples_per_frame']:.0f} leaf samples")
        for name, paper in (("cell-be", 86.0), ("opteron280x2", 128.0)):
            s = rep["simulated"][name]
            marks[name][clip] = (w["evaluations_per_frame"], s["ms_per_frame"])
            print(f"  {name:13s} predicted {s['ms_per_frame']:8.3f} ms/frame   paper {paper:5.0f} ms   "
                  f"ratio {s['ms_per_frame'] / paper:.4f}   slowest phase {s['bound_phase']} ({s['bound_by']})")
            print("      " + ", ".join(f"{n} {v['ms']:.2f} ms ({v['bound_by']})" for n, v in s["phases"].items()))
        print(f"  host (this machine) {rep['host']['ms_per_frame']:.1f} ms/frame; the paper's 15 fps is 66.7 ms "
              f"(ratio {rep['host']['ms_per_frame'] / 66.7:.2f})")
    from cellsim.apps.mocap.app import plot_errors
    plot_errors(str(OUT / "mocap-errors.png"), [
        (f"{c} ({'golf swing' if c == '63_07' else 'turn'}) on {r['config']['body']}",
         np.array(r["quality"]["per_frame_error_mm"], float), np.array(r["quality"]["per_frame_floor_mm"], float),
         [k in r["quality"]["flipped_frames"] for k in range(r["quality"]["frames"])]) for c, r in reports.items()])
    print(f"errors per frame: {OUT / 'mocap-errors.png'}")
    sizes, evals, table = sweep(DEFAULT_CLIPS[0])
    plot(sizes, evals, table, marks, OUT / "mocap-sweep.png")
    print(f"sweep: {OUT / 'mocap-sweep.png'}")
    for S in sizes:
        print(f"  {S:3d}x{S:<3d} " + "  ".join(f"E={E:6d}: cell {table[(S, E)][0]:7.2f} pc {table[(S, E)][1]:7.2f} ms"
                                              for E in evals)
              + ("   (the 57,136-template dictionary does not fit the 256 MB of cell-be)"
                 if np.isnan(table[(S, evals[0])][0]) else ""))
    from cellsim.study import report
    from cellsim.sweep import Sweep, run_sweep
    d = OUT / "study-spes"
    run_sweep(Sweep("mocap", d, [{"spes": n} for n in range(1, 17)], record={"clip": DEFAULT_CLIPS[0]}),
              progress=sys.stderr.isatty())
    r = report(d)
    print(f"SPE-count study ({d / 'report' / 'summary.md'}):")
    for f in r["findings"]:
        print("  " + f.replace("**", ""))
    (OUT / "mocap-paper.json").write_text(json.dumps(
        {c: {"quality": r["quality"], "workload": r["workload"], "simulated": r["simulated"], "host": r["host"]}
         for c, r in reports.items()}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
