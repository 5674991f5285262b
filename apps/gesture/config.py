"""The gesture app's detection settings, shared by the app, its evaluation and the benchmarks."""
from __future__ import annotations

from dataclasses import dataclass

HANDS = ("palm", "fist", "vsign")
SCALES = 12
SCALE_FACTOR = 1.18            # 12 scales: windows of 24 to 24 x 1.18^11 = 147 pixels
PYRAMID = "area"               # the scales by area averaging on the SPEs, as training windows are made (detect.area_resize)
MIN_NEIGHBORS = 3
VALIDATION_SEED = 101           # the frames operating points are chosen on (the evaluation's are seed 11)
FRAME_FP_BUDGET = 0.1          # false positives per frame, all detectors together, at the chosen points
ARBITRATION_IOU = 0.3          # a hand box overlapping another hand detector's better-supported box is dropped


@dataclass(frozen=True)
class Point:
    """A detector's operating point: what scores a group of detected windows, and the score a group must
    exceed to be a box. ``by="count"``: the windows in the group, ``at`` OpenCV's minNeighbors (its
    ``groupRectangles``, exactly); ``by="margin"``: the windows' summed stage margins (each window's sum,
    over every stage, of the stage's sum less its threshold: how far inside the cascade it is), ``at`` the
    least summed margin kept (``detect.group``)."""
    by: str = "count"
    at: float = MIN_NEIGHBORS

    def __post_init__(self):
        if self.by not in ("count", "margin"):
            raise ValueError(f"operating point scored by {self.by!r}: 'count' or 'margin'")

    def to_json(self):
        return int(self.at) if self.by == "count" else {"by": self.by, "at": float(self.at)}

    def __str__(self):
        return f"minNeighbors {int(self.at)}" if self.by == "count" else f"summed margins > {self.at:.3g}"


def as_point(v) -> Point:
    """A ``Point`` from a ``Point``, an int (minNeighbors) or its JSON (``Point.to_json``)."""
    if isinstance(v, Point):
        return v
    if isinstance(v, dict):
        return Point(v.get("by", "count"), float(v["at"]))
    return Point("count", int(v))


def _size_key(size) -> str:
    return f"{int(size[0])}x{int(size[1])}"


def point_for(v, size=None) -> Point:
    """One detector's point from what its file holds: a point, or points by frame size ({"320x240": point,
    ...}: a frame of W x H pixels has W x H / 4 windows at the first scale, and its false positives a frame
    grow with them, so a point is chosen for each size). A size not chosen for takes the nearest in
    pixels; no size, the smallest."""
    if isinstance(v, dict) and "at" not in v:
        if not v:
            return Point("count", MIN_NEIGHBORS)
        px = {k: int(k.split("x")[0]) * int(k.split("x")[1]) for k in v}
        if size is not None and _size_key(size) in v:
            return as_point(v[_size_key(size)])
        want = size[0] * size[1] if size is not None else min(px.values())
        return as_point(v[min(px, key=lambda k: abs(px[k] - want))])
    return as_point(v)


def pyramid_of(cascades) -> str:
    """How the scan's scales are made for these detectors: the pyramid their points were chosen over (their
    files' ``meta.pyramid``, written by ``cellsim eval gesture --choose``), else ``PYRAMID``."""
    got = {c.meta.get("pyramid", PYRAMID) for c in cascades}
    if len(got) > 1:
        from cellsim.errors import CellsimError
        raise CellsimError(f"detectors {', '.join(c.name for c in cascades)}: their points were chosen over "
                           f"different pyramids ({', '.join(sorted(got))}); choose them together again "
                           f"(`cellsim eval gesture --choose`)")
    return got.pop() if got else PYRAMID


def operating_points(cascades, size=None) -> dict:
    """Each detector's operating point for frames of ``size`` (W, H): the one chosen for it on validation
    frames (its file's ``meta.operating_point``, or ``meta.min_neighbors`` as files before scoring by
    margins wrote it; both written by ``cellsim eval gesture --choose``), else minNeighbors
    ``MIN_NEIGHBORS``."""
    return {c.name: point_for(c.meta.get("operating_point", c.meta.get("min_neighbors", MIN_NEIGHBORS)), size)
            for c in cascades}
