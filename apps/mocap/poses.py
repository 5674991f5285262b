"""The pose space: frames of the motion library, subsampled and rotated about the vertical axis.

A pose is (clip, frame, yaw). Its **pose vector** is the root-relative 3D position (metres) of the body
rig's 15 main joints after the yaw; means and nearest-to-mean operations of the tree work on it, and the
tracking error (MPJPE) is measured with it. Its silhouette is rendered from the body model and stored
as packed bit planes (``silhouette.pack``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .assets import clips
from .body import BodyModel
from .bvh import Motion, read_bvh
from .skin import Rig, yaw

MAIN_JOINTS = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine1",
               "Neck1", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand"]
PAPER_POSES = 57_136
YAWS = 24   # 15-degree steps of rotation about the vertical axis


@dataclass
class PoseSpace:
    files: list            # clip paths that built it
    clip: np.ndarray       # [N] index into files
    frame: np.ndarray      # [N] frame in the clip
    yaw: np.ndarray        # [N] radians
    vectors: np.ndarray    # [N, 16, 3] root-relative joint positions, metres (float32)

    def __len__(self):
        return len(self.clip)

    def mean_index(self, idx: np.ndarray) -> int:
        """The sample of ``idx`` nearest the mean of ``idx`` (pose-vector space)."""
        v = self.vectors[idx].reshape(len(idx), -1)
        return int(idx[np.argmin(((v - v.mean(axis=0)) ** 2).sum(axis=1))])


def library(exclude: list[str]) -> list:
    """The clips that build the pose space: every carried clip except the held-out ones."""
    ex = {str(e).rsplit("/", 1)[-1].removesuffix(".bvh") for e in exclude}
    return [p for p in clips() if p.stem not in ex]


def pose_vectors(rig: Rig, R_world: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """``[F, 16, 3]`` root-relative main-joint positions of frames (world rotations) after yaw."""
    Ry = yaw(yaws)
    Q, p = rig.bone_transforms(np.einsum("fij,fkjl->fkil", Ry, R_world))
    idx = [rig.body.bones.index(j) for j in MAIN_JOINTS]
    return (p[:, idx] - p[:, :1]).astype(np.float32)


def build_space(body: BodyModel, exclude: list[str], n: int = PAPER_POSES, yaws: int = YAWS) -> PoseSpace:
    files = library(exclude)
    motions = [read_bvh(f) for f in files]
    frames_avail = sum(len(m.frames) - 1 for m in motions)   # frame 0: T-pose in four of the clips
    step = max(1, frames_avail * yaws // n)
    picks = [(c, f) for c, m in enumerate(motions) for f in range(1, len(m.frames), step)]
    total = len(picks) * yaws
    order = np.linspace(0, total - 1, min(n, total)).round().astype(int)
    clip = np.array([picks[i // yaws][0] for i in order])
    frame = np.array([picks[i // yaws][1] for i in order])
    yw = np.array([(i % yaws) * 2 * np.pi / yaws for i in order])
    return make_space(body, files, clip, frame, yw, motions)


def make_space(body: BodyModel, files: list, clip: np.ndarray, frame: np.ndarray, yw: np.ndarray,
               motions: list | None = None) -> PoseSpace:
    """A pose space of the given (clip index into ``files``, frame, yaw) samples, with their pose vectors."""
    motions = motions or [read_bvh(f) for f in files]
    vec = np.empty((len(clip), len(MAIN_JOINTS), 3), np.float32)
    for c, m in enumerate(motions):
        sel = np.nonzero(clip == c)[0]
        if len(sel) == 0:
            continue
        rig = Rig(body, m)
        R, _ = m.world(frame[sel])
        for a in range(0, len(sel), 4096):
            s = sel[a:a + 4096]
            vec[s] = pose_vectors(rig, R[a:a + 4096], yw[s])
    return PoseSpace([str(f) for f in files], np.asarray(clip), np.asarray(frame), np.asarray(yw, float), vec)


def motion_of(space: PoseSpace, c: int) -> Motion:
    return read_bvh(space.files[c])
