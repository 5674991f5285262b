"""Chrome trace-event JSON (opens in Perfetto / chrome://tracing) from simulated runs.

One process per machine. Threads (tids from 1): each PPE thread (on the PC, the OS scheduler), each SPE (on
the PC, each core), and one track per MFC queue slot of each SPE (on the PC: the core's transfers through
its caches, one track per transfer in flight), so DMA slices never overlap on a track. ``X`` slices for
kernels, DMA commands and PPE work; flow arrows from each get to the compute step it feeds (the first one
on that SPE to start after the data arrived); ``C`` counters for local-store (on the PC, buffer)
occupancy per worker and memory bandwidth in GB/s per memory (XDR, each PC socket's DDR). Times are
microseconds. The top-level ``metadata`` says what the trace covers and where it came from (version,
revision, command line, machines' SHA-256).
"""
from __future__ import annotations

import bisect
import json
from pathlib import Path

from .outputs import write_text

_SLOT_TID = 1000
_PHASE_TID = 99


def _names(m) -> dict:
    if m.kind == "cell":
        return {"host": "PPE thread {}", "worker": "SPE", "slot": "{} MFC slot {}", "store": "{} local store"}
    return {"host": "OS scheduler {}", "worker": "core", "slot": "{} transfers {}", "store": "{} buffers"}


def trace_events(res, pid: int = 1, offset_us: float = 0.0) -> list[dict]:
    """The events of one simulated run as process ``pid``, shifted by ``offset_us``."""
    m = res.machine
    tr = res.trace
    nm = _names(m)
    label = nm["worker"]
    ev: list[dict] = [{"ph": "M", "pid": pid, "name": "process_name", "args": {"name": m.name}}]
    nthreads = m.ppe.threads if m.kind == "cell" else 1
    for i in range(nthreads):
        ev.append({"ph": "M", "pid": pid, "tid": 1 + i, "name": "thread_name", "args": {"name": nm["host"].format(i)}})
    for w in range(len(res.workers)):
        ev.append({"ph": "M", "pid": pid, "tid": 100 + w, "name": "thread_name", "args": {"name": f"{label}{w}"}})
        ev.append({"ph": "M", "pid": pid, "tid": 100 + w, "name": "thread_sort_index", "args": {"sort_index": 100 + 2 * w}})
    slots = sorted({(d[0], d[1]) for d in tr.get("dma", [])})
    for w, k in slots:
        tid = _SLOT_TID + w * 64 + k
        ev.append({"ph": "M", "pid": pid, "tid": tid, "name": "thread_name",
                   "args": {"name": nm["slot"].format(f"{label}{w}", k)}})
        ev.append({"ph": "M", "pid": pid, "tid": tid, "name": "thread_sort_index", "args": {"sort_index": 101 + 2 * w}})
    o = offset_us
    for rec in res.tasks:
        if rec is None:
            continue
        tid = 1 if rec["unit"] == "PPE" else 100 + int(rec["unit"][len(label):])
        ev.append({"ph": "X", "pid": pid, "tid": tid, "name": rec["task"], "cat": "task",
                   "ts": o + rec["start"] / 1e3, "dur": (rec["end"] - rec["start"]) / 1e3})
        if rec["unit"] != "PPE":
            name = nm["store"].format(rec["unit"])
            ev.append({"ph": "C", "pid": pid, "name": name, "ts": o + rec["start"] / 1e3,
                       "args": {"bytes": rec.get("ls_bytes", 0)}})
            ev.append({"ph": "C", "pid": pid, "name": name, "ts": o + rec["end"] / 1e3, "args": {"bytes": 0}})
    computes: dict[int, list] = {}
    for w, task, step, t, dur, _ls in tr.get("compute", []):
        ev.append({"ph": "X", "pid": pid, "tid": 100 + w, "name": step, "cat": "compute",
                   "ts": o + t / 1e3, "dur": dur / 1e3, "args": {"task": task}})
        computes.setdefault(w, []).append(t)
    for v in computes.values():
        v.sort()
    flow = pid << 32
    for d in tr.get("dma", []):
        w, k, name, t, dur, size = d[:6]
        op = d[6] if len(d) > 6 else 0
        tid = _SLOT_TID + w * 64 + k
        ev.append({"ph": "X", "pid": pid, "tid": tid, "name": name, "cat": "dma",
                   "ts": o + t / 1e3, "dur": dur / 1e3, "args": {"bytes": size}})
        starts = computes.get(w)
        if op == 1 and starts:          # a get feeds the first compute on its SPE to start after it lands
            i = bisect.bisect_left(starts, t + dur)
            if i < len(starts):
                flow += 1
                ev.append({"ph": "s", "pid": pid, "tid": tid, "id": flow, "name": "feeds", "cat": "flow",
                           "ts": o + (t + dur / 2) / 1e3})
                ev.append({"ph": "f", "bp": "e", "pid": pid, "tid": 100 + w, "id": flow, "name": "feeds",
                           "cat": "flow", "ts": o + starts[i] / 1e3})
    for thread, name, t, dur in tr.get("ppe", []):
        ev.append({"ph": "X", "pid": pid, "tid": 1 + thread, "name": name, "cat": "ppe", "ts": o + t / 1e3,
                   "dur": dur / 1e3})
    mem: dict[str, list] = {}     # the Cell's XDR channels (XDR0, XDR1) as one counter; each PC socket its own
    for l in res.links:
        if l.kind == "memory" and l.intervals:
            mem.setdefault(l.name.rstrip("0123456789"), []).extend(l.intervals)
    for name, intervals in mem.items():
        ev.extend(_bandwidth_counter(pid, f"{name} bandwidth", intervals, res.makespan_ns, o))
    return ev


def _bandwidth_counter(pid: int, name: str, intervals, span_ns: float, offset_us: float = 0.0,
                       bins: int = 400) -> list[dict]:
    if span_ns <= 0:
        return []
    width = max(span_ns / bins, 1.0)
    nb = int(span_ns // width) + 1
    acc = [0.0] * nb
    for s, e, nbytes in intervals:
        if e <= s:
            continue
        rate = nbytes / (e - s)
        b0, b1 = int(s // width), min(int(e // width), nb - 1)
        for b in range(b0, b1 + 1):
            lo, hi = max(s, b * width), min(e, (b + 1) * width)
            if hi > lo:
                acc[b] += rate * (hi - lo)
    return [{"ph": "C", "pid": pid, "name": name, "ts": offset_us + b * width / 1e3, "args": {"GB/s": acc[b] / width}}
            for b in range(nb)]


def _plain(o):
    """numpy scalars (a plan's sizes and offsets may be numpy integers) as their Python values."""
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def dump_trace(events: list[dict], metadata: dict | None = None) -> str:
    out = {"traceEvents": events, "displayTimeUnit": "ns"}
    if metadata:
        out["metadata"] = metadata
    return json.dumps(out, default=_plain)


def _metadata(machines, covers: str, app: str | None, extra: dict | None) -> dict:
    from .provenance import provenance
    return {"app": app, "covers": covers, **(extra or {}), **provenance(machines)}


def write_trace(path: str | Path, results: list, *, covers: str | None = None, app: str | None = None,
                extra: dict | None = None) -> None:
    """One trace holding every simulated machine's run of one graph (one process each)."""
    events: list[dict] = []
    for pid, res in enumerate(results, start=1):
        events.extend(trace_events(res, pid))
    machines = [r.machine for r in results]
    covers = covers or f"one run of the graph on {', '.join(m.name for m in machines)}"
    write_text(path, dump_trace(events, _metadata(machines, covers, app, extra)))


def write_phases_trace(path: str | Path, runs: list, *, covers: str, app: str, extra: dict | None = None) -> None:
    """A frame's phases, one after another, per machine (a process each): every phase simulated with
    tracing, its events shifted to where the phase starts, plus a ``phases`` track. ``runs`` is
    ``[(machine, [(phase name, graph)])]``."""
    from .sim import simulate
    events: list[dict] = []
    for pid, (m, phases) in enumerate(runs, start=1):
        t0, seen = 0.0, set()
        events.append({"ph": "M", "pid": pid, "tid": _PHASE_TID, "name": "thread_name", "args": {"name": "phases"}})
        for name, g in phases:
            res = simulate(g, m, trace=True)
            for e in trace_events(res, pid, t0):
                if e["ph"] == "M":
                    key = (e.get("tid"), e["name"], json.dumps(e.get("args"), sort_keys=True))
                    if key in seen:
                        continue
                    seen.add(key)
                events.append(e)
            dur = res.makespan_ns / 1e3
            events.append({"ph": "X", "pid": pid, "tid": _PHASE_TID, "name": name, "cat": "phase", "ts": t0, "dur": dur})
            t0 += dur
    write_text(path, dump_trace(events, _metadata([m for m, _ in runs], covers, app, extra)))
