"""The input: a held-out clip rendered through the body model into video frames over a real photograph,
and background subtraction back to a silhouette, so the image stage runs for real.

**The scene** is the paper's (section 4.4): one fixed camera, the person facing it. Each clip is turned
about the vertical axis so that its first frame's hips lie in the image plane with the body facing the
camera (the golf swing "towards the camera", the turn starting frontal), and the root then moves as
captured (CMU units to metres). The camera is a PlayStation Eye at its 56-degree (diagonal) zoom setting,
35.4 degrees vertically at 4:3 (Sony's specification, 2007: the camera of the Cell's own console), at hip
height, level, 4.5 m from the person: a 1.7 m person is 59% of the frame's height (142 px at 320 x 240,
284 px at 640 x 480) with room for raised arms and the club. 4.5 m is also the template camera's
distance, so templates and frames share their perspective. The background is a real indoor photograph,
scikit-image's ``stereo_motorcycle`` left view (a garage, from the Middlebury stereo data), cropped to 4:3.
Parts are painted in clothing colours with a vertical shade; sensor noise is added.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .body import BodyModel
from .bvh import Motion
from .render import Camera, camera_for, pack_mesh, render_graph
from .skin import CMU_UNIT_M, Rig, yaw

# clothing/skin colours (RGB) per part label
PALETTE = np.array([[0, 0, 0], [224, 172, 140], [40, 70, 150], [40, 70, 150], [40, 70, 150], [224, 172, 140],
                    [224, 172, 140], [224, 172, 140], [224, 172, 140], [60, 60, 70], [60, 60, 70], [60, 60, 70],
                    [60, 60, 70], [30, 30, 30], [30, 30, 30]], np.float32)
VERTICAL_FOV_DEG = 35.4     # PlayStation Eye, 56 degrees diagonal at 4:3: 2 atan(tan(28 deg) * 3 / 5)
CAMERA_DISTANCE_M = 4.5
RESOLUTIONS = ((320, 240), (640, 480))


@dataclass
class Clip:
    frames: np.ndarray        # [T, H, W, 3] uint8 video
    background: np.ndarray    # [H, W, 3] uint8
    true_vectors: np.ndarray  # [T, 16, 3] pose vectors of the true pose (root-relative, metres)
    source_frames: np.ndarray  # BVH frame numbers
    labels: np.ndarray        # [T, H, W] rendered part labels (ground truth silhouettes)
    camera: Camera            # the scene camera
    true_root: np.ndarray     # [T, 3] the root in the camera's world frame (metres)
    facing_deg: float = 0.0   # the turn about the vertical axis that put the clip facing the camera


def background_photo(width: int, height: int) -> np.ndarray:
    """scikit-image's ``stereo_motorcycle`` left view (a real indoor photograph shipped in the wheel),
    centre-cropped to the frame's aspect and resized."""
    from skimage import data
    img = data.stereo_motorcycle()[0]
    h, w = img.shape[:2]
    cw = min(w, int(round(h * width / height)))
    x0 = (w - cw) // 2
    return cv2.resize(np.ascontiguousarray(img[:, x0:x0 + cw]), (width, height), interpolation=cv2.INTER_AREA)


def scene_camera(width: int, height: int, look_y: float) -> Camera:
    """The scene camera for a ``width x height`` frame, level at height ``look_y`` (metres)."""
    focal = (height / 2) / np.tan(np.radians(VERTICAL_FOV_DEG / 2))
    return Camera(width, height, focal=float(focal), distance=CAMERA_DISTANCE_M, look_y=float(look_y))


def template_scale(cam: Camera, S: int) -> float:
    """Template pixels per frame pixel for a person at the camera's working distance."""
    return camera_for(S).focal / cam.focal


def facing_yaw(rig: Rig, R0: np.ndarray) -> float:
    """The turn about the vertical axis that puts a frame's hips in the image plane, body facing the
    camera (+z): its left hip at +x of its right."""
    from .poses import MAIN_JOINTS, pose_vectors
    v = pose_vectors(rig, R0[None], np.zeros(1))[0]
    lr = v[MAIN_JOINTS.index("LeftUpLeg")] - v[MAIN_JOINTS.index("RightUpLeg")]
    return float(np.arctan2(lr[2], lr[0]))


def check_resolution(width: int, height: int) -> None:
    from cellsim.errors import CellsimError
    if (width, height) not in RESOLUTIONS:
        raise CellsimError(f"--resolution {width}x{height}: the scene is rendered at "
                           f"{' or '.join(f'{w}x{h}' for w, h in RESOLUTIONS)}")


def synthesize(machine, body: BodyModel, motion: Motion, *, fps: float = 15.0, frames: int | None = None,
               width: int = 320, height: int = 240, first: int = 1, seed: int = 0, device=None) -> Clip:
    from cellsim.runtime import run_functional
    from .poses import MAIN_JOINTS
    step = max(1, int(round(motion.fps / fps)))
    idx = np.arange(first, len(motion.frames), step)
    if frames is not None:
        idx = idx[:frames]
    rig = Rig(body, motion)
    R, _ = motion.world(idx)
    theta = facing_yaw(rig, R[0])
    Ry = yaw(theta)
    R = np.einsum("ij,fkjl->fkil", Ry, R)
    root = (motion.root_translation(idx) - motion.root_translation(idx[0])) * CMU_UNIT_M
    rel = root @ Ry.T + body.heads[0]        # the root moves as captured, starting where it rests
    Q, p = rig.bone_transforms(R, root=rel)
    V = rig.pose_vertices(Q, p)
    cam = scene_camera(width, height, look_y=float(body.heads[0][1]))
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
    return Clip(out, bg, vec, idx, labels, cam, p[:, 0].astype(np.float32), float(np.degrees(theta)))


def project(cam: Camera, points: np.ndarray) -> np.ndarray:
    """Scene-camera pixel coordinates (x, y) of world points ``[..., 3]`` (the camera's world frame)."""
    c = cam.to_camera(points, np.zeros(3))
    return np.stack([cam.width / 2 + cam.focal * c[..., 0] / c[..., 2],
                     cam.height / 2 - cam.focal * c[..., 1] / c[..., 2]], axis=-1)


_BGSUB: dict = {}


def _bgsub_for(machine, background: np.ndarray):
    """The bgsub graph for ``machine`` and this background, built once (frames are written into it)."""
    from .bgsub import bgsub_graph
    key = (id(machine), machine.name, machine.spe.count, machine.ls_data_bytes, background.shape,
           hash(background.tobytes()))
    if key not in _BGSUB:
        h, w = background.shape[:2]
        _BGSUB.clear()
        _BGSUB[key] = bgsub_graph(machine, w, h, frame=np.zeros_like(background),
                                  background=np.ascontiguousarray(background))
    return _BGSUB[key]


def subtract_background(frame: np.ndarray, background: np.ndarray, threshold: int = 40,
                        machine=None, device=None) -> np.ndarray:
    """Foreground mask: summed absolute colour difference above ``threshold`` (on the SPEs, the bgsub
    kernel run on PoCL, when ``machine`` is given; numpy otherwise), then opened and closed (host)."""
    if machine is not None:
        from cellsim.runtime import run_functional
        h, w = frame.shape[:2]
        g, region = _bgsub_for(machine, background)
        g.memory.write("frame", frame)
        mask = (run_functional(g, device).read(region).reshape(h, w) > 0).astype(np.uint8)
    else:
        diff = np.abs(frame.astype(np.int16) - background.astype(np.int16)).sum(axis=2)
        mask = (diff > threshold).astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    return mask.astype(bool)


def write_video(path: str, frames, fps: float) -> None:
    """``frames`` (any iterable of RGB arrays: a generator streams them) as a browser-playable video
    (:class:`cellsim.outputs.VideoWriter`: H.264 MP4, VP9 for ``.webm``), staged like every output."""
    from cellsim.outputs import VideoWriter
    with VideoWriter(path, fps) as v:
        for f in frames:
            v.write(f)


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
