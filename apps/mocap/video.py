"""The input: a held-out clip rendered through the body model into video frames over a real photograph,
and background subtraction back to a silhouette, so the image stage runs for real.

The scene camera sits 4.5 m from the clip's starting position, with twice the template camera's focal
length (frames at 320 x 240): the observed silhouette is downsampled by two to the template scale. The
person's root moves as captured (CMU units to metres). Parts are painted in clothing colours with a
Lambert-like shade from their depth so the frame is not a flat mask; sensor noise is added.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .body import BodyModel
from .bvh import Motion
from .dictionary import camera_for
from .render import Camera, pack_mesh, render_graph
from .skin import CMU_UNIT_M, Rig

# clothing/skin colours (RGB) per part label
PALETTE = np.array([[0, 0, 0], [224, 172, 140], [40, 70, 150], [40, 70, 150], [40, 70, 150], [224, 172, 140],
                    [224, 172, 140], [224, 172, 140], [224, 172, 140], [60, 60, 70], [60, 60, 70], [60, 60, 70],
                    [60, 60, 70], [30, 30, 30], [30, 30, 30]], np.float32)


@dataclass
class Clip:
    frames: np.ndarray        # [T, H, W, 3] uint8 video
    background: np.ndarray    # [H, W, 3] uint8
    true_vectors: np.ndarray  # [T, 16, 3] pose vectors of the true pose
    source_frames: np.ndarray  # BVH frame numbers
    labels: np.ndarray        # [T, H, W] rendered part labels (ground truth silhouettes)


def background_photo(width: int, height: int) -> np.ndarray:
    """scikit-image's ``coffee`` photograph (a real photo shipped in the wheel), resized."""
    from skimage import data
    img = data.coffee()
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def scene_camera(S: int, width: int, height: int) -> Camera:
    t = camera_for(S)
    return Camera(width, height, focal=2 * t.focal, distance=4.5, look_y=0.0)


def synthesize(machine, body: BodyModel, motion: Motion, *, fps: float = 15.0, frames: int | None = None,
               S: int = 48, width: int = 320, height: int = 240, first: int = 1, seed: int = 0,
               device=None) -> Clip:
    from cellsim.runtime import run_functional
    from .poses import MAIN_JOINTS
    step = max(1, int(round(motion.fps / fps)))
    idx = np.arange(first, len(motion.frames), step)
    if frames is not None:
        idx = idx[:frames]
    rig = Rig(body, motion)
    R, _ = motion.world(idx)
    root = motion.root_translation(idx) * CMU_UNIT_M
    start = motion.root_translation(first) * CMU_UNIT_M
    rel = root - start + body.heads[0]       # the root moves as captured, starting where it rests
    Q, p = rig.bone_transforms(R, root=rel)
    V = rig.pose_vertices(Q, p)
    cam = scene_camera(S, width, height)
    origin = np.zeros(3)
    meshes = [pack_mesh(cam.to_camera(V[k], origin), body.faces, body.face_part) for k in range(len(idx))]
    g, region = render_graph(machine, meshes, len(body.vertices), len(body.faces), cam, name="scene")
    labels = run_functional(g, device).read(region).reshape(len(idx), height, width)
    bg = background_photo(width, height)
    rng = np.random.default_rng(seed)
    out = np.empty((len(idx), height, width, 3), np.uint8)
    yy = np.linspace(1.0, 0.8, height)[:, None, None]
    for k in range(len(idx)):
        col = PALETTE[labels[k]] * yy
        img = np.where(labels[k][..., None] > 0, col, bg.astype(np.float32))
        img += rng.normal(0, 3.0, img.shape)
        out[k] = np.clip(img, 0, 255).astype(np.uint8)
    bone = [body.bones.index(j) for j in MAIN_JOINTS]
    vec = (p[:, bone] - p[:, :1]).astype(np.float32)
    return Clip(out, bg, vec, idx, labels)


def subtract_background(frame: np.ndarray, background: np.ndarray, threshold: int = 40,
                        machine=None, device=None) -> np.ndarray:
    """Foreground mask: summed absolute colour difference above ``threshold`` (on the SPEs, the bgsub
    kernel run on PoCL, when ``machine`` is given; numpy otherwise), then opened and closed (host)."""
    if machine is not None:
        from cellsim.runtime import run_functional
        from .timing import bgsub_graph
        h, w = frame.shape[:2]
        g, region = bgsub_graph(machine, w, h, frame=np.ascontiguousarray(frame),
                                background=np.ascontiguousarray(background))
        mask = (run_functional(g, device).read(region).reshape(h, w) > 0).astype(np.uint8)
    else:
        diff = np.abs(frame.astype(np.int16) - background.astype(np.int16)).sum(axis=2)
        mask = (diff > threshold).astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    return mask.astype(bool)


def to_template_scale(mask: np.ndarray) -> np.ndarray:
    """The scene camera has twice the template focal length: halve the mask (area average, > 1/2)."""
    h, w = mask.shape
    small = cv2.resize(mask.astype(np.float32), (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return small > 0.5


def write_video(path: str, frames: list[np.ndarray], fps: float) -> None:
    """MP4 (mp4v) with OpenCV; frames RGB."""
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        from cellsim.errors import CellsimError
        raise CellsimError(f"{path}: OpenCV cannot open a video writer here")
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()


def read_video(path: str, max_frames: int | None = None) -> np.ndarray:
    """Frames of a user's video (RGB); a clear error if it cannot be decoded."""
    from cellsim.errors import CellsimError
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise CellsimError(f"{path}: not a video OpenCV can open")
    frames = []
    while max_frames is None or len(frames) < max_frames:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        raise CellsimError(f"{path}: no frame could be decoded (corrupt or empty video)")
    return np.stack(frames)
