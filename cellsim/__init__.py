"""cellsim: a Cell Broadband Engine-style multi-core simulator and dataflow runtime.

Descriptions (``machine``, ``graph``, ``plan``) are apart from execution (``runtime``, on PoCL) and from
timing (``sim``); ``report`` and ``trace`` are the outputs every command shares.
"""
__version__ = "0.1.0"

from ._names import API as _API

__all__ = ["__version__", *_API]


def __getattr__(name):     # the public API (cellsim.api), imported on first use so `import cellsim` stays light
    if name in _API:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'cellsim' has no attribute {name!r}")
