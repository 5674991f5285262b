"""The motion-capture application end to end: dictionary, tree, input video, tracking, error."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cellsim.machine import Machine

from .assets import bvh_path
from .body import load_body
from .bvh import read_bvh
from .dictionary import build_dictionary
from .filter import FilterParams, TreeFilter, joint_sigmas
from .poses import PAPER_POSES, build_space, pose_vectors
from .silhouette import observed_features, pack, weighted_area
from .skin import Rig
from .tree import build_tree
from .video import scene_camera, subtract_background, synthesize, template_scale

DEFAULT_CLIPS = ("63_07", "69_17")     # a golf swing and a turn, held out, as in the paper's experiment
FPS = 15.0                              # the paper's sequence rate


@dataclass
class Config:
    clip: str = "63_07"
    body: str = "M170-92"
    poses: int = PAPER_POSES
    silhouette: int = 48
    thresholds: tuple = (0.165, 0.058, 0.013)   # = app.PAPER_THRESHOLDS
    frames: int | None = None
    resolution: tuple = (320, 240)
    params: FilterParams = field(default_factory=FilterParams)
    start: str = "clip"     # the initial distribution's mean: "clip" (its first true pose), "flipped" (that pose
                            # turned 180 degrees: the front/back ambiguity, to test recovery) or "rest" (upright, frontal)
    held_out: str | None = None   # the clip the pose space leaves out (default: the tracked clip)


@dataclass
class Run:
    config: Config
    space: object
    dictionary: object
    tree: object
    clip: object
    results: list
    masks: list
    errors_mm: np.ndarray
    seconds: dict
    centroids: list = field(default_factory=list)   # each frame's observed silhouette centroid, frame pixels
    scale: float = 1.0                              # template pixels per frame pixel


def track(machine: Machine, cfg: Config, progress: bool = True, user_video=None, client=None) -> Run:
    """Track ``cfg.clip`` rendered over a photograph, or ``user_video = (frames, background)`` (RGB arrays;
    then there is no true pose and the errors are NaN; the clip only names what the pose space leaves out)."""
    secs = {}
    t = time.perf_counter()
    body = load_body(cfg.body)
    space = build_space(body, [cfg.held_out or cfg.clip], n=cfg.poses)
    secs["pose_space"] = time.perf_counter() - t
    t = time.perf_counter()
    D = build_dictionary(machine, body, space, cfg.silhouette, progress=progress)
    secs["dictionary"] = time.perf_counter() - t
    t = time.perf_counter()
    tree = build_tree(space, D, cfg.thresholds, progress=progress, client=client)
    secs["tree"] = time.perf_counter() - t
    motion = read_bvh(bvh_path(cfg.clip))
    t = time.perf_counter()
    W, H = cfg.resolution
    if user_video is None:
        clip = synthesize(machine, body, motion, fps=FPS, frames=cfg.frames, width=W, height=H)
    else:
        from .video import Clip
        frames, bg = user_video
        frames = frames[: cfg.frames] if cfg.frames else frames
        T = len(frames)
        clip = Clip(frames, bg, np.full((T, 16, 3), np.nan, np.float32), np.arange(T),
                    np.zeros(frames.shape[:3], np.uint8), scene_camera(W, H, float(body.heads[0][1])),
                    np.full((T, 3), np.nan, np.float32))
    secs["input_video"] = time.perf_counter() - t
    step = max(1, int(round(motion.fps / FPS)))
    sig = joint_sigmas(body, space.files, step)
    if cfg.start not in ("clip", "flipped", "rest"):
        from cellsim.errors import CellsimError
        raise CellsimError(f"start {cfg.start!r}: expected clip, flipped or rest")
    if cfg.start in ("clip", "flipped") and user_video is None:
        init = clip.true_vectors[0]              # the known initial distribution: centred on the clip's start
        if cfg.start == "flipped":
            from .skin import yaw
            init = (init @ yaw(np.pi).T).astype(np.float32)
    else:
        R0 = np.tile(np.eye(3), (1, len(motion.joints), 1, 1))  # the rest pose: upright, facing the camera
        init = pose_vectors(Rig(body, motion), R0, np.zeros(1))[0]
    flt = TreeFilter(tree, space, D, sig, cfg.params, init)
    scale = template_scale(clip.camera, cfg.silhouette)
    results, masks, errs, cents = [], [], [], []
    t = time.perf_counter()
    stage = dict.fromkeys(("bgsub", "features", "filter"), 0.0)
    per_frame = []
    for k in range(len(clip.frames)):
        t1 = time.perf_counter()
        mask = subtract_background(clip.frames[k], clip.background, machine=machine)
        t2 = time.perf_counter()
        f = observed_features(mask, cfg.silhouette, scale)
        obs = pack(f.mask, f.weight)
        t3 = time.perf_counter()
        r = flt.step(obs, int(weighted_area(obs[None])[0]))
        t4 = time.perf_counter()
        stage["bgsub"] += t2 - t1
        stage["features"] += t3 - t2
        stage["filter"] += t4 - t3
        per_frame.append(t4 - t1)
        results.append(r)
        masks.append(f.mask)
        cents.append(f.centroid)
        errs.append(np.linalg.norm(space.vectors[r.best] - clip.true_vectors[k], axis=1).mean() * 1000)
    secs["tracking"] = time.perf_counter() - t
    secs["tracking_per_frame"] = per_frame
    secs.update({f"tracking.{k}": v for k, v in stage.items()})
    secs.update({f"tracking.filter.{k}": v for k, v in flt.seconds.items()})
    return Run(cfg, space, D, tree, clip, results, masks, np.array(errs), secs, cents, scale)
