"""Boosted cascades of (Joint) Haar-like features: the data model, OpenCV's XML, cellsim's JSON, a reference
evaluator in numpy, and the packed form the SPE kernel (``kernels/haar.cl``) reads from its local store.

A **Haar-like feature** is up to three weighted rectangles inside the detection window; its value is the
weighted sum of their pixel sums, divided by the window's standard deviation times its inner area (the
variance normalisation OpenCV uses: the inner rectangle (1, 1, W-2, H-2)). A **joint** weak classifier
(Mita, Kaneko, Hori, ICCV 2005) binarises F such features, each by its own threshold (bit f is 1 when
feature f's value is at least its threshold), and looks the F-bit code up in a table of 2^F real outputs.
OpenCV's stump is the case F = 1: table = (left leaf, right leaf). A **stage** sums its weak classifiers'
outputs and rejects the window when the sum is below the stage threshold; a window is detected when no
stage rejects it.

cellsim's own file format (``*.cascade.json``, written by ``cellsim train``)::

    {"format": "cellsim.cascade/1", "name": ..., "window": [W, H],
     "features": [[[x, y, w, h, weight], ...up to 3], ...],
     "stages": [{"threshold": T, "weak": [{"features": [i, ...], "thresholds": [t, ...],
                                            "table": [2^F floats]}, ...]}, ...],
     "meta": {... how it was trained ...}}
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellsim.errors import CellsimError

FORMAT = "cellsim.cascade/1"
MAX_JOINT = 4           # features per joint weak classifier the kernel supports (tables of 16)
MAGIC = 0x48414152      # "HAAR"


@dataclass
class Weak:
    features: list[int]
    thresholds: list[float]
    table: list[float]


@dataclass
class Stage:
    threshold: float
    weak: list[Weak]


@dataclass
class Cascade:
    name: str
    window: tuple[int, int]
    features: list[list[tuple[int, int, int, int, float]]]
    stages: list[Stage]
    meta: dict = field(default_factory=dict)

    @property
    def n_weak(self) -> int:
        return sum(len(s.weak) for s in self.stages)

    # ------------------------------------------------------------------ files
    def to_json(self) -> dict:
        return {"format": FORMAT, "name": self.name, "window": list(self.window),
                "features": [[list(r) for r in f] for f in self.features],
                "stages": [{"threshold": s.threshold,
                            "weak": [{"features": w.features, "thresholds": w.thresholds, "table": w.table}
                                     for w in s.weak]} for s in self.stages],
                "meta": self.meta}

    def save(self, path: str | Path) -> None:
        from cellsim.report import atomic_write
        atomic_write(path, json.dumps(self.to_json(), indent=None, separators=(",", ":")) + "\n",
                     now=True)      # each trained detector kept at once, whatever happens to the next

    # ------------------------------------------------------------------ the SPE's packed form
    def pack(self) -> np.ndarray:
        """The cascade as int32 words for the kernel (floats as their bits). Layout (word offsets):

        header[16]: magic, n_stages, win_w, win_h, n_features, off_features, off_stages, off_weak,
                    off_tables, inner-area (float), total words, 0...
        features:   6 words each: per rectangle x | y << 8 | w << 16 | h << 24, then its weight
        stages:     4 words each: first weak's word offset, weak count, threshold, 0
        weak:       1 + 2F words each: F | table offset << 4, then F x (feature index, threshold)
        tables:     2^F floats per weak classifier
        """
        W, H = self.window
        if not (3 <= W <= 32 and 3 <= H <= 32):
            raise CellsimError(f"cascade {self.name!r}: window {W}x{H}: the kernel handles windows up to 32x32")
        feats = np.zeros((len(self.features), 6), np.int32)
        for i, f in enumerate(self.features):
            if not 1 <= len(f) <= 3:
                raise CellsimError(f"cascade {self.name!r}: feature {i} has {len(f)} rectangles (1 to 3 allowed)")
            for k, (x, y, w, h, wt) in enumerate(f):
                if x < 0 or y < 0 or w < 0 or h < 0 or x + w > W or y + h > H:
                    raise CellsimError(f"cascade {self.name!r}: feature {i} rectangle {k} ({x},{y},{w},{h}) "
                                       f"is outside the {W}x{H} window")
                feats[i, 2 * k] = int(x) | int(y) << 8 | int(w) << 16 | int(h) << 24
                feats[i, 2 * k + 1] = np.float32(wt).view(np.int32)
        weak_words, tables, stage_rows = [], [], []
        n_tab = 0
        for s in self.stages:
            stage_rows.append([len(weak_words), len(s.weak), int(np.float32(s.threshold).view(np.int32)), 0])
            for w in s.weak:
                F = len(w.features)
                if not 1 <= F <= MAX_JOINT or len(w.thresholds) != F or len(w.table) != 1 << F:
                    raise CellsimError(f"cascade {self.name!r}: a weak classifier with {F} features, "
                                       f"{len(w.thresholds)} thresholds and {len(w.table)} table entries "
                                       f"(1..{MAX_JOINT} features, one threshold each, 2^F entries)")
                weak_words.append(F | n_tab << 4)
                for fi, t in zip(w.features, w.thresholds):
                    if not 0 <= fi < len(self.features):
                        raise CellsimError(f"cascade {self.name!r}: weak classifier uses feature {fi} of "
                                           f"{len(self.features)}")
                    weak_words += [int(fi), int(np.float32(t).view(np.int32))]
                tables += list(np.asarray(w.table, np.float32).view(np.int32))
                n_tab += 1 << F
        off_f = 16
        off_s = off_f + feats.size
        off_w = off_s + 4 * len(stage_rows)
        off_t = off_w + len(weak_words)
        total = off_t + len(tables)
        total4 = -(-total // 4) * 4                       # whole quadwords (DMA sizes)
        head = [MAGIC, len(self.stages), W, H, len(self.features), off_f, off_s, off_w, off_t,
                int(np.float32((W - 2) * (H - 2)).view(np.int32)), total4, 0, 0, 0, 0, 0]
        out = np.zeros(total4, np.int32)
        out[:16] = np.array(head, np.int64).astype(np.uint32).view(np.int32)
        out[off_f:off_s] = feats.ravel()
        if stage_rows:
            out[off_s:off_w] = np.array(stage_rows, np.int64).astype(np.uint32).view(np.int32).ravel()
        out[off_w:off_t] = np.array(weak_words, np.int64).astype(np.uint32).view(np.int32)
        out[off_t:total] = np.array(tables, np.int32)
        return out

    # ------------------------------------------------------------------ reference evaluator
    def stages_passed(self, ii: np.ndarray, sq: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                      with_margins: bool = False):
        """Stages each window passes (== len(stages): detected), windows at (xs, ys) of one image whose
        integral images (int64, one row and column of zeros first) are ``ii`` and ``sq``. float32 arithmetic
        in the kernel's order, so it is the kernel's reference. ``with_margins``: also each detected
        window's summed stage margins (each stage's sum less its threshold; 0 for the other windows)."""
        W, H = self.window
        xs = np.asarray(xs, np.int64)
        ys = np.asarray(ys, np.int64)

        def rsum(img, x, y, w, h):
            return img[ys + y + h, xs + x + w] - img[ys + y, xs + x + w] - img[ys + y + h, xs + x] + img[ys + y, xs + x]
        s = rsum(ii, 1, 1, W - 2, H - 2)
        q = rsum(sq, 1, 1, W - 2, H - 2)
        nf = (W - 2) * (H - 2) * q - s * s
        inv = np.where(nf > 0, np.float32(1) / np.sqrt(np.maximum(nf, 1).astype(np.float32)), np.float32(1))
        alive = np.ones(len(xs), bool)
        passed = np.zeros(len(xs), np.int32)
        cache: dict[int, np.ndarray] = {}

        def fval(i):
            if i not in cache:
                acc = np.zeros(len(xs), np.float32)
                for (x, y, w, h, wt) in self.features[i]:
                    acc = acc + np.float32(wt) * rsum(ii, x, y, w, h).astype(np.float32)
                cache[i] = (acc * inv).astype(np.float32)
            return cache[i]
        marg = np.zeros(len(xs), np.float32)
        for s_i, st in enumerate(self.stages):
            tot = np.zeros(len(xs), np.float32)
            for w in st.weak:
                code = np.zeros(len(xs), np.int64)
                for b, (fi, t) in enumerate(zip(w.features, w.thresholds)):
                    code |= (fval(fi) >= np.float32(t)).astype(np.int64) << b
                tot = (tot + np.asarray(w.table, np.float32)[code]).astype(np.float32)
            ok = alive & (tot >= np.float32(st.threshold))
            marg = (marg + (tot - np.float32(st.threshold))).astype(np.float32)
            passed[ok] = s_i + 1
            alive = ok
        if with_margins:
            return passed, np.where(passed == len(self.stages), marg, np.float32(0))
        return passed


def integrals(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum and squared-sum integral images (int64) of a uint8 image, with a leading zero row and column."""
    a = img.astype(np.int64)
    ii = np.zeros((a.shape[0] + 1, a.shape[1] + 1), np.int64)
    sq = np.zeros_like(ii)
    ii[1:, 1:] = a.cumsum(0).cumsum(1)
    sq[1:, 1:] = (a * a).cumsum(0).cumsum(1)
    return ii, sq


# ---------------------------------------------------------------------- loading
def load_opencv_xml(path: str | Path) -> Cascade:
    """An OpenCV 2.4+/4.x Haar cascade (``opencv_storage/cascade``, stumps, upright features)."""
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except (ET.ParseError, OSError) as e:
        raise CellsimError(f"{p}: not a readable OpenCV cascade XML: {e}") from None
    c = root.find("cascade")
    if c is None:
        raise CellsimError(f"{p}: no <cascade> element (old-format cascades are not supported; "
                           "convert them with opencv_traincascade's tools)")
    if (c.findtext("featureType") or "").strip() != "HAAR":
        raise CellsimError(f"{p}: featureType {c.findtext('featureType')!r}: only HAAR cascades are supported")
    W, H = int(c.findtext("width")), int(c.findtext("height"))
    feats = []
    for k, f in enumerate(c.find("features")):
        if (f.findtext("tilted") or "0").strip() not in ("0", ""):
            raise CellsimError(f"{p}: feature {k} is tilted (45-degree features are not supported)")
        rects = []
        for r in f.find("rects"):
            v = r.text.split()
            rects.append((int(v[0]), int(v[1]), int(v[2]), int(v[3]), float(v[4])))
        feats.append(rects)
    stages = []
    for si, s in enumerate(c.find("stages")):
        weak = []
        for wi, w in enumerate(s.find("weakClassifiers")):
            nodes = w.findtext("internalNodes").split()
            leaves = [float(x) for x in w.findtext("leafValues").split()]
            if len(nodes) != 4 or len(leaves) != 2:
                raise CellsimError(f"{p}: stage {si} weak classifier {wi} is a tree of {len(nodes) // 4} nodes; "
                                   "only stumps are supported")
            weak.append(Weak([int(nodes[2])], [float(nodes[3])], leaves))
        stages.append(Stage(float(s.findtext("stageThreshold")), weak))
    return Cascade(p.stem, (W, H), feats, stages, {"source": str(p)})


def load_cascade(spec: str | Path) -> Cascade:
    """A cascade by file (``.xml`` OpenCV, ``.json`` cellsim), or by name: a trained detector in
    ``apps/gesture/detectors/`` or an OpenCV cascade shipped with opencv-python (``haarcascade_...``)."""
    s = str(spec)
    p = Path(s)
    if p.suffix == ".xml" and p.exists():
        return load_opencv_xml(p)
    if p.suffix == ".json" and p.exists():
        return _from_json(p)
    mine = Path(__file__).parent / "detectors" / f"{s}.cascade.json"
    if mine.exists():
        return _from_json(mine)
    import cv2
    cv = Path(cv2.data.haarcascades) / (s if s.endswith(".xml") else f"{s}.xml")
    if cv.exists():
        return load_opencv_xml(cv)
    known = sorted(q.name.split(".")[0] for q in (Path(__file__).parent / "detectors").glob("*.cascade.json"))
    raise CellsimError(f"no cascade {s!r}: give a .xml or .json file, a trained detector {known}, or an "
                       f"OpenCV cascade such as haarcascade_frontalface_default")


def cascade_from_dict(d: dict) -> Cascade:
    """The cascade ``Cascade.to_json()`` wrote (KeyError or TypeError when a field is missing or wrong)."""
    return Cascade(d["name"], tuple(d["window"]), [[tuple(r) for r in f] for f in d["features"]],
                   [Stage(s["threshold"], [Weak(w["features"], w["thresholds"], w["table"]) for w in s["weak"]])
                    for s in d["stages"]], d.get("meta", {}))


def _from_json(p: Path) -> Cascade:
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise CellsimError(f"{p}: not valid JSON: {e}") from None
    if d.get("format") != FORMAT:
        raise CellsimError(f"{p}: format {d.get('format')!r}, expected {FORMAT!r}")
    try:
        return cascade_from_dict(d)
    except (KeyError, TypeError) as e:
        raise CellsimError(f"{p}: malformed cascade: missing or wrong {e}") from None
