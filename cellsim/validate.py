"""Argument types for the command line: every number's type, range and finiteness, and every path, checked
when the arguments are parsed, before any work. A bad value gets one line naming the flag, the value and the
limit (argparse adds the flag: ``argument --frames: 0: must be an integer in 1..100000``)."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from .errors import InputError


def integer(lo: int | None = None, hi: int | None = None, multiple: int = 1):
    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not an integer") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{v}: must be an integer in {_range(lo, hi)}")
        if v % multiple:
            raise argparse.ArgumentTypeError(f"{v}: must be a multiple of {multiple}")
        return v
    parse.__name__ = "integer"
    return parse


def real(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text}: must be a finite number")
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            if lo_open:
                raise argparse.ArgumentTypeError(f"{v:g}: must be more than {lo:g} and at most {hi:g}")
            raise argparse.ArgumentTypeError(f"{v:g}: must be in {_range(lo, hi)}")
        return v
    parse.__name__ = "number"
    return parse


def _range(lo, hi) -> str:
    def f(v):
        return "" if v is None else f"{v:,}" if isinstance(v, int) else f"{v:g}"
    return f"{f(lo)}..{f(hi)}"


def input_file(text: str) -> str:
    """A file that exists and can be read (content is checked by its reader, before any work)."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a regular file")
    if not os.access(p, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: not readable (permission denied)")
    return text


def detector_dir(text: str) -> str:
    """A folder of trained detectors: it exists and holds every ``NAME.cascade.json`` of gesture's four."""
    from .apps.gesture.data import DETECTORS
    p = Path(text)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: no such directory")
    missing = [f"{n}.cascade.json" for n in DETECTORS if not (p / f"{n}.cascade.json").is_file()]
    if missing:
        raise argparse.ArgumentTypeError(f"{text}: has no {', '.join(missing)} (`cellsim train gesture --out DIR` "
                                         f"writes them)")
    return text


def frame_size(text: str) -> tuple[int, int]:
    """``WxH``, each side 48..4096 pixels (a frame the 24-pixel detectors can scan)."""
    parts = text.lower().split("x")
    try:
        w, h = (int(v, 10) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not WIDTHxHEIGHT, e.g. 320x240") from None
    if not (48 <= w <= 4096 and 48 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"{text}: each side must be in 48..4096 pixels")
    return w, h


def output_file(text: str) -> str:
    """A file cellsim may write: a regular file or none yet, in a folder it can create or write."""
    from .errors import CellsimError
    from .outputs import check_target
    try:
        check_target(text, "file")
    except CellsimError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("file ")) from None
    return text


def output_dir(text: str) -> str:
    """A folder cellsim may create or write into."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text}: {probe} is not a writable directory")
    return text


def thresholds(values) -> None:
    """The tree's level thresholds: three silhouette distances, each in (0, 1), strictly decreasing."""
    if values is None:
        return
    for v in values:
        if not math.isfinite(v) or not 0 < v < 1:
            raise InputError(f"--thresholds {' '.join(f'{x:g}' for x in values)}: each must be in (0, 1) "
                             f"(a silhouette distance)")
    if not all(a > b for a, b in zip(values, values[1:])):
        raise InputError(f"--thresholds {' '.join(f'{x:g}' for x in values)}: must decrease level by level "
                         f"(T1 > T2 > T3)")
