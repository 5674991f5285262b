"""Training and test windows for the detectors, all real or rendered from real models.

- Backgrounds and negatives: every photograph the installed wheels ship (scikit-image's data, scikit-learn's
  sample images, matplotlib's sample data, and the Machine Vision Toolbox's ``mvtb-images`` and
  ``mvtb-data``), split once into a training set and a held-out test set. Photographs of people
  (``astronaut``, ``camera``, ``grace_hopper``; mvtb's ``lena``, ``monalisa``, ``street``, ``eiffel2-1``,
  ``greenscreen``, ``image3``, the calibration views and the Where's Wally pages) are never negatives, and
  neither are mvtb's drawn test patterns (blobs, sharks, targets, AprilTags). mvtb-data's campus views
  show a few people far off, a few pixels tall, far below the smallest window.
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

from cellsim.errors import CellsimError

WIN = 24
# A name is scikit-image's ``data.NAME``, or ``sklearn:FILE`` (``sklearn.datasets.load_sample_image``), or
# ``mpl:FILE`` (matplotlib's sample data).
# ``mvtb:FILE`` (the mvtb-images package), shrunk to at most MVTB_SIDE pixels on the long side;
# ``mvtb:FILE#K``: frame K of the package's video FILE, shrunk the same way; ``mvtbdata:FILE`` the same from
# the mvtb-data package (the toolbox's newer data package, with scenes mvtb-images lacks).
TRAIN_PHOTOS = ("coffee", "chelsea", "rocket", "coins", "moon", "page", "text", "brick", "grass", "gravel",
                "immunohistochemistry", "hubble_deep_field", "clock", "cell", "horse", "logo", "microaneurysms",
                "shepp_logan_phantom", "sklearn:china.jpg", "mpl:Minduka_Present_Blue_Pack.png", "mpl:logo2.png",
                "mvtb:58060.png", "mvtb:Image18.png", "mvtb:building2-1.png", "mvtb:building2-2.png",
                "mvtb:building2-3.png", "mvtb:butterfly.jpg", "mvtb:castle.png", "mvtb:castle2.png",
                "mvtb:flowers1.png", "mvtb:flowers2.png", "mvtb:flowers3.png", "mvtb:flowers4.png",
                "mvtb:flowers5.png", "mvtb:flowers6.png", "mvtb:flowers7.png", "mvtb:flowers8.png",
                "mvtb:notre-dame.png", "mvtb:parks.png", "mvtb:road.png", "mvtb:rocks2-l.png", "mvtb:rocks2-r.png",
                "mvtb:roof.png", "mvtb:tomato_124.png", "mvtb:tomato_14.png", "mvtb:tomato_35.png",
                "mvtb:yellowtargets.png",
                # mvtb's image sequence (a model house, a cup and toys on a table, nine views) and frames of its
                # traffic video (a street from above), every 39th of its 351: one scene each, so training only
                *(f"mvtb:seq/im.{k:03d}.png" for k in range(1, 10)),
                *(f"mvtb:traffic_sequence.mpg#{k}" for k in range(0, 351, 39)),
                # mvtb-data's scenes that mvtb-images lacks: a lab bench and a robot lab, a floor, 20 views of a
                # university campus (brick and stone buildings, trees; a few people far off, a few pixels tall:
                # not the package's own campus/holdout five) and six aerial photographs of a city
                "mvtbdata:arucoboard.png", "mvtbdata:lab-scene.png", "mvtbdata:tags.png",
                *(f"mvtbdata:campus/P10704{k}.png" for k in (91, 93, 94, 95, 96, 97, 98, 99)),
                *(f"mvtbdata:campus/P10705{k:02d}.png" for k in (0, 1, 3, 4, 5, 6, 7, 9, 10, 12, 14, 15)),
                "mvtbdata:mosaic/aerial-08.png", "mvtbdata:mosaic/aerial-10.png",
                *(f"mvtbdata:mosaic/aerial2-{k:03d}.png" for k in (1, 4, 7, 10)))
# Held out: never a negative or a training background. A stereo pair (walls-l, walls-r) stays on one side.
TEST_PHOTOS = ("retina", "colorwheel", "stereo_motorcycle", "sklearn:flower.jpg",
               "mvtb:church.png", "mvtb:eiffel2-2.png", "mvtb:flowers9.png", "mvtb:penguins.png",
               "mvtb:tomato_54.png", "mvtb:walls-l.png", "mvtb:walls-r.png")
MVTB_SIDE = 640     # the largest frame the detectors are evaluated on
# name prefix -> (module, folder in it, the package to install)
MVTB_PACKAGES = {"mvtb": ("mvtbimages", "", "mvtb-images"), "mvtbdata": ("mvtbdata", "images", "mvtb-data")}
DETECTORS = ("palm", "fist", "vsign", "face")


def _video_frame(path: str, k: int):
    """Frame ``k`` (from 0) of a video file as BGR, or None where the file or the frame is missing."""
    cap = cv2.VideoCapture(path)
    try:
        img = None
        for _ in range(k + 1):
            ok, img = cap.read()
            if not ok:
                return None
        return img
    finally:
        cap.release()


def _load(name: str) -> np.ndarray:
    """A photograph as shipped (uint8 or float, grey, RGB or RGBA), by the names above."""
    prefix = name.split(":", 1)[0]
    if prefix in MVTB_PACKAGES:
        from importlib import resources
        module, folder, package = MVTB_PACKAGES[prefix]
        file, _, frame = name.split(":", 1)[1].partition("#")
        try:
            path = resources.files(module) / folder / file
        except ModuleNotFoundError:
            raise CellsimError(f"photograph {name!r}: the package {package} is not installed (`make install` "
                               "installs it; see README, Dependencies)") from None
        img = _video_frame(str(path), int(frame)) if frame else cv2.imread(str(path))
        if img is None:
            raise CellsimError(f"photograph {name!r}: {path} is missing or not an image"
                               + (f" with a frame {frame}" if frame else ""))
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        f = MVTB_SIDE / max(img.shape[:2])
        if f < 1:
            img = cv2.resize(img, (round(img.shape[1] * f), round(img.shape[0] * f)), interpolation=cv2.INTER_AREA)
    elif name.startswith("sklearn:"):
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


def faces(split: str, per_face: int = 10, seed: int = 1, varied: bool = False) -> np.ndarray:
    """LFW faces, each mirrored and jittered (``_jitter``) ``per_face`` times; ``varied``: the training
    faces also under other light (``_light``); the held-out faces are never varied."""
    from skimage import data
    lfw = data.lfw_subset()[:100]
    sel = lfw[:80] if split == "train" else lfw[80:]
    rng = np.random.default_rng(seed if split == "train" else seed + 1000)
    out = []
    for f in sel:
        img = (255 * f).astype(np.uint8) if f.dtype != np.uint8 else f
        for k in range(per_face):
            w = _jitter(rng, img[:, ::-1] if k % 2 else img)
            out.append(_light(rng, w) if varied and split == "train" else w)
    return np.stack(out)


def _ramp(rng, h: int, w: int) -> np.ndarray:
    """A brightness ramp across an h x w image (a light from the side): 1 at the centre, up to +-35% at
    the edges, in a random direction."""
    g = rng.uniform(-0.35, 0.35, 2)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w) - 0.5
    return 1.0 + 2 * g[0] * xx + 2 * g[1] * yy


def _light(rng, win: np.ndarray) -> np.ndarray:
    """A training face under other light: a brightness ramp across it (a light from the side, up to
    +-35%), a gamma of 0.7..1.4, a blur of up to 0.8 pixels (an upscaled or defocused face) and sensor
    noise of up to 4 grey levels."""
    out = win.astype(np.float32) * _ramp(rng, *win.shape)
    out = 255.0 * (np.clip(out, 0, 255) / 255.0) ** rng.uniform(0.7, 1.4)
    sigma = rng.uniform(0, 0.8)
    if sigma > 0.3:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    out = out + rng.normal(0, rng.uniform(0, 4), out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


# MakeHuman bodies (gender, weight; young, average height and muscle) whose hands are rendered: the
# training hands come from seven, the held-out hands from three others.
TRAIN_BODIES = ((0.0, 0.3), (0.0, 0.7), (1.0, 0.3), (1.0, 0.7), (0.5, 0.5), (0.25, 0.9), (0.75, 0.1))
TEST_BODIES = ((0.1, 0.5), (0.9, 0.55), (0.6, 0.85))


def _render_hand(rng, shape: str, R: int, background: np.ndarray, split: str, varied: bool) -> np.ndarray:
    """One random render of ``shape`` over ``background`` (R x R). Plain: the base mesh's hand alone, a
    light within 31 degrees of the view, albedo 90..235, fingers jittered 6 degrees. Varied (the issue's
    positive variety): a hand of one of the split's MakeHuman bodies with its forearm in view, fingers
    jittered 9 degrees, a light anywhere in the front half (within 55 degrees of the view), albedo 55..240
    (dark to light skin as grey), a brightness ramp across the hand of up to +-35% (a second, off-axis
    light), roll +-8 degrees, and in a third of the renders a patch of another photograph behind the hand
    (clutter)."""
    from .hand import load_hand, pose, render
    if not varied:
        h = load_hand()
        P = pose(h, shape, rng, jitter=6.0)
        light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
        img, _ = render(h, P, R, albedo=float(rng.uniform(90, 235)), light=light,
                        ambient=float(rng.uniform(0.15, 0.5)), roll_deg=float(rng.uniform(-5, 5)),
                        background=background)
        return img
    bodies = TRAIN_BODIES if split == "train" else TEST_BODIES
    h = load_hand(bodies[int(rng.integers(len(bodies)))], forearm=True)
    P = pose(h, shape, rng, jitter=9.0)
    bg = background.copy()
    if rng.uniform() < 1 / 3:
        c = random_crop(rng, photos(split), R // 2)
        y, x = int(rng.integers(0, R - R // 2 + 1)), int(rng.integers(0, R - R // 2 + 1))
        bg[y:y + R // 2, x:x + R // 2] = c
    light = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), 1.0])
    img, mask = render(h, P, R, albedo=float(rng.uniform(55, 240)), light=light,
                       ambient=float(rng.uniform(0.1, 0.55)), roll_deg=float(rng.uniform(-8, 8)), background=bg)
    ramp = _ramp(rng, R, R)
    on = mask > 0
    out = img.astype(np.float32)
    out[on] = np.clip(out[on] * ramp[on], 0, 255)
    return out.astype(np.uint8)


def hands(shape: str, n: int, split: str = "train", seed: int = 2, size: int = WIN, varied: bool = False) -> np.ndarray:
    """``n`` windows of ``shape``: renders over crops of the split's photographs (``_render_hand``), each
    jittered as the scan grid misses a window, with sensor noise."""
    rng = np.random.default_rng(seed + 7919 * ("palm", "fist", "vsign").index(shape) + (0 if split == "train" else 10**6))
    bgs = photos(split)
    out = []
    R = 2 * size
    for _ in range(n):
        bg = random_crop(rng, bgs, R)
        img = _jitter(rng, _render_hand(rng, shape, R, bg, split, varied), size)
        noise = rng.normal(0, 3, img.shape)
        out.append(np.clip(img + noise, 0, 255).astype(np.uint8))
    return np.stack(out)


def hand_over(patch: np.ndarray, shape: str, rng: np.random.Generator, varied: bool = False) -> np.ndarray:
    """A held-out render of ``shape`` painted straight onto a grey ``patch`` (a square of a frame), the
    hand filling it as a training window's hand fills 24 x 24 (``varied``: with the held-out bodies and the
    training's variety, ``_render_hand``)."""
    s = patch.shape[0]
    R = max(2 * s, 48)
    bg = cv2.resize(patch, (R, R), interpolation=cv2.INTER_CUBIC)
    img = _render_hand(rng, shape, R, bg, "test", varied)
    return cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA)


def positives(detector: str, n: int, split: str = "train", seed: int = 2, varied: bool = False) -> np.ndarray:
    if detector == "face":
        return faces(split, per_face=max(1, n // (80 if split == "train" else 20)), varied=varied)
    return hands(detector, n, split, seed, varied=varied)
