"""Training and test windows for the detectors, all real or rendered from real models.

- Backgrounds and negatives: every photograph the installed wheels ship (scikit-image's data, scikit-learn's
  sample images, matplotlib's sample data), split once into a training set and a held-out test set
  (``astronaut``, ``camera`` and matplotlib's ``grace_hopper`` show people, so they are never negatives).
- Faces: scikit-image's ``lfw_subset`` (100 faces of Labeled Faces in the Wild, 25 x 25): the first 80
  train (each mirrored and jittered), the last 20 are held out.
- Hands: MakeHuman's hand posed and rendered (``hand.py``) with a random skin albedo, light, roll and
  finger jitter, over crops of the training photographs; the held-out hands are rendered with another
  seed over the held-out photographs.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

WIN = 24
# A name is scikit-image's ``data.NAME``, or ``sklearn:FILE`` (``sklearn.datasets.load_sample_image``), or
# ``mpl:FILE`` (matplotlib's sample data).
TRAIN_PHOTOS = ("coffee", "chelsea", "rocket", "coins", "moon", "page", "text", "brick", "grass", "gravel",
                "immunohistochemistry", "hubble_deep_field", "clock", "cell", "horse", "logo", "microaneurysms",
                "shepp_logan_phantom", "sklearn:china.jpg", "mpl:Minduka_Present_Blue_Pack.png", "mpl:logo2.png")
TEST_PHOTOS = ("retina", "colorwheel", "stereo_motorcycle", "sklearn:flower.jpg")
DETECTORS = ("palm", "fist", "vsign", "face")


def _load(name: str) -> np.ndarray:
    """A photograph as shipped (uint8 or float, grey, RGB or RGBA), by the names above."""
    if name.startswith("sklearn:"):
        from sklearn.datasets import load_sample_image
        img = load_sample_image(name.split(":", 1)[1])
    elif name.startswith("mpl:"):
        import imageio.v3 as iio
        from matplotlib import cbook
        img = iio.imread(cbook.get_sample_data(name.split(":", 1)[1], asfileobj=False))
    else:
        from skimage import data
        img = getattr(data, name)()
    img = np.asarray(img[0] if isinstance(img, tuple) else img)
    if img.dtype != np.uint8:
        img = (255 * (img.astype(np.float64) / max(1e-9, float(img.max())))).astype(np.uint8)
    return img


@lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """A photograph as a grey uint8 image."""
    img = _load(name)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return img


@lru_cache(maxsize=None)
def photo_rgb(name: str) -> np.ndarray:
    """A photograph as an RGB uint8 image (grey ones repeated in three channels)."""
    img = _load(name)[..., :3]
    return np.ascontiguousarray(img) if img.ndim == 3 else np.repeat(img[..., None], 3, 2)


def photos(split: str) -> list[np.ndarray]:
    return [photo(n) for n in (TRAIN_PHOTOS if split == "train" else TEST_PHOTOS)]


def random_crop(rng, imgs, size: int) -> np.ndarray:
    img = imgs[rng.integers(len(imgs))]
    s = int(rng.integers(size, max(size + 1, min(img.shape) // 2)))
    y = int(rng.integers(0, img.shape[0] - s + 1))
    x = int(rng.integers(0, img.shape[1] - s + 1))
    return cv2.resize(img[y:y + s, x:x + s], (size, size), interpolation=cv2.INTER_AREA)


def negatives(n: int, split: str = "train", seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    imgs = photos(split)
    return np.stack([random_crop(rng, imgs, WIN) for _ in range(n)])


# Positives are jittered as far as the scan grid misses a window: half a scale step (1.18: +-9%), the
# 2-pixel step below factor 2 (+-2 pixels of 24) and a hand held at a slant (+-10 degrees).
JITTER = {"rot": 10.0, "shift": 2.0, "scale": (0.91, 1.09)}


def _jitter(rng, img: np.ndarray, size: int = WIN, rot: float = JITTER["rot"], shift: float = JITTER["shift"],
            scale=JITTER["scale"]):
    h, w = img.shape
    M = cv2.getRotationMatrix2D((w / 2 + rng.uniform(-shift, shift), h / 2 + rng.uniform(-shift, shift)),
                                rng.uniform(-rot, rot), rng.uniform(*scale))
    out = cv2.warpAffine(img, M, (w, h), borderMode=cv2.BORDER_REFLECT)
    out = cv2.resize(out, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    out = out * rng.uniform(0.7, 1.3) + rng.uniform(-25, 25)
    return np.clip(out, 0, 255).astype(np.uint8)


def faces(split: str, per_face: int = 10, seed: int = 1) -> np.ndarray:
    from skimage import data
    lfw = data.lfw_subset()[:100]
    sel = lfw[:80] if split == "train" else lfw[80:]
    rng = np.random.default_rng(seed if split == "train" else seed + 1000)
    out = []
    for f in sel:
        img = (255 * f).astype(np.uint8) if f.dtype != np.uint8 else f
        for k in range(per_face):
            out.append(_jitter(rng, img[:, ::-1] if k % 2 else img))
    return np.stack(out)


def hands(shape: str, n: int, split: str = "train", seed: int = 2, size: int = WIN) -> np.ndarray:
    from .hand import load_hand, pose, render
    h = load_hand()
    rng = np.random.default_rng(seed + 7919 * ("palm", "fist", "vsign").index(shape) + (0 if split == "train" else 10**6))
    bgs = photos(split)
    out = []
    R = 2 * size
    for _ in range(n):
        P = pose(h, shape, rng, jitter=6.0)
        light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
        bg = random_crop(rng, bgs, R)
        img, _ = render(h, P, R, albedo=float(rng.uniform(90, 235)), light=light,
                        ambient=float(rng.uniform(0.15, 0.5)), roll_deg=float(rng.uniform(-5, 5)), background=bg)
        img = _jitter(rng, img, size)
        noise = rng.normal(0, 3, img.shape)
        out.append(np.clip(img + noise, 0, 255).astype(np.uint8))
    return np.stack(out)


def hand_over(patch: np.ndarray, shape: str, rng: np.random.Generator) -> np.ndarray:
    """A held-out-style render of ``shape`` painted straight onto a grey ``patch`` (a square of a frame),
    the hand filling it as a training window's hand fills 24 x 24."""
    from .hand import load_hand, pose, render
    h = load_hand()
    s = patch.shape[0]
    R = max(2 * s, 48)
    bg = cv2.resize(patch, (R, R), interpolation=cv2.INTER_CUBIC)
    P = pose(h, shape, rng, jitter=6.0)
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    img, _ = render(h, P, R, albedo=float(rng.uniform(90, 235)), light=light, ambient=float(rng.uniform(0.15, 0.5)),
                    roll_deg=float(rng.uniform(-5, 5)), background=bg)
    return cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA)


def positives(detector: str, n: int, split: str = "train", seed: int = 2) -> np.ndarray:
    if detector == "face":
        return faces(split, per_face=max(1, n // (80 if split == "train" else 20)))
    return hands(detector, n, split, seed)
