"""Where cellsim keeps what it builds once and reuses: one folder, ``$CELLSIM_CACHE`` or ``~/.cache/cellsim``.

Its own module so that the applications find the folder without importing the instruction counter.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache folder (created on first use)."""
    d = Path(os.environ.get("CELLSIM_CACHE", Path.home() / ".cache" / "cellsim"))
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextlib.contextmanager
def cache_file(path: str | Path):
    """A temporary file beside the cached file ``path`` (same extension), renamed onto it when the block
    succeeds and removed when it fails. Its name is unique: two threads or processes that build the same
    cached thing at once each write their own file and the last rename wins (a shared temporary name let one
    rename the other's file away mid-build: the suite's parallel recount failed so)."""
    from .outputs import staged
    with staged(path, now=True) as tmp:
        yield Path(tmp)


def code_key(*sources) -> str:
    """A cache key from the code that builds a cached thing: the SHA-256 of the source files named (a
    module's ``__file__``, any path) and of the SPE kernels named ``kernel:NAME`` (their ``.cl`` with the
    headers, as a cost profile is keyed), so an edit to any of them builds the thing afresh instead of a
    hand-bumped version number that can be forgotten."""
    import hashlib
    h = hashlib.sha256()
    for src in sources:
        if isinstance(src, str) and src.startswith("kernel:"):
            from .runtime.ocl import kernel_source_hash
            h.update(kernel_source_hash(src[7:]).encode())
        else:
            h.update(Path(src).read_bytes())
    return h.hexdigest()[:16]
