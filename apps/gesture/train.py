"""Training a cascade of Joint Haar-like features with real AdaBoost (Mita, Kaneko, Hori, ICCV 2005).

- **Features**: a pool of upright Haar-like features in the 24 x 24 window (two-rectangle edges, three-
  rectangle lines, centre-surround and diagonal; OpenCV's weight convention: the whole rectangle -1 and
  its inner part +2, +3 or +9), values variance-normalised exactly as the evaluator computes them.
- **Binarisation**: each feature's threshold is chosen, under the current weights, among 15 quantiles of
  its values, to minimise real AdaBoost's bound Z = 2 sum_j sqrt(W+_j W-_j) of that feature alone.
- **Joint features** (the variant): sequential forward selection, as in Mita et al.: the weak classifier
  starts from the single feature with the least Z; the feature (among the 300 best singles) whose bit
  added to the joint code lowers Z most is added, up to F = 3, while Z falls by at least 1%. The weak
  classifier outputs h(j) = 1/2 ln((W+_j + e) / (W-_j + e)) for its code j (real AdaBoost), and the
  weights are multiplied by exp(-y h).
- **Cascade**: weak classifiers are added to a stage until, with the stage threshold set to keep 99.5% of
  the training positives, at most 40% of its negatives pass; each new stage's negatives are windows of the
  training photographs that every stage so far accepts (found by running the cascade so far on the
  runtime's detector), until none are left or the stage limit is reached.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .cascade import Cascade, Stage, Weak, cascade_from_dict, integrals

WIN = 24
N_CAND = 15
TOP = 300
F_MAX = 3
EPS = 1e-4


def feature_pool(win: int = WIN, step: int = 2, min_side: int = 2) -> list:
    feats = []

    def add(rects):
        for (x, y, w, h, _) in rects:
            if x < 0 or y < 0 or x + w > win or y + h > win or w <= 0 or h <= 0:
                return
        feats.append(rects)
    for a in range(min_side, win + 1, 2):
        for b in range(min_side, win + 1, 2):
            for x in range(0, win, step):
                for y in range(0, win, step):
                    add([(x, y, 2 * a, b, -1.0), (x + a, y, a, b, 2.0)])        # edge, left/right
                    add([(x, y, a, 2 * b, -1.0), (x, y + b, a, b, 2.0)])        # edge, top/bottom
                    add([(x, y, 3 * a, b, -1.0), (x + a, y, a, b, 3.0)])        # line, vertical bar
                    add([(x, y, a, 3 * b, -1.0), (x, y + b, a, b, 3.0)])        # line, horizontal bar
                    add([(x, y, 2 * a, 2 * b, -1.0), (x, y, a, b, 2.0), (x + a, y + b, a, b, 2.0)])  # diagonal
                    add([(x, y, 3 * a, 3 * b, -1.0), (x + a, y + b, a, b, 9.0)])  # centre-surround
    return feats


def subsample_pool(feats: list, n: int, seed: int = 0) -> list:
    if len(feats) <= n:
        return feats
    idx = np.sort(np.random.default_rng(seed).choice(len(feats), n, replace=False))
    return [feats[i] for i in idx]


def feature_values(feats: list, windows: np.ndarray, win: int = WIN) -> np.ndarray:
    """[features, samples] float32 values of ``feats`` on 24 x 24 uint8 ``windows``, normalised by each
    window's inner-rectangle standard deviation as ``Cascade.stages_passed`` (and the kernel) does."""
    n = len(windows)
    a = windows.astype(np.int64)
    ii = np.zeros((n, win + 1, win + 1), np.int64)
    sq = np.zeros_like(ii)
    ii[:, 1:, 1:] = a.cumsum(1).cumsum(2)
    sq[:, 1:, 1:] = (a * a).cumsum(1).cumsum(2)
    I = ii.reshape(n, -1)
    Q = sq.reshape(n, -1)
    S = win + 1

    def corners(x, y, w, h):
        return (y + h) * S + x + w, y * S + x + w, (y + h) * S + x, y * S + x
    d, b, c, a0 = corners(1, 1, win - 2, win - 2)
    s = I[:, d] - I[:, b] - I[:, c] + I[:, a0]
    q = Q[:, d] - Q[:, b] - Q[:, c] + Q[:, a0]
    nf = (win - 2) * (win - 2) * q - s * s
    inv = np.where(nf > 0, np.float32(1) / np.sqrt(np.maximum(nf, 1).astype(np.float32)), np.float32(1))
    rects = sorted({r[:4] for f in feats for r in f})
    ridx = {r: k for k, r in enumerate(rects)}
    cs = np.array([corners(*r) for r in rects])                      # [R, 4]
    RS = (I[:, cs[:, 0]] - I[:, cs[:, 1]] - I[:, cs[:, 2]] + I[:, cs[:, 3]]).astype(np.float32)  # [n, R]
    out = np.zeros((len(feats), n), np.float32)
    for i, f in enumerate(feats):
        acc = np.zeros(n, np.float32)
        for r in f:
            acc = acc + np.float32(r[4]) * RS[:, ridx[r[:4]]]
        out[i] = acc * inv
    return out


class Trainer:
    """Real AdaBoost with joint features over fixed positive windows and a changing negative set."""

    def __init__(self, feats, pos: np.ndarray, progress=None):
        self.feats = feats
        self.pos = pos
        self.Xp = feature_values(feats, pos)
        self.progress = progress

    def set_negatives(self, neg: np.ndarray) -> None:
        self.neg = neg
        Xn = feature_values(self.feats, neg)
        X = np.concatenate([self.Xp, Xn], axis=1)
        self.y = np.concatenate([np.ones(self.Xp.shape[1]), -np.ones(Xn.shape[1])])
        qs = np.linspace(0, 1, N_CAND + 2)[1:-1]
        self.cand = np.quantile(X, qs, axis=1).T.astype(np.float32)        # [F, N_CAND]
        self.Q = np.zeros(X.shape, np.uint8)                                # bin: candidates <= value
        for t in range(N_CAND):
            self.Q += (X >= self.cand[:, t:t + 1])
        self.w = np.where(self.y > 0, 0.5 / (self.y > 0).sum(), 0.5 / (self.y < 0).sum())

    def _best_thresholds(self):
        nf, ns = self.Q.shape
        flat = (np.arange(nf, dtype=np.int64)[:, None] * (N_CAND + 1) + self.Q).ravel()
        wp = np.where(self.y > 0, self.w, 0.0)
        wn = np.where(self.y < 0, self.w, 0.0)
        Hp = np.bincount(flat, np.tile(wp, nf), minlength=nf * (N_CAND + 1)).reshape(nf, -1)
        Hn = np.bincount(flat, np.tile(wn, nf), minlength=nf * (N_CAND + 1)).reshape(nf, -1)
        P1 = np.cumsum(Hp[:, ::-1], 1)[:, ::-1][:, 1:]     # weight with bin >= t + 1, t = 0..N_CAND-1
        N1 = np.cumsum(Hn[:, ::-1], 1)[:, ::-1][:, 1:]
        P0, N0 = np.maximum(wp.sum() - P1, 0), np.maximum(wn.sum() - N1, 0)
        Z = 2 * (np.sqrt(P0 * N0) + np.sqrt(P1 * N1))
        t = Z.argmin(1)
        return t, Z[np.arange(nf), t]

    def weak(self) -> tuple[Weak, np.ndarray]:
        t, z = self._best_thresholds()
        order = np.argsort(z)
        bits = lambda f: (self.Q[f] >= t[f] + 1).astype(np.int64)   # noqa: E731
        chosen = [int(order[0])]
        code = bits(chosen[0])
        best_z = z[order[0]]
        cands = order[:TOP]
        wp = np.where(self.y > 0, self.w, 0.0)
        wn = np.where(self.y < 0, self.w, 0.0)
        for j in range(1, F_MAX):
            B = (self.Q[cands] >= (t[cands] + 1)[:, None]).astype(np.int64)      # [TOP, ns]
            codes = code[None, :] + (B << j)
            K = 1 << (j + 1)
            flat = (np.arange(len(cands))[:, None] * K + codes).ravel()
            Wp = np.bincount(flat, np.tile(wp, len(cands)), minlength=len(cands) * K).reshape(-1, K)
            Wn = np.bincount(flat, np.tile(wn, len(cands)), minlength=len(cands) * K).reshape(-1, K)
            Z = 2 * np.sqrt(Wp * Wn).sum(1)
            Z[np.isin(cands, chosen)] = np.inf
            k = int(Z.argmin())
            if Z[k] > best_z * 0.99:
                break
            chosen.append(int(cands[k]))
            code = codes[k]
            best_z = Z[k]
        K = 1 << len(chosen)
        Wp = np.bincount(code, wp, minlength=K)
        Wn = np.bincount(code, wn, minlength=K)
        table = 0.5 * np.log((Wp + EPS) / (Wn + EPS))
        h = table[code]
        self.w = self.w * np.exp(-self.y * h)
        self.w /= self.w.sum()
        weak = Weak([int(f) for f in chosen], [float(self.cand[f, t[f]]) for f in chosen],
                    [float(v) for v in table])
        return weak, h


MAX_WEAK = 40                 # weak classifiers a stage at most
MIN_TPR = 0.995               # the share of the training positives every stage passes


def train_cascade(name: str, pos: np.ndarray, negatives_fn, *, stages: int = 10, pool: int = 4000,
                  max_weak: int = MAX_WEAK, min_tpr: float = MIN_TPR, max_fpr: float = 0.4, n_neg: int = 2000,
                  progress=None, seed: int = 0, checkpoint=None, rng: np.random.Generator | None = None) -> Cascade:
    """``negatives_fn(cascade, n)``: up to ``n`` training-photograph windows the cascade so far accepts.

    ``checkpoint``: a file written after every stage (the cascade so far, and ``rng``'s state, the generator
    ``negatives_fn`` mines with); when it exists and was written for the same training, training goes on
    from its next stage and gives the cascade an uninterrupted run would have given."""
    import hashlib
    import json
    from pathlib import Path
    feats = subsample_pool(feature_pool(), pool, seed)
    tr = Trainer(feats, pos)
    casc = Cascade(name, (WIN, WIN), [], [], {})
    used: dict[int, int] = {}
    stage_log = []
    key = {"name": name, "pool": pool, "max_weak": max_weak, "min_tpr": min_tpr, "max_fpr": max_fpr, "n_neg": n_neg,
           "seed": seed, "positives": hashlib.sha1(np.ascontiguousarray(pos).tobytes()).hexdigest()}
    first = 0
    if checkpoint is not None and Path(checkpoint).is_file():
        try:
            ck = json.loads(Path(checkpoint).read_text())
        except (OSError, ValueError):
            ck = None
        if ck and ck.get("key") == key and ck.get("stage", 0) <= stages:
            c = cascade_from_dict(ck["cascade"])
            casc.features, casc.stages = c.features, c.stages
            used = {int(k): v for k, v in ck["used"].items()}
            stage_log = ck["stage_log"]
            first = ck["stage"]
            if rng is not None:
                rng.bit_generator.state = ck["rng"]
            if progress:
                progress(f"{name}: stage {first + 1}, resumed after {first} stages from {checkpoint}")
    for s in range(first, stages):
        neg = negatives_fn(casc, n_neg)
        if len(neg) < 50:
            break
        tr.set_negatives(neg)
        npos = tr.Xp.shape[1]
        score = np.zeros(len(tr.y))
        weak = []
        for k in range(max_weak):
            w, h = tr.weak()
            weak.append(w)
            score += h
            thr = np.quantile(score[:npos], 1 - min_tpr) - 1e-6
            fpr = float((score[npos:] >= thr).mean())
            if progress:
                progress(f"{name}: stage {s + 1}, weak {k + 1}: {fpr:.1%} of {len(neg)} negatives pass")
            if fpr <= max_fpr and k >= 1:
                break
        remapped = []
        for w in weak:
            idx = []
            for f in w.features:
                if f not in used:
                    used[f] = len(casc.features)
                    casc.features.append(list(feats[f]))
                idx.append(used[f])
            remapped.append(Weak(idx, w.thresholds, w.table))
        casc.stages.append(Stage(float(thr), remapped))
        stage_log.append({"weak": len(weak), "negatives": len(neg), "fpr": fpr,
                          "tpr": float((score[:npos] >= thr).mean())})
        if checkpoint is not None:
            from cellsim.outputs import write_text
            write_text(checkpoint, json.dumps({"key": key, "stage": s + 1, "cascade": casc.to_json(),
                                               "used": {str(k): v for k, v in used.items()}, "stage_log": stage_log,
                                               "rng": rng.bit_generator.state if rng is not None else None}),
                       now=True)
    casc.meta = {"trained_by": "cellsim train gesture", "method": "real AdaBoost, joint Haar-like features "
                 "(sequential forward selection, F <= 3), cascade", "positives": int(len(pos)),
                 "feature_pool": len(feats), "stages": stage_log, "seed": seed}
    return casc


def stage_accept(casc: Cascade, windows: np.ndarray) -> np.ndarray:
    """Which 24 x 24 windows every stage of ``casc`` accepts (the reference evaluator)."""
    if not casc.stages:
        return np.ones(len(windows), bool)
    ii, sq = integrals(np.hstack(list(windows)))     # side by side: one integral, every window's sums exact
    xs = np.arange(len(windows)) * windows.shape[2]
    return casc.stages_passed(ii, sq, xs, np.zeros_like(xs)) == len(casc.stages)


@lru_cache(maxsize=1)
def negative_variants() -> tuple:
    """The images negatives are mined from: each training photograph as it is, mirrored, turned a quarter,
    shrunk to 3/4 and to 1/2 (other scales of the same texture), and darkened and brightened by a gamma of
    1.6 and 0.6 (other exposures); and 6 more (13 in all) that change the texture statistics a
    detector could learn a background by: each colour channel alone (a colour photograph's red, green and
    blue differ), the negative, a blur of 1.5 pixels and a turn of 45 degrees (the largest upright
    rectangle inside it)."""
    import cv2
    from .data import TRAIN_PHOTOS, photo_rgb, photos
    lut = {g: np.clip(255.0 * (np.arange(256) / 255.0) ** g, 0, 255).astype(np.uint8) for g in (1.6, 0.6)}
    out = []
    for name, img in zip(TRAIN_PHOTOS, photos("train")):
        h, w = img.shape
        out += [img, np.ascontiguousarray(img[:, ::-1]), np.ascontiguousarray(np.rot90(img))]
        for f in (3, 2):
            if min(h, w) * f // 4 >= 2 * WIN:
                out.append(cv2.resize(img, (w * f // 4, h * f // 4), interpolation=cv2.INTER_AREA))
        out += [lut[1.6][img], lut[0.6][img]]
        rgb = photo_rgb(name)
        if not (rgb[..., 0] == rgb[..., 1]).all():
            out += [np.ascontiguousarray(rgb[..., c]) for c in range(3)]
        out += [255 - img, cv2.GaussianBlur(img, (0, 0), 1.5)]
        M = cv2.getRotationMatrix2D((w / 2, h / 2), 45, 1.0)
        side = int(min(h, w) / np.sqrt(2)) - 2
        if side >= 2 * WIN:
            r = cv2.warpAffine(img, M, (w, h))
            y0, x0 = (h - side) // 2, (w - side) // 2
            out.append(np.ascontiguousarray(r[y0:y0 + side, x0:x0 + side]))
    return tuple(out)


# The scale step negatives are mined at (the detector runs at config.SCALE_FACTOR). 1.1 offers about twice
# the windows 1.25 did: with it the face detector still had 2,000 negatives at its 13th stage, not 1,218.
MINE_SCALE = 1.1


def mine_negatives(machine, casc: Cascade, n: int, rng: np.random.Generator, device=None,
                   others: np.ndarray | None = None, others_share: float = 0.25,
                   scale_factor: float = MINE_SCALE) -> np.ndarray:
    """Up to ``n`` windows of the training photographs that ``casc`` accepts (random crops when it has no
    stage yet), found by running ``casc`` on the runtime's detector (PoCL) and cut from the same scaled
    images the detector scanned. ``others``: windows of the other classes (a palm detector's fists and V
    signs): those ``casc`` still accepts make up to ``others_share`` of the negatives, so a detector learns
    to reject the other hand shapes as well as the background (a fist seen as a palm is a wrong command).
    ``scale_factor``: the pyramid's step over each photograph; a finer one offers more windows, which the
    last stages run out of."""
    import cv2
    from .data import negatives
    if not casc.stages:
        return negatives(n, "train", int(rng.integers(1 << 30)))
    hard = np.zeros((0, WIN, WIN), np.uint8)
    if others is not None and len(others):
        acc = others[stage_accept(casc, others)]
        hard = acc[rng.permutation(len(acc))[:int(n * others_share)]]
        n -= len(hard)
    from .config import PYRAMID
    from .detect import detect, pyramid_level
    out = []
    variants = negative_variants()
    per = max(8, 4 * n // len(variants))     # at most this many from one variant, so that many contribute
    for k in rng.permutation(len(variants)):
        if len(out) >= 2 * n:                # enough to draw n from; later stages scan every variant
            break
        variant = variants[k]
        det = detect(machine, [casc], variant, scale_factor=scale_factor, min_neighbors=0, device=device,
                     pyramid=PYRAMID)
        hits = det.hits[casc.name]
        if not hits:
            continue
        pick = rng.permutation(len(hits))[:per]
        cache = {}
        for i in pick:
            si, x, y = hits[i]
            if si not in cache:
                sc = det.plan.scales[si]
                cache[si] = pyramid_level(variant, sc.size, PYRAMID)       # the windows the scan saw
            out.append(cache[si][y:y + WIN, x:x + WIN])
    if not out:
        return hard
    out = np.stack(out)
    return np.concatenate([hard, out[rng.permutation(len(out))[:n]]])


DETECTOR_DIR = __import__("pathlib").Path(__file__).parent / "detectors"


# what the shipped detectors (apps/gesture/detectors) were trained with: stages by detector, rendered positives
SHIPPED_STAGES = {"palm": 18, "fist": 18, "vsign": 18, "face": 16}
SHIPPED_POSITIVES = 2500
# weak classifiers a stage at most, by detector: the V sign's late stages stopped at 40 with 73% to 87% of
# their negatives passing (round twelve); with 80 they reach the 40% target through stage 15 (round thirteen)
SHIPPED_MAX_WEAK = {"palm": MAX_WEAK, "fist": MAX_WEAK, "vsign": 80, "face": MAX_WEAK}


def photographs_key(names) -> str:
    """What identifies a set of training photographs (``data.TRAIN_PHOTOS``): the SHA-1 of their names in
    order, so a checkpoint mined from other photographs is not resumed, and a cascade file says which set
    trained it."""
    import hashlib
    return hashlib.sha1("\n".join(names).encode()).hexdigest()[:12]


def train_all(machine, out_dir=None, *, detectors=None, stages: int | None = None, pool: int = 4000,
              hands: int = SHIPPED_POSITIVES,
              n_neg: int = 2000, max_weak: int | None = None, min_tpr: float = MIN_TPR, progress: bool = True,
              seed: int = 0, device=None, varied: bool = True, cross: bool = True,
              mine_scale: float = MINE_SCALE) -> dict:
    """Train the detectors (three hand shapes and the face) and write ``NAME.cascade.json`` files.
    ``stages``: at most this many stages each (None: the shipped detectors' ``SHIPPED_STAGES``); ``hands``:
    rendered positives a shape (the shipped detectors': ``SHIPPED_POSITIVES``).
    ``varied``: the hands with the positive variety of ``data._render_hand`` (bodies, forearm, lighting,
    clutter); otherwise the plain renders the first detectors were trained on. ``cross``: each hand detector
    also mines the other two shapes' renders as negatives (``mine_negatives``). ``mine_scale``: the scale step
    negatives are mined at. ``max_weak``: at most this many weak classifiers a stage (None: the shipped
    detectors' ``SHIPPED_MAX_WEAK``); ``min_tpr``: the share of the training positives each stage must pass
    (its threshold is set there).

    Each file's meta records its stages' limits (``max_weak``, ``min_hit_rate``) and the training
    photographs (``training_photographs``: how many; ``training_photographs_sha1``: ``photographs_key``).

    Resumable: ``.train-gesture.json`` in the output folder names the training (its photographs too) and
    the detectors it has finished, and ``.NAME.checkpoint.json`` holds the one in progress after each stage.
    A run interrupted (Ctrl-C, a killed job) and started again with the same arguments and photographs skips
    the finished detectors and goes on from the last finished stage, giving the files an uninterrupted run
    gives; both are removed at the end."""
    import json
    from pathlib import Path

    from tqdm import tqdm

    from cellsim.outputs import write_text

    from .data import DETECTORS, TRAIN_PHOTOS, positives
    out = Path(out_dir) if out_dir else DETECTOR_DIR
    out.mkdir(parents=True, exist_ok=True)
    names = list(detectors or DETECTORS)
    per = {n: stages if stages is not None else SHIPPED_STAGES[n] for n in names}
    weak = {n: max_weak if max_weak is not None else SHIPPED_MAX_WEAK[n] for n in names}
    photos_key = photographs_key(TRAIN_PHOTOS)
    run_key = {"detectors": names, "stages": stages, "pool": pool, "hands": hands, "n_neg": n_neg,
               "max_weak": weak, "min_tpr": min_tpr, "seed": seed, "machine": machine.name, "varied": varied,
               "cross": cross, "mine_scale": mine_scale, "photographs": photos_key}
    run_file = out / ".train-gesture.json"
    done_names: list = []
    try:
        prev = json.loads(run_file.read_text())
        if prev.get("key") == run_key:
            done_names = [n for n in prev.get("done", []) if (out / f"{n}.cascade.json").is_file()]
        else:       # another training's checkpoints (other positives, negatives or options) are not resumed
            for n in names:
                (out / f".{n}.checkpoint.json").unlink(missing_ok=True)
    except (OSError, ValueError):
        pass
    write_text(run_file, json.dumps({"key": run_key, "done": done_names}), now=True)
    bar = tqdm(total=sum(per.values()), desc="train gesture", unit="stage", disable=not progress)
    written = {}
    for name in names:
        path = out / f"{name}.cascade.json"
        if name in done_names:
            bar.update(per[name])
            written[name] = str(path)
            continue
        rng = np.random.default_rng(seed)
        pos = positives(name, hands, "train", seed=seed + 2, varied=varied)
        # a hand detector's hard negatives: the other two shapes, rendered as its positives are (other seeds)
        others = None
        if cross and name in ("palm", "fist", "vsign"):
            others = np.concatenate([positives(o, hands // 2, "train", seed=seed + 3, varied=varied)
                                     for o in ("palm", "fist", "vsign") if o != name])
        done = [0]

        def note(msg, _bar=bar, _done=done):
            _bar.set_postfix_str(msg[-60:])
            k = int(msg.split("stage ")[1].split(",")[0])
            if k > _done[0] + 1:
                _bar.update(k - 1 - _done[0])
                _done[0] = k - 1
        ck = out / f".{name}.checkpoint.json"
        casc = train_cascade(name, pos, lambda c, n, _rng=rng, _o=others: mine_negatives(machine, c, n, _rng, device,
                                                                                        others=_o,
                                                                                        scale_factor=mine_scale),
                             stages=per[name], pool=pool, n_neg=n_neg, max_weak=weak[name],
                             min_tpr=min_tpr, progress=note, seed=seed, checkpoint=ck, rng=rng)
        bar.update(per[name] - done[0])
        casc.meta["max_weak"], casc.meta["min_hit_rate"] = weak[name], min_tpr
        casc.meta["training_photographs"] = len(TRAIN_PHOTOS)
        casc.meta["training_photographs_sha1"] = photos_key
        casc.save(path)
        done_names.append(name)
        write_text(run_file, json.dumps({"key": run_key, "done": done_names}), now=True)
        ck.unlink(missing_ok=True)
        written[name] = str(path)
    bar.close()
    run_file.unlink(missing_ok=True)
    return written
