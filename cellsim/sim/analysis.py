"""What a simulated run means: utilisation, bandwidth and the resource that bounds it.

``bound_by`` is decided by the model's own counters, in this order:

1. a link class (``memory_bandwidth``, ``eib``, ``spe_port``) busy at least ``SATURATED`` of the run and at
   least as busy as the workers' compute: the run is bandwidth-bound on that class;
2. otherwise the largest share of worker time: ``compute`` (SPU/core cycles), ``dma_latency`` (waiting on tags
   or a full MFC queue while no link is saturated) or ``parallelism`` (workers idle: too few ready tasks);
3. ``ppe`` instead of ``parallelism`` when the PPE itself is busy at least ``SATURATED`` of the run.
"""
from __future__ import annotations

SATURATED = 0.7
_LINK_CLASS = {"memory": "memory_bandwidth", "eib": "eib", "port": "spe_port", "link": "hypertransport"}
# not bandwidth: the PPU's pipeline, shared by its threads (its busy share is the PPE's, below)


def summarise(res) -> dict:
    """A simulated run's figures: milliseconds, utilisation of workers, PPE and every link, bytes moved,
    bandwidth, and ``bound_by`` (what limits the run, by the rules in this module's docstring)."""
    span = res.makespan_ns or 1.0
    n = len(res.workers)
    compute = sum(w.compute_ns for w in res.workers) / (n * span)
    waiting = sum(w.dma_wait_ns + w.queue_stall_ns for w in res.workers) / (n * span)
    issuing = sum(w.issue_ns for w in res.workers) / (n * span)
    busy = sum(w.busy_ns for w in res.workers) / (n * span)
    idle = max(0.0, 1.0 - busy)
    links: dict[str, float] = {}
    busiest: dict[str, tuple[str, float]] = {}
    for l in res.links:
        u = l.busy / span
        links[l.name] = round(u, 4)
        c = _LINK_CLASS.get(l.kind)
        if c is None:
            continue
        if c not in busiest or u > busiest[c][1]:
            busiest[c] = (l.name, u)
    for lanes in res.lanes:  # a ring's packet-start budget is a resource of its own
        u = lanes.packets * lanes.interval / span
        links[f"{lanes.name}.starts"] = round(u, 4)
        if "eib" not in busiest or u > busiest["eib"][1]:
            busiest["eib"] = (f"{lanes.name}.starts", u)
    ppe = min(1.0, res.ppe_busy_ns / span)   # the busiest PPE thread is at least this busy when one runs

    bound, why = None, ""
    link_cls, (link_name, link_u) = max(busiest.items(), key=lambda kv: kv[1][1]) if busiest else (None, ("", 0))
    if link_cls and link_u >= SATURATED and link_u >= compute:
        bound, why = link_cls, f"{link_name} busy {link_u:.0%} of the run"
    else:
        shares = {"compute": compute, "dma_latency": waiting, "parallelism": idle}
        bound = max(shares, key=shares.get)
        why = f"workers {compute:.0%} computing, {waiting:.0%} waiting on DMA, {idle:.0%} idle"
        if bound == "parallelism" and ppe >= SATURATED:
            bound, why = "ppe", f"PPE busy {ppe:.0%} of the run"
    seconds = span / 1e9
    return {
        "ms_total": span / 1e6,
        "ms_per_frame": span / 1e6,       # the reports' one name for a frame's (here: one run's) time
        "utilisation": {
            "workers_compute": round(compute, 4), "workers_dma_wait": round(waiting, 4),
            "workers_issue": round(issuing, 4), "workers_idle": round(idle, 4),
            "ppe": round(ppe, 4), "links": links,
        },
        "bytes_moved": int(res.bytes_moved),
        "bandwidth_gbps": res.bytes_moved / seconds / 1e9 if seconds else 0.0,
        "dma_commands": res.commands,
        "bound_by": bound,
        "bound_by_reason": why,
        "busiest_link": {c: {"link": nm, "utilisation": round(u, 4)} for c, (nm, u) in busiest.items()},
    }


def time_phases(phases, machine) -> dict:
    """Simulate ``phases`` (``[(name, graph)]``, run one after another) on ``machine``: the milliseconds in
    all and, per phase, its milliseconds, bound, bytes and the utilisations a study aggregates."""
    from .model import simulate
    ph = {}
    total = 0.0
    for name, g in phases:
        s = summarise(simulate(g, machine))
        ph[name] = {"ms": s["ms_total"], "bound_by": s["bound_by"], "reason": s["bound_by_reason"],
                    "bytes_moved": s["bytes_moved"], "compute": s["utilisation"]["workers_compute"],
                    "ppe": s["utilisation"]["ppe"], "utilisation": s["utilisation"],
                    "links": {c: v["utilisation"] for c, v in s["busiest_link"].items()}}
        total += s["ms_total"]
    return {"ms": total, "phases": ph}


def weighted_utilisation(parts) -> dict:
    """One utilisation (the shape :func:`summarise` gives) for runs made of parts, ``[(ms, utilisation)]``
    (a frame's phases, or many frames): each fraction weighted by its part's time, so it reads as the share
    of the whole run's time, as for one graph."""
    parts = [(ms, u) for ms, u in parts if u]
    total = sum(ms for ms, _ in parts) or 1.0
    keys = ("workers_compute", "workers_dma_wait", "workers_issue", "workers_idle", "ppe")
    out = {k: round(sum(ms * u[k] for ms, u in parts) / total, 4) for k in keys}
    links = sorted({n for _, u in parts for n in u["links"]})
    out["links"] = {n: round(sum(ms * u["links"].get(n, 0.0) for ms, u in parts) / total, 4) for n in links}
    return out
