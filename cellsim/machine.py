"""Machine descriptions: TOML data validated into frozen dataclasses.

A description is data, not code (gem5 style). Each section of the file is one dataclass below;
the loader rejects unknown and missing keys, wrong types, non-positive values and sizes that the
hardware requires to be powers of two, naming the file, the key and the value. Every numeric
figure must have a citation in the file's ``[sources]`` table. ``Machine.effective()`` is the
complete description the models use, defaults included (``cellsim info`` prints it).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from .errors import MachineFileError

MACHINE_DIR = Path(__file__).parent / "machines"


def _rule(*, pow2: bool = False, lo: float | None = None, hi: float | None = None,
          positive: bool = True, doc: str = "") -> dict:
    return {"pow2": pow2, "lo": lo, "hi": hi, "positive": positive, "doc": doc}


def _f(default=dataclasses.MISSING, **rule):
    return field(default=default, metadata=_rule(**rule))


# ---------------------------------------------------------------- Cell BE sections
@dataclass(frozen=True, kw_only=True)
class Clock:
    core_hz: float = _f(doc="processor clock")
    bus_hz: float = _f(0.0, positive=False, doc="EIB clock (Cell only)")


@dataclass(frozen=True, kw_only=True)
class Spe:
    count: int = _f(lo=1, hi=64, doc="number of SPEs")
    local_store_bytes: int = _f(pow2=True, doc="local store size")
    reserved_bytes: int = _f(32768, positive=False, doc="code + stack kept out of the data budget")
    mfc_issue_cycles: int = _f(doc="SPU cycles to issue one MFC command")
    tag_wait_cycles: int = _f(doc="SPU cycles to wait on a tag mask that is already complete")


@dataclass(frozen=True, kw_only=True)
class Mfc:
    queue_depth: int = _f(doc="SPU-side MFC command queue entries")
    tag_groups: int = _f(doc="tag ids 0..tag_groups-1")
    max_transfer_bytes: int = _f(pow2=True, doc="largest single DMA command")
    best_alignment: int = _f(pow2=True, doc="preferred alignment of both ends and of the size")
    list_max_elements: int = _f(doc="largest DMA list")
    list_element_bytes: int = _f(pow2=True, doc="local-store bytes per list element")
    chip_max_in_flight: int = _f(doc="transfers in flight on the whole chip")
    command_bus_cycles: int = _f(positive=False, doc="bus cycles the MFC's DMA controller takes per command")
    list_element_bus_cycles: int = _f(positive=False, doc="bus cycles per further element of a DMA list")


@dataclass(frozen=True, kw_only=True)
class Eib:
    rings: int = _f(doc="data rings (half each direction)")
    ring_bytes_per_bus_cycle: int = _f(pow2=True, doc="ring width")
    ring_start_interval_bus_cycles: int = _f(doc="a ring starts a packet at most this often")
    ring_max_concurrent: int = _f(doc="non-overlapping transfers on one ring at once")
    packet_bytes: int = _f(pow2=True, doc="one ring transfer")
    port_bytes_per_bus_cycle: int = _f(pow2=True, doc="each ring stop's port, per direction")
    ring_stops: tuple = _f(doc="ring stops in ring order")
    command_bus_cycles_per_request: int = _f(doc="bus cycles the address concentrator takes per bus request")
    command_latency_bus_cycles: int = _f(positive=False, doc="command phase: reflection, snoop, combined response")
    data_arbitration_bus_cycles: int = _f(positive=False, doc="data-ring request to grant")
    hop_latency_bus_cycles: int = _f(positive=False, doc="data latency per ring stop passed")


@dataclass(frozen=True, kw_only=True)
class CellMemory:
    bandwidth_bytes_per_s: float = _f(doc="XDR bandwidth, all channels")
    channels: int = _f(lo=1, hi=64, doc="XDR channels")
    latency_cycles: int = _f(doc="bank access start to first data at the MIC, core cycles")
    bytes: int = _f(pow2=True, doc="main memory size")
    banks: int = _f(pow2=True, doc="banks per channel")
    bank_busy_ns: float = _f(positive=False, doc="a bank's busy time per access (row cycle)")
    interleave_bytes: int = _f(pow2=True, doc="consecutive bytes on one channel before the next")
    turnaround_ns: float = _f(positive=False, doc="channel read/write direction change")
    refresh_interval_ns: float = _f(doc="one refresh per channel this often")
    refresh_ns: float = _f(positive=False, doc="a refresh blocks its channel this long")
    queue_depth: int = _f(doc="requests the memory controller holds")


@dataclass(frozen=True, kw_only=True)
class Ppe:
    threads: int = _f(doc="hardware threads")
    mailbox_write_cycles: int = _f(positive=False, doc="PPE cycles to write an SPE's inbound mailbox")
    mailbox_read_cycles: int = _f(positive=False, doc="PPE cycles to read an SPE's outbound mailbox")
    l1d_bytes: int = _f(pow2=True, doc="L1 data cache")
    l2_bytes: int = _f(pow2=True, doc="L2 cache (shared by the threads)")
    line_bytes: int = _f(pow2=True, doc="cache line (the unit of a miss on the EIB)")
    outstanding_loads: int = _f(doc="L1 load misses in flight at once (the load-miss queue)")
    l2_latency_cycles: int = _f(doc="L1 miss served by L2, core cycles")


# ---------------------------------------------------------------- SMP (Opteron) sections
@dataclass(frozen=True, kw_only=True)
class Cores:
    sockets: int = _f(lo=1, hi=64)
    cores_per_socket: int = _f(lo=1, hi=64)
    sp_flops_per_cycle: int = _f()
    load_store_bytes_per_cycle: int = _f(pow2=True)


@dataclass(frozen=True, kw_only=True)
class Cache:
    line_bytes: int = _f(pow2=True)
    l1d_bytes: int = _f(pow2=True, doc="L1 data cache per core")
    l2_bytes: int = _f(pow2=True, doc="L2 cache per core")
    l2_bytes_per_cycle: int = _f(pow2=True, doc="L2 to L1 bandwidth per core")
    outstanding_misses: int = _f(doc="L1 misses in flight per core (miss address buffers)")


@dataclass(frozen=True, kw_only=True)
class SmpMemory:
    bandwidth_bytes_per_s_per_socket: float = _f()
    write_allocate: bool = _f(True)
    interleave_sockets: bool = _f(True)
    latency_ns: float = _f(doc="load miss to data from the local socket's memory, unloaded")
    remote_latency_ns: float = _f(positive=False, doc="added for the other socket's memory (one HyperTransport hop)")


@dataclass(frozen=True, kw_only=True)
class Hypertransport:
    bytes_per_s_per_direction: float = _f(doc="the coherent link between the two sockets, each way")


_SECTIONS = {
    "cell": {"clock": Clock, "spe": Spe, "mfc": Mfc, "eib": Eib, "memory": CellMemory,
             "ppe": Ppe},
    "smp": {"clock": Clock, "cores": Cores, "cache": Cache, "memory": SmpMemory,
            "hypertransport": Hypertransport},
}
_TOP = ("name", "kind", "description", "sources")


@dataclass(frozen=True)
class Machine:
    """One validated machine description; sections are attributes (``m.spe.count``)."""

    name: str
    kind: str
    description: str
    sections: Mapping[str, Any]
    sources: Mapping[str, str]
    path: str
    file_sha256: str = ""     # SHA-256 of the TOML file's bytes (load_machine), for provenance

    def __getattr__(self, item):
        if item.startswith("__"):      # pickle and copy probe dunders before __dict__ is filled
            raise AttributeError(item)
        try:
            return self.__dict__["sections"][item]
        except KeyError:
            raise AttributeError(
                f"machine {self.__dict__.get('name')!r} (kind {self.__dict__.get('kind')!r}) "
                f"has no section {item!r}; it has {sorted(self.__dict__.get('sections', {}))}") from None

    # derived figures, computed once here so every model agrees on them
    @property
    def units(self) -> int:
        """Workers the PPE (or the OS) schedules tasks on: SPEs on a Cell, cores on an SMP."""
        if self.kind == "cell":
            return self.spe.count
        return self.cores.sockets * self.cores.cores_per_socket

    @property
    def ls_data_bytes(self) -> int:
        return self.spe.local_store_bytes - self.spe.reserved_bytes

    def effective(self) -> dict:
        """Every value the models use, flat-keyed sections plus identity and the derived figures."""
        out: dict[str, Any] = {"name": self.name, "kind": self.kind,
                               "description": self.description, "file": self.path}
        for sec, obj in self.sections.items():
            out[sec] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in dataclasses.asdict(obj).items()}
        out["derived"] = self.derived()
        out["sources"] = dict(self.sources)
        # the short keys other tools look for
        if self.kind == "cell":
            out.update(spes=self.spe.count, local_store_bytes=self.spe.local_store_bytes,
                       mfc_queue_depth=self.mfc.queue_depth, tag_groups=self.mfc.tag_groups,
                       clock_hz=self.clock.core_hz)
        else:
            out.update(core_count=self.units, clock_hz=self.clock.core_hz)
        return out

    def derived(self) -> dict:
        if self.kind == "cell":
            bus = self.clock.bus_hz
            return {
                "spe_port_gbps": self.eib.port_bytes_per_bus_cycle * bus / 1e9,
                "ring_segment_gbps": self.eib.ring_bytes_per_bus_cycle * bus / 1e9,
                "ring_start_gbps": self.eib.packet_bytes / self.eib.ring_start_interval_bus_cycles * bus / 1e9,
                "memory_gbps": self.memory.bandwidth_bytes_per_s / 1e9,
                "memory_latency_ns": self.memory.latency_cycles / self.clock.core_hz * 1e9,
                "ls_data_bytes": self.ls_data_bytes,
                "spu_peak_sp_gflops": 8 * self.clock.core_hz / 1e9,
            }
        return {
            "cores": self.units,
            "memory_gbps_per_socket": self.memory.bandwidth_bytes_per_s_per_socket / 1e9,
            "memory_gbps_total": self.memory.bandwidth_bytes_per_s_per_socket * self.cores.sockets / 1e9,
            "core_load_gbps": self.cores.load_store_bytes_per_cycle * self.clock.core_hz / 1e9,
            "peak_sp_gflops": self.cores.sp_flops_per_cycle * self.clock.core_hz * self.units / 1e9,
        }

    def estimates(self) -> dict[str, tuple[float, Any, float]]:
        """``{"section.key": (low, value, high)}`` for every figure whose source is an ESTIMATE: the range
        its citation gives ("ESTIMATE v (range lo-hi): ..."), to sweep. An ESTIMATE without a range is an
        error in the machine file."""
        import re
        out = {}
        for key, src in self.sources.items():
            if not src.startswith("ESTIMATE"):
                continue
            hit = re.search(r"range ([\d.]+)-([\d.]+)", src)
            if hit is None:
                raise MachineFileError(f"{self.path}: source of {key!r} is an ESTIMATE with no '(range lo-hi)'")
            sec, _, name = key.partition(".")
            out[key] = (float(hit.group(1)), getattr(self.sections[sec], name), float(hit.group(2)))
        return out

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Machine":
        """A copy with ``{"section.key": value}`` replaced and validated again (for sweeps)."""
        raw = self.to_raw()
        for dotted, value in overrides.items():
            sec, _, key = dotted.partition(".")
            if sec not in raw or not isinstance(raw[sec], dict) or key not in raw[sec]:
                raise MachineFileError(f"{self.path}: override {dotted!r}: no such key in machine {self.name!r}")
            raw[sec][key] = value
            raw["sources"][dotted] = f"override of ({raw['sources'][dotted]})"
        count = overrides.get("spe.count")
        if (count is not None and "eib.ring_stops" not in overrides and self.kind == "cell"
                and isinstance(count, (int, float)) and not isinstance(count, bool)
                and float(count).is_integer() and 1 <= count <= 64):   # else the validation below says why
            raw["eib"]["ring_stops"] = ring_layout(int(count))
            raw["sources"]["eib.ring_stops"] = "derived: ring_layout() extends the Kistler et al. 2006 order"
        return _build(raw, f"{self.path} + overrides {dict(overrides)}")

    def digest(self) -> str:
        """SHA-256 of the description itself (every section, key and source, canonical JSON): equal for
        equal machines however the file is laid out, and different for every override."""
        return hashlib.sha256(json.dumps(self.to_raw(), sort_keys=True, default=list).encode()).hexdigest()

    def to_raw(self) -> dict:
        raw: dict[str, Any] = {"name": self.name, "kind": self.kind, "description": self.description,
                               "sources": dict(self.sources)}
        for sec, obj in self.sections.items():
            raw[sec] = dataclasses.asdict(obj)
        return raw


# Plausible magnitudes by unit, whatever the key: they catch a typo'd exponent (1e-300 Hz, 1e30 B/s) that
# would otherwise run and write NaN or Infinity into every report. Generous: 10x past any real machine.
_MAGNITUDES = (("_hz", 1e6, 1e11, "a clock (Hz)"), ("bytes_per_s", 1e6, 1e14, "a bandwidth (B/s)"),
               ("bytes_per_s_per_direction", 1e6, 1e14, "a bandwidth (B/s)"), ("_ns", 0.0, 1e9, "a time (ns)"))


def _check_value(where: str, key: str, value, f: dataclasses.Field):
    rule = f.metadata
    want = f.type if isinstance(f.type, str) else f.type.__name__
    if want == "tuple":
        if not isinstance(value, (list, tuple)) or not value:
            raise MachineFileError(f"{where}: key {key!r} = {value!r}: expected a non-empty list")
        return tuple(value)
    if want == "bool":
        if not isinstance(value, bool):
            raise MachineFileError(f"{where}: key {key!r} = {value!r}: expected true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MachineFileError(f"{where}: key {key!r} = {value!r}: expected a number")
    if want == "int":
        if isinstance(value, float) and not value.is_integer():
            raise MachineFileError(f"{where}: key {key!r} = {value!r}: expected an integer")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value):
        raise MachineFileError(f"{where}: key {key!r} = {value!r}: must be a finite number")
    for suffix, lo, hi, what in _MAGNITUDES:
        if key.endswith(suffix) and value != 0 and not (lo <= value <= hi):
            raise MachineFileError(f"{where}: key {key!r} = {value!r}: {what} must be in {lo:g}..{hi:g}")
    if rule["positive"] and value <= 0:
        raise MachineFileError(f"{where}: key {key!r} = {value!r}: must be positive")
    if not rule["positive"] and value < 0:
        raise MachineFileError(f"{where}: key {key!r} = {value!r}: must not be negative")
    if rule["pow2"] and (int(value) != value or int(value) & (int(value) - 1)):
        raise MachineFileError(f"{where}: key {key!r} = {value!r}: must be a power of two")
    if rule["lo"] is not None and not (rule["lo"] <= value <= rule["hi"]):
        raise MachineFileError(
            f"{where}: key {key!r} = {value!r}: must be in {rule['lo']}..{rule['hi']}")
    return value


def _build(raw: dict, where: str) -> Machine:
    for key in ("name", "kind"):
        if key not in raw:
            raise MachineFileError(f"{where}: missing top-level key {key!r}")
    kind = raw["kind"]
    if kind not in _SECTIONS:
        raise MachineFileError(f"{where}: key 'kind' = {kind!r}: expected one of {sorted(_SECTIONS)}")
    schema = _SECTIONS[kind]
    for key in raw:
        if key not in schema and key not in _TOP:
            raise MachineFileError(f"{where}: unknown key {key!r} (a {kind} machine has sections "
                                   f"{sorted(schema)})")
    sources = raw.get("sources", {})
    if not isinstance(sources, dict):
        raise MachineFileError(f"{where}: key 'sources' must be a table of 'section.key' = 'citation'")
    sections = {}
    for sec, cls in schema.items():
        table = raw.get(sec)
        if not isinstance(table, dict):
            raise MachineFileError(f"{where}: missing section [{sec}]")
        known = {f.name: f for f in fields(cls)}
        for key in table:
            if key not in known:
                raise MachineFileError(f"{where}: unknown key '{sec}.{key}' (known: {sorted(known)})")
        values = {}
        for name, f in known.items():
            dotted = f"{sec}.{name}"
            if name not in table:
                if f.default is dataclasses.MISSING:
                    raise MachineFileError(f"{where}: missing key {dotted!r}")
                values[name] = f.default
                sources = {**sources, dotted: f"default (not in the file): {f.metadata['doc']}"}
                continue
            values[name] = _check_value(where, dotted, table[name], f)
            if dotted not in sources:
                raise MachineFileError(f"{where}: key {dotted!r} = {table[name]!r} has no entry in "
                                       f"[sources]: cite REFERENCES.md or a datasheet")
        sections[sec] = cls(**values)
    m = Machine(name=str(raw["name"]), kind=kind, description=str(raw.get("description", "")),
                sections=sections, sources=dict(sources), path=where)
    _check_consistency(m, where)
    bad = {k: v for k, v in m.effective()["derived"].items() if isinstance(v, float) and not math.isfinite(v)}
    if bad:
        raise MachineFileError(f"{where}: the values give non-finite derived figures {bad}")
    return m


def _check_consistency(m: Machine, where: str) -> None:
    if m.kind != "cell":
        return
    if m.clock.bus_hz <= 0:
        raise MachineFileError(f"{where}: key 'clock.bus_hz' = {m.clock.bus_hz!r}: a cell machine needs its EIB clock")
    if m.spe.reserved_bytes >= m.spe.local_store_bytes:
        raise MachineFileError(f"{where}: key 'spe.reserved_bytes' = {m.spe.reserved_bytes}: must be smaller "
                               f"than spe.local_store_bytes = {m.spe.local_store_bytes}")
    stops = m.eib.ring_stops
    spes = [s for s in stops if s.startswith("SPE")]
    if "MIC" not in stops or "PPE" not in stops:
        raise MachineFileError(f"{where}: key 'eib.ring_stops' = {list(stops)}: needs 'PPE' and 'MIC'")
    want = {f"SPE{i}" for i in range(m.spe.count)}
    if set(spes) != want or len(spes) != len(want):
        raise MachineFileError(
            f"{where}: key 'eib.ring_stops' = {list(stops)}: must name each of SPE0..SPE{m.spe.count - 1} "
            f"once (spe.count = {m.spe.count}); with a changed spe.count, give ring_stops too or let "
            f"with_overrides() lay them out")
    if m.memory.refresh_ns >= m.memory.refresh_interval_ns:
        raise MachineFileError(f"{where}: key 'memory.refresh_ns' = {m.memory.refresh_ns}: must be shorter than "
                               f"memory.refresh_interval_ns = {m.memory.refresh_interval_ns}")
    if m.eib.rings % 2:
        raise MachineFileError(f"{where}: key 'eib.rings' = {m.eib.rings}: rings come in pairs (one per direction)")


def ring_layout(spes: int) -> list[str]:
    """Ring-stop order for any SPE count, following the Cell's: PPE, odd SPEs up, IOIFs, even SPEs down, MIC.

    For 8 SPEs this is exactly the published order (Kistler et al. 2006, fig. 3).
    """
    odd = [f"SPE{i}" for i in range(1, spes, 2)]
    even = [f"SPE{i}" for i in range(0, spes, 2)][::-1]
    return ["PPE", *odd, "IOIF1", "IOIF0", *even, "MIC"]


def graph_machine(m: Machine) -> Machine:
    """The Cell description task graphs are built against to time them on ``m``: ``m`` itself, or for an SMP
    the built-in Cell with one task per core (the plans' local-store buffers stand for the PC's caches) and
    no main-memory capacity check (the PC files give no memory size, so none is assumed: 1 TB)."""
    if m.kind == "cell":
        return m
    return load_machine("cell-be").with_overrides({"spe.count": m.units, "memory.bytes": 1 << 40})


def load_machine(name_or_path: str | Path) -> Machine:
    """Load ``cell-be`` / ``opteron280x2`` (built in) or a TOML file path."""
    p = Path(name_or_path)
    if p.is_dir():
        raise MachineFileError(f"{p}: is a directory (a machine description is a .toml file)")
    if not p.suffix:
        builtin = MACHINE_DIR / f"{name_or_path}.toml"
        if not builtin.exists():
            raise MachineFileError(f"no machine {str(name_or_path)!r}: built-in machines are "
                                   f"{builtin_machines()}, or give a .toml file path")
        p = builtin
    if not p.exists():
        raise MachineFileError(f"{p}: machine file not found")
    if not p.is_file():
        raise MachineFileError(f"{p}: not a file (a machine description is a .toml file)")
    try:
        data = p.read_bytes()
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise MachineFileError(f"{p}: not a text TOML file (byte {e.start} is not UTF-8)") from None
    except tomllib.TOMLDecodeError as e:
        raise MachineFileError(f"{p}: not valid TOML: {e}") from None
    except OSError as e:
        raise MachineFileError(f"{p}: cannot be read: {e.strerror}") from None
    m = _build(raw, str(p))
    object.__setattr__(m, "file_sha256", hashlib.sha256(data).hexdigest())
    return m


def builtin_machines() -> list[str]:
    return sorted(q.stem for q in MACHINE_DIR.glob("*.toml"))
