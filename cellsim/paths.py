"""Where cellsim keeps what it builds once and reuses: one folder, ``$CELLSIM_CACHE`` or ``~/.cache/cellsim``.

Its own module so that the applications find the folder without importing the instruction counter.
"""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache folder (created on first use)."""
    d = Path(os.environ.get("CELLSIM_CACHE", Path.home() / ".cache" / "cellsim"))
    d.mkdir(parents=True, exist_ok=True)
    return d
