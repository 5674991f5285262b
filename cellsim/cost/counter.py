"""Counting real instructions of real kernels: Oclgrind plus cellsim's width-recording plugin.

Oclgrind interprets the kernel's LLVM IR; ``counter_plugin.cpp`` records every executed instruction with the
width of its result (lanes x lane bytes) and, for loads and stores, the address space. Counting happens in a
subprocess (Oclgrind reads its settings from the environment when it loads) that runs the kernel's cost
harness (``spe.h``) twice per size, without and with the compute call; the difference is the compute
function's own instruction stream, on one work-item, i.e. what one SPU executes.

Needs (Debian): ``oclgrind liboclgrind-dev opencl-c-headers`` (they bring LLVM 14's headers) and g++;
``make test`` installs them when it runs as root.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path

from ..errors import CellsimError
from ..paths import cache_dir, cache_file

ICD_LIB = Path("/usr/lib/oclgrind/liboclgrind-rt-icd.so")
OCLGRIND_LIB = "liboclgrind-21.10.so"
PLUGIN_SRC = Path(__file__).with_name("counter_plugin.cpp")
LLVM_CONFIG = "llvm-config-14"
INSTALL_HINT = "apt-get install oclgrind liboclgrind-dev opencl-c-headers g++ (make test does this as root)"

_BUILD_LOCK = threading.Lock()

Key = tuple[str, int, int, int]  # opcode, lanes, lane bytes, address space


class CounterUnavailable(CellsimError):
    """Oclgrind or the tools to build the counting plugin are missing."""


def missing() -> list[str]:
    """What the counter needs and this machine lacks (empty when counting works)."""
    out = []
    if not ICD_LIB.exists():
        out.append(f"Oclgrind runtime ({ICD_LIB})")
    if not shutil.which("g++"):
        out.append("g++")
    if not shutil.which(LLVM_CONFIG):
        out.append(f"{LLVM_CONFIG} (LLVM 14 headers)")
    if not Path("/usr/include/oclgrind/Plugin.h").exists():
        out.append("Oclgrind plugin headers (/usr/include/oclgrind)")
    if not Path("/usr/include/CL/cl.h").exists():
        out.append("OpenCL C headers (/usr/include/CL/cl.h)")
    return out


def plugin_path() -> Path:
    """Build the counting plugin once per source version and return its path."""
    lack = missing()
    if lack:
        raise CounterUnavailable(f"instruction counting needs {', '.join(lack)}: {INSTALL_HINT}")
    digest = hashlib.sha256(PLUGIN_SRC.read_bytes()).hexdigest()[:12]
    lib = cache_dir() / f"libcellsim-counter-{digest}.so"
    with _BUILD_LOCK:                  # threads of one process build it once; processes each write their own file
        if not lib.exists():
            flags = subprocess.run([LLVM_CONFIG, "--cxxflags"], capture_output=True, text=True,
                                   check=True).stdout.split()
            with cache_file(lib) as tmp:
                cmd = ["g++", "-O2", "-shared", "-fPIC", "-fno-rtti", *flags, "-std=c++17", "-o", str(tmp),
                       str(PLUGIN_SRC), f"-l:{OCLGRIND_LIB}"]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode:
                    raise CounterUnavailable(f"building the Oclgrind plugin failed ({' '.join(cmd)}):\n"
                                             f"{r.stderr[-2000:]}")
    return lib


def oclgrind_env(*, counts_file: Path | None = None, checks: bool = False) -> dict:
    """Environment for a subprocess that sees Oclgrind as an OpenCL platform."""
    if not ICD_LIB.exists():
        raise CounterUnavailable(f"Oclgrind is not installed ({ICD_LIB} missing): {INSTALL_HINT}")
    vendors = cache_dir() / "icd"
    icd = vendors / "oclgrind.icd"
    if not icd.exists() or icd.read_text() != f"{ICD_LIB}\n":   # never rewritten in place: a concurrent
        with cache_file(icd) as tmp:                            # run's loader would read it half written
            tmp.write_text(f"{ICD_LIB}\n")
    env = dict(os.environ, OCL_ICD_VENDORS=str(vendors), CELLSIM_OPENCL_PLATFORM="Oclgrind")
    if counts_file is not None:
        env.update(OCLGRIND_PLUGINS=str(plugin_path()), CELLSIM_COUNTS=str(counts_file))
    if checks:
        # out-of-bounds checking is always on in Oclgrind; add the API and data-race checks. (Its
        # uninitialised-value tracker, OCLGRIND_UNINITIALIZED, crashes Oclgrind 21.10 on silhouette.cl.)
        env.update(OCLGRIND_CHECK_API="1", OCLGRIND_DATA_RACES="1")
    return env


def run_worker(job: dict, *, counts: bool = False, checks: bool = False, latency: str | None = None,
               tables: dict[str, str] | None = None, timeout: float = 600):
    """Run ``job`` in ``python -m cellsim.cost.worker`` under Oclgrind.

    Returns (the worker's JSON result, the counted histograms in launch order, Oclgrind's log text)."""
    with tempfile.TemporaryDirectory() as td:
        cf = Path(td) / "counts.txt" if counts else None
        env = oclgrind_env(counts_file=cf, checks=checks)
        if latency:
            env["CELLSIM_LATENCY"] = latency
        for name, table in (tables or {}).items():
            env[f"CELLSIM_LATENCY_{name.upper()}"] = table
        r = subprocess.run([sys.executable, "-m", "cellsim.cost.worker"], input=json.dumps(job), env=env,
                           capture_output=True, text=True, timeout=timeout)
        if r.returncode:
            raise CellsimError(f"Oclgrind run of {job.get('kernel') or job.get('builder')!r} failed "
                               f"(exit {r.returncode}): {r.stderr.strip()[-1500:]}")
        lines = r.stdout.strip().splitlines()
        result = json.loads(lines[-1]) if lines else {}
        blocks = parse_counts(cf.read_text()) if cf is not None and cf.exists() else []
        return result, blocks, r.stderr


CRITICAL = ("@critical", 0, 0, 0)  # the dependency-critical path, carried in the histogram as a pseudo-key


def pseudo(kind: str, name: str) -> tuple:
    """The pseudo-key of another processor's figure: ``@critical.k8``, ``@inorder.ppu``, ``@issue.ppu``."""
    return (f"@{kind}.{name}", 0, 0, 0)


def parse_counts(text: str) -> list[tuple[str, Counter]]:
    blocks, cur, name = [], None, None
    for line in text.splitlines():
        if line.startswith("kernel "):
            name, cur = line[7:], Counter()
        elif line.startswith("critical\t"):
            cur[CRITICAL] = float(line.split("\t")[1])
        elif line.startswith("critical."):
            name, v = line[9:].split("\t")
            cur[pseudo("critical", name)] = float(v)
        elif line.startswith("inorder."):
            name, v, issued = line[8:].split("\t")
            cur[pseudo("inorder", name)] = float(v)
            cur[pseudo("issue", name)] = float(issued)
        elif line == "end":
            blocks.append((name, cur))
            cur = None
        elif cur is not None and line:
            op, lanes, nbytes, space, n = line.rsplit("\t", 4)
            cur[(op, int(lanes), int(nbytes), int(space))] += int(n)
    return blocks


def harness_job(spec, sizes) -> dict:
    """The worker job that runs ``spec``'s cost harness at each unit count in ``sizes``."""
    from ..runtime.ocl import USER_KERNELS
    return {"type": "harness", "kernel": spec.kernel, "fn": spec.fn, "params": spec.params.hex(),
            "runs": [list(spec.layout(n)) for n in sizes], "units": list(sizes), "inputs": spec.inputs,
            "user_kernels": {k: str(v) for k, v in USER_KERNELS.items()}}


def count_function(spec, sizes) -> dict[int, Counter]:
    """Instruction histogram of ``spec``'s compute function alone, for each unit count in ``sizes``, with
    its SPU dependency-critical path under the key ``CRITICAL``.

    Two passes: the first learns which opcodes the function executes, the second gives the plugin their
    SPU latencies (``issue.SpuIssue.LATENCY``) so it can follow the dependency chains, the K8's (its
    critical path, ``@critical.k8``) and the PPU's with their units (its in-order issue, ``@inorder.ppu``
    and ``@issue.ppu``)."""
    from .issue import latency_tables, spu_latency_table
    job = harness_job(spec, sizes)
    _, first, _ = run_worker(job, counts=True)
    ops = {k for _, c in first for k in c}
    _, blocks, log = run_worker(job, counts=True, latency=spu_latency_table(ops), tables=latency_tables(ops))
    if len(blocks) != 2 * len(sizes):
        raise CellsimError(f"counting {spec.kernel}.{spec.name}: expected {2 * len(sizes)} counted launches, "
                           f"got {len(blocks)}; Oclgrind said: {log.strip()[-800:]}")
    out = {}
    for i, n in enumerate(sizes):
        base, full = blocks[2 * i][1], blocks[2 * i + 1][1]
        diff = Counter(full)
        diff.subtract(base)
        out[n] = Counter({k: v for k, v in diff.items() if v})
    return out


# pyopencl asks every device for properties Oclgrind does not implement; Oclgrind's API checker reports
# each as CL_INVALID_VALUE. Those queries are the host library probing, not kernel faults.
_BENIGN = ("Function: clGetDeviceInfo", "For argument 'param_name'")


def oclgrind_problems(log: str) -> list[str]:
    """The diagnostics in an Oclgrind log that are real faults (each as one block of text)."""
    blocks = [b.strip() for b in log.replace("\r", "").split("\n\n") if b.strip()]
    return [b for b in blocks if not all(m in b for m in _BENIGN)
            and any(w in b for w in ("Invalid", "race", "ninitiali", "error", "Error"))]
