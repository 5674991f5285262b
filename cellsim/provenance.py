"""Where a result came from: recorded in every report, trace and study so that a number can be traced to
the code, the inputs and the machine that produced it.

``identity()`` is the part that decides whether two results may be mixed (a study refuses to resume when it
differs); ``provenance()`` adds the command line, the time and the OpenCL device.
"""
from __future__ import annotations

import datetime
import functools
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from . import __version__

ROOT = Path(__file__).resolve().parents[1]
COMMAND: list[str] | None = None      # the CLI sets this to its argv


@functools.lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The checkout's commit (with ``-dirty`` when the tree differs from it), or None outside a checkout."""
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
        if rev.returncode:
            return None
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def machine_entry(m) -> dict:
    return {"name": m.name, "file": m.path, "file_sha256": getattr(m, "file_sha256", "") or None,
            "description_sha256": m.digest()}


def identity(machines=(), profiles: dict | None = None) -> dict:
    """What must match for results to be comparable: the version, the revision, the machines (their files'
    and descriptions' SHA-256) and the cost profiles' SHA-256 (all of them unless ``profiles``)."""
    from .cost.profile import all_profiles
    from .user import plugins
    out = {"cellsim_version": __version__, "git_revision": git_revision(),
           "machines": [machine_entry(m) for m in machines],
           "cost_profiles": profiles if profiles is not None else all_profiles()}
    if plugins():                    # a user's kernels and graphs: their files' SHA-256
        out["plugins"] = plugins()
    return out


def provenance(machines=(), device=None) -> dict:
    """The identity plus how and when: command line, UTC time, Python, platform and the OpenCL device
    (with PoCL's version) when one was used. Cost profiles: those this process loaded."""
    from .cost.profile import USED
    out = identity(machines, profiles={k: v["profile_sha256"] for k, v in sorted(USED.items())})
    out.update({"command_line": shlex.join(COMMAND if COMMAND is not None else sys.argv),
                "utc_time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "python": platform.python_version(), "platform": platform.platform()})
    from .sim.interpreter import default_engine
    out["sim_engine"] = default_engine()      # compiled or the reference; their results are identical
    if device is None:
        from .runtime import ocl
        device = ocl._DEVICE
    if device is not None:
        out["opencl"] = device.identity
    return out
