"""The one JSON report shape every command and application writes (``cellsim.report/1``)."""
from __future__ import annotations

import functools
import json
import platform
from pathlib import Path
from typing import Any

from .errors import CellsimError
from .outputs import staged, write_text

SCHEMA = "cellsim.report/1"


def make_report(app: str, *, config: dict, workload: dict, host: dict, simulated: dict,
                quality: dict | None = None, extra: dict | None = None, machines=()) -> dict:
    """The report: ``machines`` are those the run used (recorded with their SHA-256 in ``provenance``)."""
    from .provenance import provenance
    rep: dict[str, Any] = {
        "schema": SCHEMA,
        "app": app,
        "provenance": provenance(machines),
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


SCHEMA_FILE = Path(__file__).with_name("report.schema.json")


@functools.lru_cache(maxsize=1)
def _validator():
    import jsonschema
    schema = json.loads(SCHEMA_FILE.read_text())
    return jsonschema.Draft202012Validator(schema)


def validate_report(rep: dict) -> None:
    """Raise ValueError naming the first place where ``rep`` breaks the published JSON Schema
    (``cellsim/report.schema.json``)."""
    errors = sorted(_validator().iter_errors(rep), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        where = "/".join(str(x) for x in e.absolute_path) or "(top)"
        msg = e.message
        if e.validator == "required":
            msg = "missing key " + msg.split(" is a required property")[0]
        raise ValueError(f"report: at {where}: {msg}")


# Every writer stages its file (cellsim.outputs): the old names stay for the callers that use them.
atomic_path = staged
atomic_write = write_text


def host_times(per_frame_ms) -> dict:
    """A run's host time per frame as every report gives it: the median frame (so the first frame's
    one-time kernel compilation and set-up are not counted), with the mean, the first frame and the count."""
    import numpy as np
    ms = np.asarray(list(per_frame_ms), float)
    if not len(ms):
        return {"ms_per_frame": 0.0, "frames_timed": 0}
    return {"ms_per_frame": float(np.median(ms)), "ms_per_frame_mean": float(ms.mean()),
            "first_frame_ms": float(ms[0]), "frames_timed": int(len(ms)),
            "timing": "median over frames; the first includes PoCL's kernel builds"}


def model_times(per_machine_ms: dict) -> dict:
    """What timing a frame on each machine model cost the host (building its graphs and simulating them),
    the median frame's milliseconds per machine, and which engine simulated (``sim.interpreter``)."""
    import numpy as np
    from .sim.interpreter import default_engine
    return {"model_ms_per_frame": {k: float(np.median(v)) for k, v in per_machine_ms.items() if len(v)},
            "model_engine": default_engine()}


def write_report(path: str | Path, rep: dict) -> None:
    """Validate and write ``rep``; a NaN or infinity anywhere is refused (JSON has none), naming where."""
    validate_report(rep)
    try:
        text = json.dumps(rep, indent=2, default=_jsonable, allow_nan=False)
    except ValueError:
        raise CellsimError(f"{path}: the report holds a non-finite number at {_nonfinite(rep)}; not written "
                           "(a machine value or input out of its range?)") from None
    atomic_write(path, text + "\n")


def _nonfinite(o, where="") -> str:
    import math
    if isinstance(o, float) and not math.isfinite(o):
        return where or "(top)"
    if isinstance(o, dict):
        for k, v in o.items():
            w = _nonfinite(v, f"{where}/{k}")
            if w:
                return w
    if isinstance(o, (list, tuple)):
        for i, v in enumerate(o):
            w = _nonfinite(v, f"{where}/{i}")
            if w:
                return w
    return ""


def _jsonable(o):
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "__dict__"):
        return vars(o)
    return str(o)
