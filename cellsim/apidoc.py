"""Writes docs/API.md, the reference of cellsim's public names (``cellsim.__all__``), from their docstrings
and signatures: ``python -m cellsim.apidoc > docs/API.md`` (tests/test_example_stencil.py checks it is current)."""
from __future__ import annotations

import inspect
import sys

HEADER = """# cellsim's Python API

The public names, importable from `cellsim` (`from cellsim import TaskGraph, simulate`). Generated from the
code by `python -m cellsim.apidoc > docs/API.md`; a test fails when this file and the code disagree. The worked
example that uses them end to end, a user's own kernel from source to study, is
[examples/stencil/](../examples/stencil/README.md).
"""


def render() -> str:
    import cellsim
    out = [HEADER]
    for name in sorted(cellsim._API, key=str.lower):
        obj = getattr(cellsim, name)
        try:
            sig = str(inspect.signature(obj))
        except (TypeError, ValueError):
            sig = "(...)"
        kind = "class" if inspect.isclass(obj) else "function"
        out.append(f"## `{name}{sig}`\n\n*{kind}, from `{obj.__module__}`*\n\n{inspect.getdoc(obj) or ''}\n")
        if inspect.isclass(obj):
            for mname, m in inspect.getmembers(obj, inspect.isfunction):
                if mname.startswith("_") or m.__qualname__.split(".")[0] != obj.__name__ or not m.__doc__:
                    continue
                out.append(f"- `{mname}{inspect.signature(m)}`: {inspect.getdoc(m).splitlines()[0]}")
            out.append("")
    return "\n".join(out).rstrip() + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
