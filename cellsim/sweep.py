"""Design-space sweeps: many simulated runs of one application's task graphs, on one machine or on Dask.

A study is a directory::

    DIR/study.json     what was swept: the application, the base machine, how the workload was recorded,
                       the design's points (each a ``{key: value}`` dict with a stable id)
    DIR/workload.pkl   the recorded workload every point shares (per-frame candidates for mocap), made once
    DIR/results.csv    one row per finished point, appended and flushed as each point finishes

A point changes machine keys (``spe.count``, ``memory.bandwidth_bytes_per_s``, ... or a short alias such as
``spes``) and workload keys (the application's: ``silhouette``, ``poses``, ``resolution`` ... for mocap),
and costs model time only: the workload, the dictionaries and the kernels' cost profiles are shared, and
each point rebuilds just the task graphs its keys change. A point whose machine or plan is impossible (a
local store too small for the plan, an SPE count the machine schema forbids, a dictionary bigger than main
memory) is recorded as ``invalid`` with its error and the sweep goes on.

Results are CSV, not Parquet: a CSV row is complete once its line is flushed, so a sweep that is killed
keeps every finished point and resumes from them (a half-written last line is dropped), while a Parquet
file is unreadable until its footer is written at close.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import importlib
import io
import itertools
import json
import math
import os
import pickle
import re
import sys
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any, Iterable

from .errors import CellsimError, MachineFileError
from .machine import Machine, load_machine
from .provenance import identity, provenance

STUDY_SCHEMA = "cellsim.study/1"
APPS = {"mocap": "cellsim.apps.mocap.study", "gesture": "cellsim.apps.gesture.study",
        "face": "cellsim.apps.face.study",
        "stream": "cellsim.graph_study", "read": "cellsim.graph_study",
        "gather": "cellsim.graph_study", "exchange": "cellsim.graph_study", "sgemm": "cellsim.graph_study"}

# Short names for the machine keys a study changes most; any full ``section.key`` works too.
ALIASES = {
    "cell": {"spes": "spe.count", "local_store": "spe.local_store_bytes", "clock": "clock.core_hz",
             "bus_clock": "clock.bus_hz", "queue_depth": "mfc.queue_depth",
             "memory_bandwidth": "memory.bandwidth_bytes_per_s", "memory_latency": "memory.latency_cycles",
             "memory_bytes": "memory.bytes", "port_bandwidth": "eib.port_bytes_per_bus_cycle",
             "command_latency": "eib.command_latency_bus_cycles", "hop_latency": "eib.hop_latency_bus_cycles",
             "arbitration": "eib.data_arbitration_bus_cycles", "mfc_command": "mfc.command_bus_cycles",
             "list_element": "mfc.list_element_bus_cycles", "banks": "memory.banks",
             "bank_busy": "memory.bank_busy_ns", "interleave": "memory.interleave_bytes",
             "turnaround": "memory.turnaround_ns", "mic_queue": "memory.queue_depth",
             "mailbox_write": "ppe.mailbox_write_cycles", "mailbox_read": "ppe.mailbox_read_cycles"},
    "smp": {"clock": "clock.core_hz", "sockets": "cores.sockets", "cores_per_socket": "cores.cores_per_socket",
            "memory_bandwidth": "memory.bandwidth_bytes_per_s_per_socket"},
}
BOUNDS = ("compute", "dma_latency", "memory_bandwidth", "eib", "spe_port", "ppe", "parallelism")


# ------------------------------------------------------------------------------------------ the design
def parse_value(text: str) -> Any:
    """``16``, ``1.6e9``, ``256KB`` (binary: 262144), ``1.6G`` (decimal: 1.6e9), ``x0.5`` (0.5 times the base
    machine's value), ``640x480`` or a name (kept as text)."""
    t = text.strip()
    if not t:
        raise CellsimError("empty value")
    if re.fullmatch(r"x[0-9.eE+-]+", t):
        try:
            return Relative(float(t[1:]))
        except ValueError:
            raise CellsimError(f"value {text!r}: 'x' must be followed by a number (x0.5 = half the base)") from None
    m = re.fullmatch(r"([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(K|M|G|KB|MB|GB|KiB|MiB|GiB)?", t)
    if not m:
        return t
    num, unit = m.groups()
    if unit is None and re.fullmatch(r"[+-]?\d+", num):
        return int(num)
    scale = {"K": 1e3, "M": 1e6, "G": 1e9, "KB": 1 << 10, "MB": 1 << 20, "GB": 1 << 30,
             "KiB": 1 << 10, "MiB": 1 << 20, "GiB": 1 << 30}.get(unit or "", 1)
    v = float(num) * scale
    return int(v) if unit and v.is_integer() else v


@dataclasses.dataclass(frozen=True)
class Relative:
    """A machine value given as a multiple of the base machine's (``x0.5``)."""
    factor: float

    def __str__(self):
        return f"x{self.factor:g}"


def parse_set(arg: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` or ``KEY=A..B`` (integers A to B) into the key and its values."""
    key, eq, rest = arg.partition("=")
    key = key.strip()
    if not eq or not key or not rest.strip():
        raise CellsimError(f"--set {arg!r}: expected KEY=V1,V2,... (or KEY=A..B for integers A to B)")
    rng = re.fullmatch(r"\s*(\d+)\s*\.\.\s*(\d+)\s*", rest)
    if rng:
        a, b = int(rng.group(1)), int(rng.group(2))
        if b < a:
            raise CellsimError(f"--set {arg!r}: range {a}..{b} is empty")
        return key, range(a, b + 1)     # lazy: a design is sized before it is expanded
    try:
        vals = [parse_value(v) for v in rest.split(",")]
    except CellsimError as e:
        raise CellsimError(f"--set {arg!r}: {e}") from None
    return key, vals


MAX_POINTS = 100_000


def cross_product(sets: list[tuple[str, list]], limit: int = MAX_POINTS) -> list[dict]:
    """Every combination of the swept values, refused by size before any is made (``limit``: the most
    points a design may have; ``--max-points`` raises it)."""
    keys = [k for k, _ in sets]
    if len(set(keys)) != len(keys):
        raise CellsimError(f"--set: a key is given twice: {keys}")
    size = math.prod(len(v) for _, v in sets)
    if size > limit:
        raise CellsimError(f"--set: the design has {size:,} points ({' x '.join(f'{len(v):,} {k}' for k, v in sets)}), "
                           f"more than the limit of {limit:,}; give fewer values or raise --max-points")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in sets))]


def read_design(path: str) -> list[dict]:
    """A listed design: a CSV file (header = keys, one point a row; an empty cell keeps the base value) or
    a JSON list of ``{key: value}``."""
    p = Path(path)
    if not p.exists():
        raise CellsimError(f"--design {path}: file not found")
    text = p.read_text()
    if p.suffix == ".json":
        try:
            pts = json.loads(text)
        except json.JSONDecodeError as e:
            raise CellsimError(f"--design {path}: not valid JSON: {e}") from None
        if not isinstance(pts, list) or not all(isinstance(x, dict) for x in pts):
            raise CellsimError(f"--design {path}: expected a JSON list of {{key: value}} objects")
        return [{k: parse_value(v) if isinstance(v, str) else v for k, v in x.items()} for x in pts]
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2:
        raise CellsimError(f"--design {path}: expected a header of keys and at least one point")
    head = [h.strip() for h in rows[0]]
    out = []
    for n, r in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in r):
            continue
        if len(r) != len(head):
            raise CellsimError(f"--design {path}: line {n} has {len(r)} values for {len(head)} keys {head}")
        try:   # an empty cell leaves that key at the base value for this point
            out.append({k: parse_value(v) for k, v in zip(head, r) if v.strip()})
        except CellsimError as e:
            raise CellsimError(f"--design {path}: line {n}: {e}") from None
    return out


def point_id(params: dict) -> str:
    """A stable id of a point: the same keys and values always give the same id, in any order."""
    canon = json.dumps({k: str(v) if isinstance(v, Relative) else v for k, v in sorted(params.items())},
                       sort_keys=True, default=str)
    return hashlib.sha1(canon.encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------------ one point
def load_app(name: str):
    from .user import GRAPHS
    if name in GRAPHS and name in APPS:
        raise CellsimError(f"register_graph({name!r}): the name is taken by cellsim's own {name!r}; pick another")
    if name in GRAPHS:                      # a user's graph (cellsim.user.register_graph)
        from .graph_study import make_app
        return make_app(name)
    if name not in APPS:
        raise CellsimError(f"sweep: no application {name!r}; sweepable: {sorted([*APPS, *GRAPHS])} "
                           "(your own graphs: cellsim --plugin FILE sweep NAME)")
    return importlib.import_module(APPS[name]).make_app(name)


def resolve_machine_key(m: Machine, key: str) -> str:
    full = ALIASES.get(m.kind, {}).get(key, key)
    sec, _, k = full.partition(".")
    if sec not in m.sections or not k or k not in dataclasses.asdict(m.sections[sec]):
        aliases = ", ".join(sorted(ALIASES.get(m.kind, {})))
        raise MachineFileError(f"machine {m.name!r} ({m.kind}) has no key {key!r} (give section.key as "
                               f"`cellsim info --machine {m.name}` lists them, or an alias: {aliases})")
    return full


def machine_for(base: Machine, overrides: dict) -> Machine:
    """``base`` with the point's machine keys applied (aliases and ``xF`` multiples resolved)."""
    if not overrides:
        return base
    full = {}
    for k, v in overrides.items():
        key = resolve_machine_key(base, k)
        if isinstance(v, Relative):
            sec, _, name = key.partition(".")
            v = getattr(base.sections[sec], name) * v.factor
        full[key] = v
    return base.with_overrides(full)


def split_params(app, params: dict) -> tuple[str | None, dict, dict]:
    """(machine name or None, machine keys, workload keys) of one point."""
    mach = params.get("machine")
    mkeys = {k: v for k, v in params.items() if k != "machine" and k not in app.workload_keys}
    wkeys = {k: v for k, v in params.items() if k in app.workload_keys}
    return mach, mkeys, wkeys


def evaluate_point(app_name: str, workload, machines: dict, base: str, params: dict) -> dict:
    """One point's result row (plain values only). Never raises for a point that cannot exist: such a point
    comes back ``invalid`` with its error; a bug comes back ``failed`` with the exception."""
    app = load_app(app_name)
    t0 = time.perf_counter()
    row: dict[str, Any] = {"point": point_id(params), "status": "ok", "error": ""}
    try:
        mname, mkeys, wkeys = split_params(app, params)
        m = machine_for(machines[mname or base], mkeys)
        frames = app.evaluate(workload, m, {**app.workload_defaults(workload), **wkeys})
        row.update(aggregate(frames, app.phases))
        row["machine"] = m.name
    except CellsimError as e:
        row.update(status="invalid", error=f"{type(e).__name__}: {e}")
    except Exception as e:  # noqa: BLE001 -- a bug in a point must not lose the sweep's other points
        row.update(status="failed", error=f"{type(e).__name__}: {e} | "
                   + " / ".join(traceback.format_exception_only(type(e), e)).strip())
    row["wall_s"] = round(time.perf_counter() - t0, 4)
    return row


def evaluate_points(app_name: str, workload, machines: dict, base: str, points: list[dict]) -> list[dict]:
    """``evaluate_point`` for each of a batch of points (one Dask task)."""
    return [evaluate_point(app_name, workload, machines, base, p) for p in points]


def batch_size(points: int, workers: int) -> int:
    """Points per Dask task: at least 16 tasks per worker (the load stays balanced), at most 64 points."""
    return max(1, min(64, points // (16 * max(1, workers))))


def aggregate(frames: list[dict], phases: Iterable[str]) -> dict:
    """Mean per-frame figures of a point from its frames' phase timings (``analysis.time_phases`` shape:
    ``{"ms", "phases": {name: {"ms", "bound_by", "compute", "ppe", "links", "bytes_moved"}}}``).

    The point's ``bound_by`` is the bound that holds the most of the frame's time (each phase's time
    counted under that phase's own bound); ``bound_phase`` is the slowest phase."""
    n = max(1, len(frames))
    out: dict[str, Any] = {"ms_per_frame": sum(f["ms"] for f in frames) / n}
    by_bound = dict.fromkeys(BOUNDS, 0.0)
    weighted = {"spe_compute": 0.0, "ppe": 0.0, "memory_bandwidth": 0.0, "eib": 0.0, "spe_port": 0.0}
    total_bytes = 0.0
    phase_ms: dict[str, float] = {}
    for name in phases:
        vals = [f["phases"][name] for f in frames if name in f["phases"]]
        ms = sum(v["ms"] for v in vals) / n
        phase_ms[name] = ms
        out[f"ms:{name}"] = ms
        if vals:
            bound = Counter(v["bound_by"] for v in vals).most_common(1)[0][0]
            out[f"bound:{name}"] = bound
            for v in vals:
                by_bound[v["bound_by"]] = by_bound.get(v["bound_by"], 0.0) + v["ms"] / n
                weighted["spe_compute"] += v["compute"] * v["ms"] / n
                weighted["ppe"] += v.get("ppe", 0.0) * v["ms"] / n
                for c in ("memory_bandwidth", "eib", "spe_port"):
                    weighted[c] += v.get("links", {}).get(c, 0.0) * v["ms"] / n
                total_bytes += v["bytes_moved"] / n
        else:
            out[f"bound:{name}"] = ""
    span = out["ms_per_frame"] or 1.0
    out["bound_by"] = max(by_bound, key=by_bound.get)
    out["bound_share"] = by_bound[out["bound_by"]] / span
    out["bound_phase"] = max(phase_ms, key=phase_ms.get) if phase_ms else ""
    for b in BOUNDS:
        out[f"share:{b}"] = by_bound[b] / span
    out["util:spe_compute"] = weighted["spe_compute"] / span
    out["util:ppe"] = weighted["ppe"] / span
    for c in ("memory_bandwidth", "eib", "spe_port"):
        out[f"util:{c}"] = weighted[c] / span
    out["bytes_per_frame"] = total_bytes
    out["gbps"] = total_bytes / (out["ms_per_frame"] * 1e6) if out["ms_per_frame"] else 0.0
    return out


def result_columns(app, keys: list[str]) -> list[str]:
    cols = ["point", "index", *keys, "status", "error", "machine", "ms_per_frame", "bound_by", "bound_share",
            "bound_phase", "util:spe_compute", "util:ppe", "util:memory_bandwidth", "util:eib", "util:spe_port",
            "bytes_per_frame", "gbps"]
    cols += [f"share:{b}" for b in BOUNDS]
    for ph in app.phases:
        cols += [f"ms:{ph}", f"bound:{ph}"]
    return cols + ["wall_s"]


# ------------------------------------------------------------------------------------------ the results file
class Results:
    """``results.csv``: rows appended and flushed one point at a time; reopened, it yields the finished
    points so a sweep resumes without recomputing them."""

    def __init__(self, path: Path, columns: list[str]):
        self.path, self.columns = Path(path), columns
        self.rows: dict[str, dict] = {}
        self._synced = 0.0
        if self.path.exists() and self.path.stat().st_size:
            self._load()
        else:
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(columns)

    def _load(self) -> None:
        raw = self.path.read_bytes()
        if not raw.endswith(b"\n"):       # killed mid-write: drop the partial last line
            cut = raw.rfind(b"\n") + 1
            with open(self.path, "r+b") as f:
                f.truncate(cut)
        head, rows, bad = read_rows(self.path)
        if head != self.columns:
            raise CellsimError(f"{self.path}: its columns {head} are not this study's {self.columns}; "
                               "give a new --out directory")
        for row in rows:
            self.rows[row["point"]] = row
        if bad:
            print(f"cellsim: warning: {self.path}: {len(bad)} corrupt line(s) skipped (line "
                  f"{', '.join(map(str, bad[:10]))}{' ...' if len(bad) > 10 else ''}); every other row is kept "
                  f"and their points are not rerun", file=sys.stderr)

    def done(self) -> set[str]:
        """Points that need no rerun: finished, or invalid (which a rerun would find invalid again)."""
        return {p for p, r in self.rows.items() if r["status"] in ("ok", "invalid")}

    # fsync at most this often: a killed sweep loses nothing (each row is flushed to the OS as it comes),
    # a power cut at most this much, and 10,000 fast points do not wait on 10,000 disk syncs
    SYNC_S = 1.0

    def append(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(c, "")) for c in self.columns])
            f.flush()
            now = time.monotonic()
            if now - self._synced >= self.SYNC_S:
                os.fsync(f.fileno())
                self._synced = now
        self.rows[row["point"]] = {c: _fmt(row.get(c, "")) for c in self.columns}


def _fmt(v) -> str:
    if hasattr(v, "item") and getattr(v, "ndim", None) == 0:     # a numpy scalar: its Python value
        v = v.item()
    if isinstance(v, float):
        return repr(v)
    return str(v)


def read_rows(path: Path) -> tuple[list[str] | None, list[dict], list[int]]:
    """(header, rows, numbers of corrupt lines) of a results CSV, read one line at a time: a corrupt line
    (a stray quote, a wrong number of cells, bytes that are not UTF-8) is reported and skipped and never
    swallows the lines after it, as one CSV record spanning lines would."""
    head, rows, bad = None, [], []
    with open(path, "rb") as f:
        for n, line in enumerate(f, start=1):
            try:
                text = line.decode("utf-8")
                cells = next(csv.reader([text]), [])
            except (UnicodeDecodeError, csv.Error):
                bad.append(n)
                continue
            if not line.endswith(b"\n"):
                continue                   # a partial last line of a sweep still running
            if head is None:
                head = cells
                continue
            if not cells:
                continue
            if len(cells) != len(head):
                bad.append(n)
                continue
            row = dict(zip(head, cells))
            if "point" in row and not re.fullmatch(r"[0-9a-f]{8,64}", row["point"] or ""):
                bad.append(n)
                continue
            rows.append(row)
    return head, rows, bad


def read_results(out: str | Path) -> tuple[dict, list[dict]]:
    """(study.json, rows with numbers parsed) of a study directory; corrupt lines are skipped (and counted
    in the meta's ``corrupt_lines``)."""
    out = Path(out)
    meta = read_meta(out)
    res = out / "results.csv"
    if not res.exists():
        return meta, []
    _, rows, bad = read_rows(res)
    meta["corrupt_lines"] = bad
    return meta, [{k: _parse_cell(v) for k, v in r.items()} for r in rows]


def read_meta(out: Path) -> dict:
    """A study's ``study.json``, or a clear error if the folder is not a study or the file is damaged."""
    meta_path = Path(out) / "study.json"
    if not Path(out).is_dir():
        raise CellsimError(f"{out}: not a directory (a study directory is written by `cellsim sweep --out DIR`)")
    if not meta_path.exists():
        raise CellsimError(f"{out}: not a study directory (no study.json); run `cellsim sweep ... --out {out}`")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CellsimError(f"{meta_path}: damaged ({e}); results.csv is untouched: move it aside and rerun "
                           "the sweep into a new --out") from None
    if not isinstance(meta, dict) or "points" not in meta or "app" not in meta:
        raise CellsimError(f"{meta_path}: not a cellsim study description (no 'app' or 'points')")
    return meta


def _parse_cell(v: str):
    if v == "":
        return v
    try:
        f = float(v)
    except ValueError:
        return v
    return int(f) if re.fullmatch(r"-?\d+", v) else f


# ------------------------------------------------------------------------------------------ the sweep
@dataclasses.dataclass
class Sweep:
    """A design to sweep: ``app`` (an app, a runtime graph or a registered graph), the study directory
    ``out``, its ``points`` (dicts of machine and workload keys), the base ``machine`` and recording options."""
    app: str
    out: Path
    points: list[dict]
    machine: str = "cell-be"
    record: dict = dataclasses.field(default_factory=dict)
    force: bool = False          # resume though the identity (code, machine files, profiles) differs
    forced: str | None = None    # what differed, when forced

    def keys(self) -> list[str]:
        seen: list[str] = []
        for p in self.points:
            for k in p:
                if k not in seen:
                    seen.append(k)
        return seen


def _study_meta(sw: Sweep, app, base: Machine, workload_meta: dict) -> dict:
    return {"schema": STUDY_SCHEMA, "app": sw.app, "machine": base.name, "machine_file": base.path,
            "record": sw.record, "workload": workload_meta, "keys": sw.keys(),
            "workload_keys": {k: v[1] for k, v in app.workload_keys.items()},
            "paper_ms": app.paper_ms, "phases": list(app.phases),
            "points": [{"point": point_id(p), "index": i, **{k: str(v) if isinstance(v, Relative) else v
                                                             for k, v in p.items()}}
                       for i, p in enumerate(sw.points)]}


def prepare(sw: Sweep, progress: bool = True):
    """Check the design, open (or resume) the study directory and record (or reload) the workload.
    Returns (app, machines by name, workload, Results)."""
    from .outputs import staged
    from .report import atomic_write
    app = load_app(sw.app)
    if not sw.points:
        raise CellsimError("sweep: no points (give --set KEY=V1,V2,... or --design FILE)")
    names = {str(p["machine"]) for p in sw.points if "machine" in p} | {sw.machine}
    machines = {n: load_machine(n) for n in sorted(names)}
    base = machines[sw.machine]
    for k in sw.keys():   # a key no machine of the design has is a typo: refuse it before any work
        if k != "machine" and k not in app.workload_keys and not any(_has_key(m, k) for m in machines.values()):
            raise CellsimError(f"sweep {sw.app}: unknown key {k!r}: not a workload key of {sw.app} "
                                   f"({', '.join(app.workload_keys) or 'none'}) and not a machine key of "
                                   f"{base.name!r} (`cellsim info --machine {base.name}` lists them; aliases: "
                                   f"{', '.join(sorted(ALIASES.get(base.kind, {})))})")
    try:
        sw.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CellsimError(f"--out {sw.out}: cannot create the study directory: {e.strerror}") from None
    if not os.access(sw.out, os.W_OK | os.X_OK):
        raise CellsimError(f"--out {sw.out}: not writable")
    meta_path = sw.out / "study.json"
    old = read_meta(sw.out) if meta_path.exists() else None
    ident = identity(machines.values())
    if old and old.get("identity") != ident:
        diff = _identity_diff(old.get("identity"), ident)
        if not sw.force:
            raise CellsimError(f"{sw.out}: its results were made by {diff}; mixing them would compare different "
                               "code or inputs. Give a new --out directory, or --force to resume anyway (recorded)")
        sw.forced = diff
    if old and (old.get("app") != sw.app or old.get("record") != sw.record or old.get("machine") != base.name):
        raise CellsimError(f"{sw.out}: holds a study of {old.get('app')!r} on {old.get('machine')!r} recorded with "
                           f"{old.get('record')}; this sweep is {sw.app!r} on {base.name!r} with {sw.record}. "
                           "Give a new --out directory")
    if old:   # keep earlier points: the directory accumulates a design
        known = {q["point"] for q in old["points"]}
        earlier = [{k: parse_value(v) if isinstance(v, str) and k != "machine" else v
                    for k, v in q.items() if k not in ("point", "index")} for q in old["points"]]
        sw.points = earlier + [p for p in sw.points if point_id(p) not in known]
    wl_path = sw.out / "workload.pkl"
    if wl_path.exists():
        try:
            with open(wl_path, "rb") as f:
                workload = pickle.load(f)
        except Exception as e:      # truncated or foreign: unpickling raises many kinds
            raise CellsimError(f"{wl_path}: the recorded workload cannot be read ({type(e).__name__}: "
                               f"{str(e)[:120]}); delete it to record the workload again (results.csv is kept)") from None
    else:
        workload = app.record(base, sw.record, progress=progress)
        with staged(wl_path, now=True) as tmp, open(tmp, "wb") as f:
            pickle.dump(workload, f, protocol=pickle.HIGHEST_PROTOCOL)
    meta = _study_meta(sw, app, base, app.describe(workload))
    meta["identity"] = ident
    meta["provenance"] = provenance(machines.values())
    meta["resumed_with_force"] = (old or {}).get("resumed_with_force", []) + ([sw.forced] if sw.forced else [])
    atomic_write(meta_path, json.dumps(meta, indent=1, default=str) + "\n", now=True)   # the study's state
    results = Results(sw.out / "results.csv", result_columns(app, sw.keys()))
    return app, machines, workload, results


def _identity_diff(old: dict | None, new: dict) -> str:
    """Which parts of two studies' identities differ, in words."""
    if not old:
        return "a cellsim without provenance (an older version)"
    out = []
    for k in ("cellsim_version", "git_revision"):
        if old.get(k) != new.get(k):
            out.append(f"{k} {old.get(k)} (now {new.get(k)})")
    om = {m["name"]: m for m in old.get("machines", [])}
    for m in new["machines"]:
        if m["name"] in om and om[m["name"]] != m:
            out.append(f"another {m['name']} description (file sha256 {str(om[m['name']].get('file_sha256'))[:12]}, "
                       f"now {str(m.get('file_sha256'))[:12]})")
    op, np_ = old.get("cost_profiles", {}), new.get("cost_profiles", {})
    changed = sorted(k for k in set(op) | set(np_) if op.get(k) != np_.get(k))
    if changed:
        out.append(f"other cost profiles ({', '.join(changed)})")
    return "; ".join(out) or "a different setup"


def _has_key(m: Machine, key: str) -> bool:
    try:
        resolve_machine_key(m, key)
        return True
    except MachineFileError:
        return False


def run_sweep(sw: Sweep, *, workers: int | None = None, scheduler: str | None = None, progress: bool = True,
              pocl_threads: int = 1) -> dict:
    """Run every point of ``sw`` not already in ``DIR/results.csv``: serially when ``workers == 0``, else on
    a Dask cluster (``scheduler`` address, or a LocalCluster of ``workers`` processes). Returns counts."""
    t0 = time.perf_counter()
    remote = connect(scheduler) if scheduler else None    # a bad address fails before any recording
    try:
        return _sweep(sw, t0, remote, workers, progress, pocl_threads)
    finally:
        if remote is not None:
            remote.close()


def _sweep(sw: Sweep, t0: float, remote, workers, progress: bool, pocl_threads: int) -> dict:
    from tqdm import tqdm
    app, machines, workload, results = prepare(sw, progress)
    done = results.done()
    index = {point_id(p): i for i, p in enumerate(sw.points)}
    todo = [p for p in sw.points if point_id(p) not in done]
    bar = tqdm(total=len(sw.points), initial=len(sw.points) - len(todo), desc=f"sweep {sw.app}", unit="point",
               disable=not progress)
    counts = {"points": len(sw.points), "resumed": len(sw.points) - len(todo), "ok": 0, "invalid": 0, "failed": 0}

    def finish(row: dict, params: dict) -> None:
        row.update({k: (str(v) if isinstance(v, Relative) else v) for k, v in params.items()},
                   index=index[row["point"]])
        results.append(row)
        counts[row["status"]] += 1
        bar.update()
        if row["status"] != "ok":
            bar.write(f"  point {row['point']} {params}: {row['status']}: {row['error']}")
    try:
        if workers == 0 and remote is None:
            for p in todo:
                finish(evaluate_point(sw.app, workload, machines, sw.machine, p), p)
        elif todo:
            _run_dask(sw, todo, workload, machines, finish, workers, remote, pocl_threads)
    finally:
        bar.close()
    counts["seconds"] = time.perf_counter() - t0
    return counts


def connect(scheduler: str):
    """A dask.distributed Client of the scheduler at ``scheduler``, or a clear error naming it."""
    from dask.distributed import Client
    try:
        return Client(scheduler, timeout=10)
    except OSError as e:
        raise CellsimError(f"--scheduler {scheduler!r}: cannot connect: {e}") from None


def _run_dask(sw, todo, workload, machines, finish, workers, remote, pocl_threads) -> None:
    import contextlib

    from dask.distributed import Client, LocalCluster, as_completed
    cluster = client = None
    try:
        if remote is not None:
            client = remote
        else:
            n = workers or min(len(todo), os.cpu_count() or 1)
            # one thread per worker process, and PoCL capped to match, so workers do not oversubscribe the cores
            env = {"POCL_MAX_PTHREAD_COUNT": str(pocl_threads), "POCL_CPU_MAX_CU_COUNT": str(pocl_threads),
                   "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   env=env)
            client = Client(cluster)
        if client.dashboard_link:
            print(f"dask dashboard: {client.dashboard_link}", file=sys.stderr)
        from .user import load_plugins, plugins
        if plugins():                       # the user's kernels and graphs, registered on every worker
            client.run(load_plugins, list(plugins()))
        wl = client.scatter(workload, broadcast=True)      # sent to each worker once, not with every point
        ms = client.scatter(machines, broadcast=True)
        # points go in batches, so a 10,000-point sweep of cheap points is not 10,000 scheduler round trips;
        # a sweep of few, long points (an app's) keeps one point a task, spread over every worker
        nworkers = len(client.scheduler_info().get("workers", {})) or 1
        size = batch_size(len(todo), nworkers)
        batches = [todo[i:i + size] for i in range(0, len(todo), size)]
        futs = {client.submit(evaluate_points, sw.app, wl, ms, sw.machine, b, pure=False): b for b in batches}
        for fut in as_completed(futs):
            for row, params in zip(fut.result(), futs[fut]):
                finish(row, params)
    finally:
        # a cluster interrupted while it starts raises from close() (distributed asserts on its status):
        # the interrupt is what the user must see, and the finished points are already on disk
        if cluster is not None:
            with contextlib.suppress(Exception):
                if client is not None:
                    client.close()
            with contextlib.suppress(Exception):
                cluster.close()
