"""BVH motion files: a strict reader (errors name the file, the line and the reason) and forward kinematics.

Rotation channels are applied in the order the file lists them (intrinsic: ``Zrotation Yrotation
Xrotation`` means R = Rz @ Ry @ Rx), in degrees, as the BVH convention and the CMU conversions use.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellsim.errors import CellsimError

AXES = {"X": 0, "Y": 1, "Z": 2}


class BvhError(CellsimError):
    """A malformed BVH file; the message names the file, the line and what is wrong."""


@dataclass
class Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    channel_start: int
    end_site: np.ndarray | None = None


@dataclass
class Motion:
    """A skeleton and its frames: ``frames[f, c]`` is channel ``c`` of frame ``f``."""
    path: str
    joints: list[Joint]
    frames: np.ndarray
    frame_time: float
    index: dict = field(default_factory=dict)

    def __post_init__(self):
        self.index = {j.name: i for i, j in enumerate(self.joints)}

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def rotations(self, frame: int | np.ndarray) -> np.ndarray:
        """Local rotation matrices ``[..., joint, 3, 3]`` of one frame or an array of frames."""
        fr = np.atleast_2d(self.frames[frame])
        out = np.tile(np.eye(3), (fr.shape[0], len(self.joints), 1, 1))
        for j, joint in enumerate(self.joints):
            for k, ch in enumerate(joint.channels):
                if ch.endswith("rotation"):
                    out[:, j] = out[:, j] @ axis_rotation(AXES[ch[0]], fr[:, joint.channel_start + k])
        return out if np.ndim(frame) else out[0]

    def root_translation(self, frame) -> np.ndarray:
        fr = np.atleast_2d(self.frames[frame])
        root = self.joints[0]
        t = np.zeros((fr.shape[0], 3))
        for k, ch in enumerate(root.channels):
            if ch.endswith("position"):
                t[:, AXES[ch[0]]] = fr[:, root.channel_start + k]
        return t if np.ndim(frame) else t[0]

    def world(self, frame) -> tuple[np.ndarray, np.ndarray]:
        """World rotations ``[F, J, 3, 3]`` and joint positions ``[F, J, 3]`` (forward kinematics)."""
        frames = np.atleast_1d(np.arange(len(self.frames))[frame])
        local = self.rotations(frames)
        trans = self.root_translation(frames)
        F, J = len(frames), len(self.joints)
        R = np.empty((F, J, 3, 3))
        P = np.empty((F, J, 3))
        for j, joint in enumerate(self.joints):
            if joint.parent < 0:
                R[:, j] = local[:, j]
                P[:, j] = trans + joint.offset
            else:
                R[:, j] = R[:, joint.parent] @ local[:, j]
                P[:, j] = P[:, joint.parent] + np.einsum("fij,j->fi", R[:, joint.parent], joint.offset)
        return R, P


def axis_rotation(axis: int, degrees) -> np.ndarray:
    a = np.radians(np.asarray(degrees, dtype=float))
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


# cgspeed's 3dsMax-friendly names -> the MotionBuilder-friendly names the body rig uses (data/README.md)
MAX_TO_MB = {
    "LeftHip": "LeftUpLeg", "LeftKnee": "LeftLeg", "LeftAnkle": "LeftFoot", "LeftToe": "LeftToeBase",
    "RightHip": "RightUpLeg", "RightKnee": "RightLeg", "RightAnkle": "RightFoot", "RightToe": "RightToeBase",
    "lowerback": "LowerBack", "Chest": "Spine", "Chest2": "Spine1", "lowerneck": "Neck", "Neck": "Neck1",
    "LeftCollar": "LeftShoulder", "LeftShoulder": "LeftArm", "LeftElbow": "LeftForeArm", "LeftWrist": "LeftHand",
    "lhand": "LeftFingerBase", "LFingers": "LeftHandIndex1",
    "RightCollar": "RightShoulder", "RightShoulder": "RightArm", "RightElbow": "RightForeArm",
    "RightWrist": "RightHand", "rhand": "RightFingerBase", "RFingers": "RightHandIndex1",
}


def canonical(motion: Motion) -> Motion:
    """Rename a 3dsMax-named CMU skeleton to the MotionBuilder names (in place); MB files are unchanged."""
    names = {j.name for j in motion.joints}
    if "LeftHip" in names and "LeftUpLeg" not in names:
        for j in motion.joints:
            j.name = MAX_TO_MB.get(j.name, j.name)
        motion.index = {j.name: i for i, j in enumerate(motion.joints)}
    return motion


def read_bvh(path: str | Path) -> Motion:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise BvhError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise BvhError(f"{path}: not a text file") from None
    return canonical(parse_bvh(text, str(path)))


def parse_bvh(text: str, name: str = "<bvh>") -> Motion:
    lines = text.splitlines()
    tokens: list[tuple[str, int]] = []
    motion_line = None
    for n, line in enumerate(lines, start=1):
        if line.strip().upper() == "MOTION":
            motion_line = n
            break
        tokens.extend((t, n) for t in line.split())
    pos = 0

    def err(msg, line=None):
        ln = line if line is not None else (tokens[pos][1] if pos < len(tokens) else len(lines))
        return BvhError(f"{name}:{ln}: {msg}")

    def take(expect=None):
        nonlocal pos
        if pos >= len(tokens):
            raise err(f"unexpected end of HIERARCHY (expected {expect or 'more'})")
        t, ln = tokens[pos]
        if expect is not None and t != expect:
            raise err(f"expected {expect!r}, found {t!r}")
        pos += 1
        return t

    def number(what):
        t = take()
        try:
            return float(t)
        except ValueError:
            raise BvhError(f"{name}:{tokens[pos - 1][1]}: {what}: {t!r} is not a number") from None

    if not tokens or tokens[0][0] != "HIERARCHY":
        raise err("file must start with HIERARCHY", 1)
    take("HIERARCHY")
    joints: list[Joint] = []
    channel_count = 0

    def parse_joint(parent: int):
        nonlocal channel_count
        kind = take()
        if kind not in ("ROOT", "JOINT"):
            raise BvhError(f"{name}:{tokens[pos - 1][1]}: expected ROOT or JOINT, found {kind!r}")
        jname = take()
        take("{")
        take("OFFSET")
        offset = np.array([number("OFFSET x"), number("OFFSET y"), number("OFFSET z")])
        take("CHANNELS")
        ln = tokens[pos][1] if pos < len(tokens) else None
        n = number("CHANNELS count")
        if n != int(n) or not 0 <= n <= 6:
            raise err(f"channel count {n:g} must be 0..6", ln)
        chans = [take() for _ in range(int(n))]
        for c in chans:
            if c not in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"):
                raise err(f"joint {jname!r}: unknown channel {c!r}")
        me = len(joints)
        joints.append(Joint(jname, parent, offset, chans, channel_count))
        channel_count += len(chans)
        while True:
            if pos >= len(tokens):
                raise err(f"joint {jname!r}: missing closing '}}'")
            t = tokens[pos][0]
            if t == "}":
                take("}")
                return
            if t in ("JOINT",):
                parse_joint(me)
            elif t == "End":
                take("End")
                take("Site")
                take("{")
                take("OFFSET")
                joints[me].end_site = np.array([number("End Site x"), number("End Site y"), number("End Site z")])
                take("}")
            else:
                raise err(f"joint {jname!r}: unexpected {t!r}")

    parse_joint(-1)
    if pos != len(tokens):
        raise err(f"unexpected {tokens[pos][0]!r} after the root joint")
    if motion_line is None:
        raise BvhError(f"{name}: no MOTION section")
    body = lines[motion_line:]

    def header(i, key):
        if i >= len(body) or not body[i].strip().startswith(key):
            raise BvhError(f"{name}:{motion_line + i + 1}: expected '{key}'")
        try:
            return float(body[i].split(":", 1)[1])
        except ValueError:
            raise BvhError(f"{name}:{motion_line + i + 1}: '{key}' needs a number") from None

    nframes = header(0, "Frames:")
    ftime = header(1, "Frame Time:")
    if not np.isfinite(nframes) or nframes != int(nframes) or nframes < 1:
        raise BvhError(f"{name}:{motion_line + 1}: Frames: {nframes:g} must be a positive integer")
    if not np.isfinite(ftime) or ftime <= 0:
        raise BvhError(f"{name}:{motion_line + 2}: Frame Time: {ftime:g} must be positive")
    rows = [(motion_line + 3 + k, ln) for k, ln in enumerate(body[2:]) if ln.strip()]
    if len(rows) != int(nframes):
        raise BvhError(f"{name}: 'Frames: {int(nframes)}' but {len(rows)} motion lines follow")
    data = np.empty((len(rows), channel_count))
    for f, (lnum, ln) in enumerate(rows):
        parts = ln.split()
        if len(parts) != channel_count:
            raise BvhError(f"{name}:{lnum}: frame {f} has {len(parts)} numbers; the hierarchy declares "
                           f"{channel_count} channels")
        try:
            data[f] = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _isfloat(p))
            raise BvhError(f"{name}:{lnum}: frame {f}: {bad!r} is not a number") from None
    if not np.isfinite(data).all():
        f = int(np.argwhere(~np.isfinite(data))[0, 0])
        raise BvhError(f"{name}:{rows[f][0]}: frame {f} has a non-finite value")
    return Motion(name, joints, data, ftime)


def _isfloat(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
