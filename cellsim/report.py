"""The one JSON report shape every command and application writes (``cellsim.report/1``)."""
from __future__ import annotations

import contextlib
import json
import os
import platform
import tempfile
from pathlib import Path
from typing import Any

SCHEMA = "cellsim.report/1"
REQUIRED = ("schema", "app", "config", "workload", "host", "simulated", "quality")
SIMULATED_REQUIRED = ("utilisation", "bytes_moved", "bandwidth_gbps", "bound_by")


def make_report(app: str, *, config: dict, workload: dict, host: dict, simulated: dict,
                quality: dict | None = None, extra: dict | None = None) -> dict:
    rep: dict[str, Any] = {
        "schema": SCHEMA,
        "app": app,
        "config": config,
        "workload": workload,
        "host": {"platform": platform.platform(), "python": platform.python_version(), **host},
        "simulated": simulated,
        "quality": quality or {},
    }
    if extra:
        rep.update(extra)
    validate_report(rep)
    return rep


def validate_report(rep: dict) -> None:
    """Raise ValueError naming the first key that breaks the schema."""
    for k in REQUIRED:
        if k not in rep:
            raise ValueError(f"report: missing key {k!r}")
    if rep["schema"] != SCHEMA:
        raise ValueError(f"report: schema {rep['schema']!r}, expected {SCHEMA!r}")
    host = rep["host"]
    if "device" not in host or not ({"ms_per_frame", "ms_total"} & set(host)):
        raise ValueError("report: host needs 'device' and 'ms_per_frame' or 'ms_total'")
    for name, sim in rep["simulated"].items():
        for k in SIMULATED_REQUIRED:
            if k not in sim:
                raise ValueError(f"report: simulated[{name!r}] missing {k!r}")
        if not ({"ms_per_frame", "ms_total"} & set(sim)):
            raise ValueError(f"report: simulated[{name!r}] needs 'ms_per_frame' or 'ms_total'")


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None):
    """A temporary path beside ``path`` (same extension unless ``suffix``, so writers that go by it
    choose the same format) renamed onto ``path`` when the block succeeds, removed when it fails: a failed
    write never destroys the file already there or leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix or path.suffix or ".tmp")
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: str | Path, text: str) -> None:
    """Write via a temporary file and rename, so a failure never leaves a half-written file behind."""
    with atomic_path(path, ".tmp") as tmp:
        Path(tmp).write_text(text)


def write_report(path: str | Path, rep: dict) -> None:
    validate_report(rep)
    atomic_write(path, json.dumps(rep, indent=2, default=_jsonable) + "\n")


def _jsonable(o):
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "__dict__"):
        return vars(o)
    return str(o)
