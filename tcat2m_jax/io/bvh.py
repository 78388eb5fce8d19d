"""BVH files: write joint sequences for Blender / Mixamo / game engines, read them back.

    write_bvh(joints [T, J, 3], path, *, skeleton="humanml3d", fps=20, rest="tpose",
              lengths="fit", branches="fixed", names="smpl", scale=1.0) -> Path
    read_bvh(path) -> dict;  bvh_forward_kinematics(bvh) -> [T, J, 3]

`rest="tpose"` (default): every file has the same rest pose, the T-pose of `motion/rest_pose.py`
(SMPL joint names, legs down, arms out, facing +z), so zero rotations are that T-pose in every
file and a retargeting tool maps it once. Its bone offsets are one length per bone fitted to the
whole motion (`lengths="fit"`), or the skeleton's reference lengths (`lengths="reference"`:
byte-identical hierarchies). Rotations come from `motion/joint_ik.py`: swing per bone, twist
carried down each chain, knees and elbows bending about one axis (the hips', knees' and
shoulders' twist set by the next bend). FK of the file keeps every bone's direction and the root
trajectory; a generated motion whose bone lengths vary over time is off by that variation
(docs/animation.md). `rest="frame0"`: the earlier behaviour, frame 0 as the rest pose (offsets are
frame 0's bones, its rotations identity, no hinge twist).

Floor: the written skeleton's bones are not exactly the motion's (fixed branch shape, one length
per bone and side), so after the rotations are found the root's height is re-fitted: the lowest
foot joint (heel or toe, `Skeleton.fid_l + fid_r`) over the file's forward kinematics lies
where the input's lowest foot joint does (HumanML3D's floor, y = 0, for its clips). Rotation
channels are continuous: of the two Z-Y-X Euler triples of each rotation, each frame takes the
one nearest the previous frame, with whole turns added, so no channel jumps by more than 180
degrees between frames.

The hierarchy is the skeleton's kinematic tree; the root has 6 channels (position, then
`Zrotation Yrotation Xrotation`), every other joint 3 rotation channels; leaves end in an
`End Site`. `names`: "smpl" (HumanML3D's SMPL joint names) or a rig of
`tcat2m_jax/assets/bone_map.json` ("mixamo", "rigify"). Units: the input's (metres for HumanML3D)
times `scale` (100 for centimetres, what Mixamo and Unreal expect).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps
from tcat2m_jax.data.arrays import check_magnitude
from tcat2m_jax.io.bone_names import rig_names
from tcat2m_jax.motion.joint_ik import (
    children,
    forward_kinematics,
    global_rotations,
    local_rotations,
)
from tcat2m_jax.motion.rest_pose import hinge_joints, rest_offsets
from tcat2m_jax.motion.skeleton import Skeleton, get_skeleton

__all__ = ["bvh_forward_kinematics", "check_joints", "continuous_euler", "read_bvh", "write_bvh"]


def check_joints(joints, skeleton) -> tuple[np.ndarray, Skeleton]:
    """`(joints as float64 [T, J, 3], Skeleton)`; ValueError naming what is wrong."""
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (skel.joints_num, 3) or len(arr) < 1:
        raise ValueError(f"joints: expected shape [T, {skel.joints_num}, 3] (T >= 1) for skeleton "
                         f"{skel.name!r}, got {tuple(arr.shape)}")
    check_magnitude(arr, None, what="joints")
    return arr, skel


def _euler_zyx(r: np.ndarray) -> np.ndarray:
    """`R = Rz(a) Ry(b) Rx(c)` -> degrees `[..., 3]` = (a, b, c)."""
    b = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    gimbal = np.abs(r[..., 2, 0]) > 1 - 1e-9
    a = np.where(gimbal, np.arctan2(-r[..., 0, 1], r[..., 1, 1]), np.arctan2(r[..., 1, 0],
                                                                               r[..., 0, 0]))
    c = np.where(gimbal, 0.0, np.arctan2(r[..., 2, 1], r[..., 2, 2]))
    return np.degrees(np.stack([a, b, c], axis=-1))


def continuous_euler(deg: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles `[T, J, 3]` (degrees) made continuous over frames (axis 0).

    `(a, b, c)` and `(a + 180, 180 - b, c + 180)` are the same rotation; each frame takes the one
    nearest the previous frame, every angle moved by whole turns to within 180 degrees of it."""
    out = np.array(deg, dtype=np.float64)
    for t in range(1, len(out)):
        prev = out[t - 1]
        best, cost = None, None
        for cand in (out[t], out[t] * [1, -1, 1] + [180.0, 180.0, 180.0]):
            cand = cand + 360.0 * np.round((prev - cand) / 360.0)
            c = np.abs(cand - prev).sum(axis=-1, keepdims=True)
            best = cand if best is None else np.where(c < cost, cand, best)
            cost = c if cost is None else np.minimum(c, cost)
        out[t] = best
    return out


def _axis_rotation(axis: str, deg: np.ndarray) -> np.ndarray:
    """`[T, 3, 3]` rotations about one axis ("X", "Y" or "Z") by `deg [T]` degrees."""
    a = np.radians(deg)
    c, s, one, zero = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {
        "X": [one, zero, zero, zero, c, -s, zero, s, c],
        "Y": [c, zero, s, zero, one, zero, -s, zero, c],
        "Z": [c, -s, zero, s, c, zero, zero, zero, one],
    }[axis]
    return np.stack(rows, axis=-1).reshape(*a.shape, 3, 3)


def _dfs_order(kids: list[list[int]]) -> list[int]:
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for k in kids[j]:
            visit(k)

    visit(0)
    return order


def write_bvh(joints, path, *, skeleton="humanml3d", fps: float = 20.0,
              rest: Literal["tpose", "frame0"] = "tpose",
              lengths: Literal["fit", "reference"] = "fit",
              branches: Literal["fixed", "fit"] = "fixed", names: str = "smpl",
              scale: float = 1.0) -> Path:
    """Write `joints [T, J, 3]` (y up) as a BVH file; returns the path. See the module docstring."""
    arr, skel = check_joints(joints, skeleton)
    fps = check_fps(fps)
    if not scale > 0:
        raise ValueError(f"scale: expected > 0, got {scale!r}")
    if rest not in ("tpose", "frame0"):
        raise ValueError(f"rest: expected 'tpose' or 'frame0', got {rest!r}")
    path = Path(path)
    if path.suffix.lower() != ".bvh":
        raise ValueError(f"path: expected a .bvh file name, got {str(path)!r}")
    parents = skel.parents
    labels = rig_names(skel, names)
    if rest == "tpose":
        offsets = rest_offsets(skel, arr, lengths=lengths, branches=branches)
        hinges = hinge_joints(skel)
    else:
        offsets = arr[0] - arr[0, np.maximum(np.asarray(parents), 0)]
        hinges = ()
    offsets[0] = 0.0
    local = local_rotations(global_rotations(arr, parents, offsets, hinges=hinges), parents)
    euler = continuous_euler(_euler_zyx(local))  # [T, J, 3]
    kids = children(parents)
    root = arr[:, 0].copy()
    feet = list(skel.fid_l) + list(skel.fid_r)
    written = forward_kinematics(local, root, parents, offsets)
    root[:, 1] += arr[:, feet, 1].min() - written[:, feet, 1].min()  # the floor, re-fitted
    offsets, positions = offsets * scale, root * scale

    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {labels[j]}")
        lines.append(f"{pad}{{")
        o = offsets[j]
        lines.append(f"{pad}  OFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if j == 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation "
                         "Xrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Yrotation Xrotation")
        for k in kids[j]:
            emit(k, depth + 1)
        if not kids[j]:
            end = 0.25 * offsets[j] if np.linalg.norm(offsets[j]) > 0 else np.array([0, 0.05, 0])
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    lines.extend(["MOTION", f"Frames: {len(arr)}", f"Frame Time: {1.0 / fps:.8f}"])
    order = _dfs_order(kids)
    values = np.concatenate([positions, euler[:, order].reshape(len(arr), -1)], axis=1)
    lines.extend(" ".join(f"{v:.6f}" for v in row) for row in values)
    return fs.write_text(path, "\n".join(lines) + "\n")


def read_bvh(path) -> dict:
    """Parse a BVH file (any channel layout: positions and rotations on any joint, any order).

    Returns `names`, `parents`, `offsets [J, 3]`, `channels` (per joint), `frame_time`,
    `motion [T, C]` (all channel values, file order). ValueError naming the file when it is not
    a BVH file or its motion does not match its channels.
    """
    path = Path(path)
    try:
        tokens = path.read_text().split()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a BVH file (not text)") from None
    if not tokens or tokens[0] != "HIERARCHY":
        raise ValueError(f"{path}: not a BVH file (no HIERARCHY)")
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    i = 1
    in_end = False
    try:
        while tokens[i] != "MOTION":
            tok = tokens[i]
            if tok in ("ROOT", "JOINT"):
                names.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                i += 2
            elif tok == "End":
                in_end = True
                i += 2
            elif tok == "{":
                if not in_end:
                    stack.append(len(names) - 1)
                i += 1
            elif tok == "}":
                if in_end:
                    in_end = False
                else:
                    stack.pop()
                i += 1
            elif tok == "OFFSET":
                if not in_end:
                    offsets[-1] = [float(x) for x in tokens[i + 1 : i + 4]]
                i += 4
            elif tok == "CHANNELS":
                n = int(tokens[i + 1])
                channels[-1] = tokens[i + 2 : i + 2 + n]
                i += 2 + n
            else:
                raise ValueError(f"{path}: unexpected token {tok!r} in HIERARCHY")
        if tokens[i + 1] != "Frames:" or tokens[i + 3:i + 5] != ["Frame", "Time:"]:
            raise ValueError(f"{path}: expected 'Frames: N' and 'Frame Time: S' after MOTION")
        num_frames = int(tokens[i + 2])
        frame_time = float(tokens[i + 5])
        values = np.asarray(tokens[i + 6 :], dtype=np.float64)
    except (IndexError, ValueError) as e:
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: malformed BVH ({e or 'ends early'})") from None
    if not names:
        raise ValueError(f"{path}: no ROOT joint in HIERARCHY")
    bad = [c for chans in channels for c in chans
           if c not in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation",
                        "Zrotation")]
    if bad:
        raise ValueError(f"{path}: unknown channel {bad[0]!r}")
    width = sum(len(c) for c in channels)
    if values.size != num_frames * width:
        raise ValueError(f"{path}: expected {num_frames} frames of {width} channels, got "
                         f"{values.size} values")
    return {"names": names, "parents": parents, "offsets": np.asarray(offsets),
            "channels": channels, "frame_time": frame_time,
            "motion": values.reshape(num_frames, width)}


def bvh_forward_kinematics(bvh: dict) -> np.ndarray:
    """Joint positions `[T, J, 3]` of a parsed BVH (`read_bvh`), in the file's joint order.

    Rotation channels compose in file order (intrinsic), position channels add to the offset."""
    motion, parents, offsets = bvh["motion"], bvh["parents"], bvh["offsets"]
    t_len, j_num = len(motion), len(parents)
    pos = np.zeros((t_len, j_num, 3))
    glob = np.zeros((t_len, j_num, 3, 3))
    col = 0
    for j, chans in enumerate(bvh["channels"]):
        vals = motion[:, col : col + len(chans)]
        col += len(chans)
        trans = np.zeros((t_len, 3))
        rot = np.broadcast_to(np.eye(3), (t_len, 3, 3)).copy()
        for k, ch in enumerate(chans):
            if ch.endswith("position"):
                trans[:, "XYZ".index(ch[0])] = vals[:, k]
            else:
                rot = rot @ _axis_rotation(ch[0], vals[:, k])
        p = parents[j]
        if p < 0:
            pos[:, j] = offsets[j] + trans
            glob[:, j] = rot
        else:
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", glob[:, p], offsets[j] + trans)
            glob[:, j] = glob[:, p] @ rot
    return pos
