"""``cellsim study report DIR``: what a sweep found, as plots and a short markdown summary.

Written into ``DIR/report/``:

- ``time_vs_<key>.png`` for each swept key: ms per frame against that key, one line per combination of
  the other keys, the paper's frame time marked where the machine is one the paper timed;
- ``breakdown.png``: each point's frame time stacked by phase;
- ``bounds.png``: each point's frame time stacked by the resource that bounds it (each phase's time under
  its own bound);
- ``roofline.png``: the application's kernels under the base machine's roofs;
- ``summary.md``: the points, which resource bounds the application where, and for every numeric key its
  scaling: the elasticity of frame time per step (d ln t / d ln v; -1 is proportional gain) and where the
  curve flattens (from that value on, every step gains less than half of proportional), with the reason
  the model gives there.
"""
from __future__ import annotations

import math
import sys
from collections import defaultdict
from pathlib import Path

from .errors import CellsimError
from .outputs import save_figure, write_text
from .sweep import BOUNDS, read_results

FLAT = 0.5     # |elasticity| below this: a step buys less than half of a proportional gain
BOUND_WORDS = {"compute": "SPE/core compute", "dma_latency": "DMA latency (waiting on tags)",
               "memory_bandwidth": "memory bandwidth", "eib": "the EIB", "spe_port": "an SPE's EIB port",
               "ppe": "the PPE", "parallelism": "too few ready tasks (idle workers)"}


def _numeric(vals) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def _label(row: dict, keys: list[str]) -> str:
    return ", ".join(f"{k}={row[k]}" for k in keys)


def groups_along(rows: list[dict], key: str, keys: list[str]) -> dict[tuple, list[dict]]:
    """The ok rows grouped by the values of every key but ``key``, each group sorted along ``key``."""
    others = [k for k in keys if k != key]
    out: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        out[tuple((k, r[k]) for k in others)].append(r)
    num = _numeric([r[key] for r in rows])
    for g in out.values():
        g.sort(key=lambda r: r[key] if num else str(r[key]))
    return dict(out)


def scaling(group: list[dict], key: str) -> dict:
    """Elasticities along ``key`` and where the curve flattens (None: it does not, within the sweep)."""
    steps = []
    for a, b in zip(group, group[1:]):
        va, vb, ta, tb = float(a[key]), float(b[key]), a["ms_per_frame"], b["ms_per_frame"]
        e = math.log(tb / ta) / math.log(vb / va) if va > 0 and vb > 0 and va != vb and ta > 0 and tb > 0 else 0.0
        steps.append({"from": a[key], "to": b[key], "elasticity": e})
    knee = None
    for i in range(len(steps)):
        if all(abs(s["elasticity"]) < FLAT for s in steps[i:]):
            knee = i
            break
    return {"steps": steps, "knee": None if knee is None else group[knee]}


def _shares(row: dict, phases: list[str]) -> str:
    parts = sorted(((row.get(f"share:{b}", 0.0) or 0.0, b) for b in BOUNDS), reverse=True)
    out = []
    for s, b in parts:
        if s >= 0.01:
            where = _phase_of(row, b, phases)
            out.append(f"{BOUND_WORDS[b]} {s:.0%}" + (f" ({', '.join(where[:3])})" if where else ""))
    return ", ".join(out)


def floors(a: dict, b: dict) -> list[tuple[str, float, list]]:
    """Bounds whose time did not shrink (by 10% or more) from point ``a`` to point ``b`` and that hold at
    least 5% of ``b``'s frame: the parts of the frame the swept key does not buy down."""
    out = []
    for bound in BOUNDS:
        ta = (a.get(f"share:{bound}") or 0.0) * a["ms_per_frame"]
        tb = (b.get(f"share:{bound}") or 0.0) * b["ms_per_frame"]
        if tb >= 0.05 * b["ms_per_frame"] and tb >= 0.9 * ta:
            out.append((bound, tb, a))
    return out


def _phase_of(row: dict, bound: str, phases: list[str]) -> list[str]:
    hit = [p for p in phases if row.get(f"bound:{p}") == bound and (row.get(f"ms:{p}") or 0) > 0]
    return sorted(hit, key=lambda p: -(row.get(f"ms:{p}") or 0))


def explain(row: dict, phases: list[str]) -> str:
    b = row["bound_by"]
    where = _phase_of(row, b, phases)
    longest = max(where, key=lambda p: row.get(f"ms:{p}", 0)) if where else row["bound_phase"]
    return (f"bound by {BOUND_WORDS.get(b, b)} ({row['bound_share']:.0%} of the frame, mostly the {longest} "
            f"phase: {row.get(f'ms:{longest}', 0):.3g} ms); time by bound: {_shares(row, phases)}; SPE compute "
            f"utilisation {row['util:spe_compute']:.0%}, memory {row['util:memory_bandwidth']:.0%}, "
            f"EIB {row['util:eib']:.0%}")


def report(out: str | Path, progress: bool = True) -> dict:
    out = Path(out)
    meta, rows = read_results(out)
    if not rows:
        raise CellsimError(f"{out}/results.csv: no finished points yet")
    keys, phases = meta["keys"], meta["phases"]
    paper = meta.get("paper_ms", {})
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] != "ok"]
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    files = []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    findings = []
    for key in keys:
        if not ok:
            break
        groups = groups_along(ok, key, keys)
        num = _numeric([r[key] for r in ok])
        fig, ax = plt.subplots(figsize=(7.5, 4.8))
        cats = sorted({str(r[key]) for r in ok}) if not num else None
        for gi, (gkey, g) in enumerate(sorted(groups.items(), key=lambda kv: str(kv[0]))):
            if gi >= 10:
                break
            xs = [r[key] for r in g] if num else [cats.index(str(r[key])) for r in g]
            lab = ", ".join(f"{k}={v}" for k, v in gkey) or meta["machine"]
            ax.plot(xs, [r["ms_per_frame"] for r in g], "o-", label=lab)
            if num and len(g) >= 2:
                sc = scaling(g, key)
                findings.append((key, gkey, g, sc))
        machines = {r["machine"] for r in ok}
        for mname in sorted(machines):
            if mname in paper:
                ax.axhline(paper[mname], ls="--", color="red" if mname == "cell-be" else "purple",
                           label=f"paper, {mname}: {paper[mname]:g} ms")
        if num:
            vals = sorted({float(r[key]) for r in ok})
            if vals[0] > 0 and vals[-1] / vals[0] >= 8:
                ax.set_xscale("log", base=2)
        else:
            ax.set_xticks(range(len(cats)), cats, rotation=20)
        ts = [r["ms_per_frame"] for r in ok] + [paper[m] for m in machines if m in paper]
        if min(ts) > 0 and max(ts) / min(ts) > 20:
            ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel("simulated ms per frame")
        ax.set_title(f"{meta['app']} on {meta['machine']}: frame time against {key}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = rep / f"time_vs_{_safe(key)}.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        files.append(path)

    if ok:
        files += _stacked(plt, ok, keys, [(f"ms:{p}", p) for p in phases], "by phase", rep / "breakdown.png", paper)
        files += _stacked(plt, ok, keys, [(f"share:{b}", BOUND_WORDS[b]) for b in BOUNDS], "by bound",
                          rep / "bounds.png", paper, scale_by_total=True)
    roof, roof_points = _roofline(out, meta, rep)
    if roof:
        files.append(roof)
    md = _summary(meta, rows, ok, bad, keys, phases, findings, files, rep, roof_points)
    write_text(rep / "summary.md", md)
    files.append(rep / "summary.md")
    return {"files": [str(f) for f in files], "points": len(rows), "ok": len(ok), "invalid": len(bad),
            "findings": [_finding_text(k, gk, g, sc, phases) for k, gk, g, sc in findings], "summary": md}


def _safe(key: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in key)


def _stacked(plt, ok, keys, parts, what, path, paper, scale_by_total=False) -> list:
    import numpy as np
    rows = sorted(ok, key=lambda r: tuple(str(r[k]) if not isinstance(r[k], (int, float)) else f"{r[k]:020.6f}"
                                          for k in keys))[:60]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(rows) + 2), 4.8))
    bottom = np.zeros(len(rows))
    for col, label in parts:
        vals = np.array([(r.get(col) or 0.0) * (r["ms_per_frame"] if scale_by_total else 1.0) for r in rows])
        if not vals.any():
            continue
        ax.bar(range(len(rows)), vals, bottom=bottom, label=label)
        bottom += vals
    off = []
    for m, ms in paper.items():
        if any(r["machine"] == m for r in rows):
            if ms <= 2 * max(bottom.max(), 1e-9):
                ax.axhline(ms, ls="--", color="red", lw=0.8, label=f"paper, {m}: {ms:g} ms")
            else:
                off.append(f"paper {m}: {ms:g} ms, off scale")
    what = what + (f" ({'; '.join(off)})" if off else "")
    labels = [_label(r, keys) for r in rows]
    if max(map(len, labels)) > 40:     # a listed design of many keys: points by their index in summary.md
        labels = [f"#{r['index']}" for r in rows]
    ax.set_xticks(range(len(rows)), labels, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("simulated ms per frame")
    ax.set_title(f"frame time {what}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return [path]


def _roofline(out: Path, meta: dict, rep: Path):
    import pickle
    from .machine import load_machine
    from .roofline import graph_point, machine_roofs, plot_roofline
    from .sim import simulate
    from .sweep import load_app
    from .user import load_plugins
    plugins = (meta.get("identity") or {}).get("plugins") or {}
    try:        # a study of a user's graph needs the plugin that registered it (its path is in the identity)
        load_plugins(list(plugins))
    except CellsimError as e:
        raise CellsimError(f"{out}: the study's plugin cannot be loaded ({e}); run `cellsim --plugin FILE study "
                           "report` with it") from None
    app = load_app(meta["app"])
    wl_path = out / "workload.pkl"
    if not hasattr(app, "roofline_graphs") or not wl_path.exists():
        return None, []
    try:
        with open(wl_path, "rb") as f:
            wl = pickle.load(f)
    except Exception as e:          # truncated or foreign: the rest of the report does not need it
        print(f"cellsim: warning: {wl_path}: unreadable ({type(e).__name__}); the report has no roofline",
              file=sys.stderr)
        return None, []
    mf = meta.get("machine_file") or ""
    m = load_machine(mf if Path(mf).exists() else meta["machine"])
    roofs = machine_roofs(m)
    points = [graph_point(name, g, simulate(g, m).makespan_ns / 1e9, roofs) for name, g in app.roofline_graphs(wl, m)]
    data = {"machine": m.name, "roofs": roofs, "kernels": points}
    path = rep / "roofline.png"
    plot_roofline(data, str(path))
    return path, points


def _finding_text(key, gkey, g, sc, phases) -> str:
    first, last = g[0], g[-1]
    where = ", ".join(f"{k}={v}" for k, v in gkey)
    gain = first["ms_per_frame"] / last["ms_per_frame"] if last["ms_per_frame"] else float("inf")
    ratio = float(last[key]) / float(first[key]) if float(first[key]) else float("nan")
    s = (f"**{key}** {first[key]} to {last[key]}{' (' + where + ')' if where else ''}: "
         f"{first['ms_per_frame']:.3g} to {last['ms_per_frame']:.3g} ms per frame, {gain:.2f}x for a "
         f"{ratio:.3g}x change. ")
    parts = [f"{st['from']}->{st['to']}: {st['elasticity']:+.2f}" for st in sc["steps"]]
    if len(parts) > 12:                                  # a 100-value key: its ends
        parts = [*parts[:6], f"... ({len(parts) - 12} more steps)", *parts[-6:]]
    es = ", ".join(parts)
    s += f"Elasticity per step: {es}. "
    k = sc["knee"]
    if k is not None:
        s += (f"It flattens from {key}={k[key]} on (every further step gains less than half of proportional): "
              f"there the frame is {explain(k, phases)}. ")
    else:
        s += (f"It does not flatten within the sweep (last step {sc['steps'][-1]['elasticity']:+.2f}). ")
    if last["ms_per_frame"] < first["ms_per_frame"]:
        frm = k if k is not None else first
        fl = floors(frm, last)
        if fl:
            s += (f"What did not shrink (or grew) from {key}={frm[key]} to {last[key]}: "
                  + "; ".join(f"{BOUND_WORDS[b]}, {t:.3g} ms at {key}={last[key]} "
                              f"({', '.join(_phase_of(last, b, phases)[:3])})" for b, t, _ in fl) + ". ")
    if first["bound_by"] != last["bound_by"]:
        s += (f"The bound moves from {BOUND_WORDS.get(first['bound_by'])} at {key}={first[key]} to "
              f"{BOUND_WORDS.get(last['bound_by'])} at {key}={last[key]}. ")
    s += f"At {key}={last[key]}: {explain(last, phases)}."
    return s


def _summary(meta, rows, ok, bad, keys, phases, findings, files, rep, roof_points) -> str:
    w = meta.get("workload", {})
    paper = meta.get("paper_ms", {})
    L = [f"# Study: {meta['app']} on {meta['machine']}", ""]
    L.append(f"{len(rows)} points ({len(ok)} ok, {len(bad)} invalid or failed); swept keys: "
             f"{', '.join(keys)}. Workload: " + ", ".join(f"{k} {v}" for k, v in w.items()) + ".")
    L.append("")
    if findings:
        L += ["## Scaling", ""]
        for k, gk, g, sc in findings:
            L += ["- " + _finding_text(k, gk, g, sc, phases), ""]
    if ok:
        L += ["## What bounds it where", ""]
        by: dict = defaultdict(list)
        for r in ok:
            by[r["bound_by"]].append(r)
        for b, rs in sorted(by.items(), key=lambda kv: -len(kv[1])):
            lo = min(rs, key=lambda r: r["ms_per_frame"])
            hi = max(rs, key=lambda r: r["ms_per_frame"])
            L.append(f"- **{BOUND_WORDS.get(b, b)}** bounds {len(rs)} of {len(ok)} points "
                     f"({lo['ms_per_frame']:.3g} to {hi['ms_per_frame']:.3g} ms per frame), e.g. "
                     f"{_label(lo, keys)}.")
        L.append("")
        L += ["## Points", ""]
        head = ["#", *keys, "ms/frame", *(["vs paper"] if paper else []), "bound by", "share", "slowest phase",
                "SPE compute", "memory", "EIB"]
        L.append("| " + " | ".join(head) + " |")
        L.append("|" + "---|" * len(head))
        for r in sorted(ok, key=lambda r: r["index"]):
            vs = [f"{r['ms_per_frame'] / paper[r['machine']]:.3f}x" if r["machine"] in paper else ""] if paper else []
            L.append("| " + " | ".join([str(r["index"]), *(str(r[k]) for k in keys), f"{r['ms_per_frame']:.4g}", *vs, r["bound_by"],
                                        f"{r['bound_share']:.0%}", r["bound_phase"],
                                        f"{r['util:spe_compute']:.0%}", f"{r['util:memory_bandwidth']:.0%}",
                                        f"{r['util:eib']:.0%}"]) + " |")
        L.append("")
    if bad:
        L += ["## Invalid points", ""]
        for r in sorted(bad, key=lambda r: r["index"]):
            L.append(f"- {_label(r, keys)}: {r['status']}: {r['error']}")
        L.append("")
    if roof_points:
        L += ["## Kernels on the roofline (base machine)", ""]
        for p in roof_points:
            L.append(f"- {p['workload']} ({', '.join(p['kernels'])}): intensity {p['intensity']:.3g} {p['op']}/B, "
                     f"{p['gops']:.3g} G{p['op']}/s, {p['fraction_of_roof']:.0%} of its {p['bound']} roof")
        L.append("")
    L += ["## Files", ""] + [f"- [{Path(f).name}]({Path(f).name})" for f in files if Path(f).parent == rep]
    return "\n".join(L) + "\n"
