"""The BVH text format: read a file, write one from a hierarchy and its channel values.

    read_bvh(path) -> dict             any channel layout (positions and rotations on any joint)
    bvh_forward_kinematics(bvh) -> [T, J, 3]
    format_bvh(names, parents, offsets [J, 3], root [T, 3], euler [T, J, 3], fps) -> str
    euler_zyx(r [..., 3, 3]) -> degrees [..., 3];  continuous_euler(deg [T, J, 3]) -> [T, J, 3]

`format_bvh` writes the layout the exporter uses (`export/bvh.py`): the root has 6 channels
(position, then `Zrotation Yrotation Xrotation`), every other joint 3 rotation channels in that
order, joints in depth-first order of the tree, leaves ending in an `End Site`. Plain numpy: no
Flax, no skeleton tables; turning joint positions into these rotations is `export/bvh.py`'s job.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["bvh_forward_kinematics", "continuous_euler", "euler_zyx", "format_bvh", "read_bvh"]


def euler_zyx(r: np.ndarray) -> np.ndarray:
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


def format_bvh(names, parents, offsets, root, euler, fps: float) -> str:
    """The text of a BVH file: hierarchy `names [J]`, `parents [J]` (-1 for the root, a parent
    before its children), `offsets [J, 3]`; motion `root [T, 3]` positions and `euler [T, J, 3]`
    Z-Y-X degrees per joint (in joint order; written in the file's depth-first order)."""
    offsets, root, euler = np.asarray(offsets), np.asarray(root), np.asarray(euler)
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {names[j]}")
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
    lines.extend(["MOTION", f"Frames: {len(root)}", f"Frame Time: {1.0 / fps:.8f}"])
    order = _dfs_order(kids)
    values = np.concatenate([root, euler[:, order].reshape(len(root), -1)], axis=1)
    lines.extend(" ".join(f"{v:.6f}" for v in row) for row in values)
    return "\n".join(lines) + "\n"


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
