"""A fixed T-pose rest skeleton for export: bone directions per skeleton, lengths fitted to motion.

    tpose_directions(skeleton, joints=None) -> [J, 3] unit rest direction of each bone (row 0: 0)
    fit_bone_lengths(joints [T, J, 3], skeleton) -> [J] one length per bone (mean over frames)
    rest_offsets(skeleton, joints=None, *, lengths="fit", branches="fixed") -> [J, 3]
    mirror_mean(values [J], skeleton) -> [J] each (left, right) pair replaced by its mean

The T-pose: legs straight down, feet forward (+z), spine, neck and head up (+y), arms straight out
to the sides (left arm +x, right arm -x; the figure faces +z). The bones leaving a joint with
several children (the pelvis: both hips and the spine; the upper spine: the neck and both
collars) are one rigid piece in SMPL-derived joints, so their rest directions are the shape of
that piece. `branches="fixed"`: the symmetric T-pose: the mean shape over the real HumanML3D
clips of `shared/data` made left-right symmetric (`_HUMANML3D_BRANCHES`, measured once, rounded
to 4 decimals, mirrored pairs averaged; identical in every file), and `rest_offsets` gives the
two bones of each mirrored pair one length (their mean); `branches="fit"`: the motion's own
shape (mean over its frames) and its own length per bone, which makes the forward kinematics of
SMPL-derived joints exact. KIT-ML has no public clips: its branches are the
axis-aligned directions of `Skeleton.raw_offsets` in both modes unless `joints` are given with
`branches="fit"`.

A branch's frame: x from its -x child to its +x child (right to left hip, for HumanML3D), y its
+y child (the spine) made orthogonal to x, z = x cross y (forward).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from tcat2m_jax.motion.skeleton import Skeleton

__all__ = ["branch_joints", "fit_bone_lengths", "hinge_joints", "mirror_mean", "rest_offsets",
           "tpose_directions"]

# Rest directions of the branch children in the branch frame (see the module docstring): the mean
# of the 7 HumanML3D clips of shared/data/humanml3d/new_joints (each clip is rigid to < 1e-5; a
# clip's own shape is up to 0.11 (unit-vector distance) from the mean), made symmetric: the two
# hips (measured (0.5312, -0.7775, -0.3366) and (-0.6075, -0.7289, -0.3156)) and the two collars
# ((0.5086, 0.8593, -0.0532) and (-0.5644, 0.8239, -0.0510)) averaged with the other side
# mirrored, the spine and neck (measured 0.0719 and -0.0422 to the side) straight up.
_HUMANML3D_BRANCHES = {
    1: (0.5694, -0.7532, -0.3261), 2: (-0.5694, -0.7532, -0.3261), 3: (0.0, 1.0, 0.0),
    12: (0.0, 1.0, 0.0), 13: (0.5365, 0.8416, -0.0521), 14: (-0.5365, 0.8416, -0.0521),
}  # fmt: skip


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _children(skeleton: Skeleton) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(skeleton.joints_num)]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def branch_joints(skeleton: Skeleton) -> dict[int, tuple[int, int, int]]:
    """`{joint: (+x child, -x child, +y child)}` for every joint with several children."""
    raw = skeleton.raw_offsets_array
    out = {}
    for j, kids in enumerate(_children(skeleton)):
        if len(kids) < 2:
            continue
        plus = [k for k in kids if raw[k, 0] > 0.5]
        minus = [k for k in kids if raw[k, 0] < -0.5]
        up = [k for k in kids if raw[k, 1] > 0.5]
        if len(plus) != 1 or len(minus) != 1 or len(up) != 1 or len(kids) != 3:
            raise ValueError(f"skeleton {skeleton.name!r}: joint {j} has children {kids}, "
                             "expected one to each side and one up")
        out[j] = (plus[0], minus[0], up[0])
    return out


def _branch_frames(joints: np.ndarray, j: int, plus: int, minus: int, up: int) -> np.ndarray:
    """`[T, 3, 3]` world-from-branch rotations (columns x, y, z) of joint j's rigid piece."""
    x = _unit(joints[:, plus] - joints[:, minus])
    y = joints[:, up] - joints[:, j]
    y = _unit(y - np.sum(y * x, axis=-1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _fitted_branches(joints: np.ndarray, skeleton: Skeleton) -> dict[int, np.ndarray]:
    out = {}
    for j, (plus, minus, up) in branch_joints(skeleton).items():
        frames = _branch_frames(joints, j, plus, minus, up)
        for k in (plus, minus, up):
            local = np.einsum("tji,tj->ti", frames, _unit(joints[:, k] - joints[:, j]))
            out[k] = _unit(local.mean(axis=0))
    return out


def tpose_directions(skeleton: Skeleton, joints: np.ndarray | None = None) -> np.ndarray:
    """`[J, 3]` unit T-pose direction of each bone (joint minus parent); row 0 is zero.

    Chain bones: an arm bone (in a chain leaving the spine sideways) points the way of its
    chain's first bone; a head bone points up; every other bone keeps
    `Skeleton.raw_offsets` (legs down, feet forward, spine up). Branch children: the fixed
    HumanML3D shape, or with `joints [T, J, 3]` the motion's own (see the module docstring).
    """
    raw = skeleton.raw_offsets_array
    dirs = raw.copy()
    parents = skeleton.parents
    for chain in skeleton.kinematic_chains:
        # An arm: a chain leaving the spine (not the root) sideways; its bones hanging down (the
        # raw offsets' A-pose) are straightened out along its first bone.
        if chain[0] != 0 and abs(raw[chain[1], 0]) > 0.5:
            for j in chain[2:]:
                if raw[j, 1] < -0.5:
                    dirs[j] = raw[chain[1]]
    for j in range(1, skeleton.joints_num):
        p = parents[j]
        # A head bone pointing forward (HumanML3D's raw offset) stands up in the T-pose.
        if p > 0 and raw[p, 1] > 0.5 and raw[j, 2] > 0.5 and not _children(skeleton)[j]:
            dirs[j] = (0.0, 1.0, 0.0)
    if joints is not None:
        for k, d in _fitted_branches(np.asarray(joints, dtype=np.float64), skeleton).items():
            dirs[k] = d
    elif skeleton.name == "humanml3d":
        for k, d in _HUMANML3D_BRANCHES.items():
            dirs[k] = d
    dirs[0] = 0.0
    return _unit(dirs) * (np.arange(skeleton.joints_num) > 0)[:, None]


def fit_bone_lengths(joints: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """`[J]` one length per bone: its mean over the frames (root 0). `[T, J, 3] -> [J]`.

    The mean minimises the summed squared length error of the bone over the motion."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.joints_num, 3) or len(joints) < 1:
        raise ValueError(f"joints: expected shape [T, {skeleton.joints_num}, 3] for skeleton "
                         f"{skeleton.name!r}, got {tuple(joints.shape)}")
    parents = np.maximum(np.asarray(skeleton.parents), 0)
    lengths = np.linalg.norm(joints - joints[:, parents], axis=-1).mean(axis=0)
    lengths[0] = 0.0
    return lengths


def mirror_mean(values: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """`[J]` per-joint values with each mirrored (left, right) pair replaced by the pair's mean."""
    out = np.array(values, dtype=np.float64)
    for a, b in skeleton.mirror_pairs:
        out[a] = out[b] = 0.5 * (out[a] + out[b])
    return out


def rest_offsets(skeleton: Skeleton, joints: np.ndarray | None = None, *,
                 lengths: Literal["fit", "reference"] = "fit",
                 branches: Literal["fixed", "fit"] = "fixed") -> np.ndarray:
    """`[J, 3]` T-pose bone offsets (row 0 zero): `tpose_directions * lengths`.

    `lengths="fit"`: `fit_bone_lengths(joints)`; `"reference"`: the skeleton's reference lengths
    (HumanML3D's target skeleton; identical in every file). `branches`: see the module docstring
    (with `"fixed"` the two bones of a mirrored pair share their mean length: a symmetric rest).
    """
    if lengths not in ("fit", "reference"):
        raise ValueError(f"lengths: expected 'fit' or 'reference', got {lengths!r}")
    if branches not in ("fixed", "fit"):
        raise ValueError(f"branches: expected 'fixed' or 'fit', got {branches!r}")
    if (lengths == "fit" or branches == "fit") and joints is None:
        raise ValueError("joints: needed to fit the rest pose (lengths='fit' or branches='fit')")
    if lengths == "reference":
        if skeleton.reference_bone_lengths is None:
            raise ValueError(f"lengths='reference': skeleton {skeleton.name!r} has no reference "
                             "bone lengths; use lengths='fit'")
        size = np.asarray(skeleton.reference_bone_lengths, dtype=np.float64)
    else:
        size = fit_bone_lengths(joints, skeleton)
    if branches == "fixed":
        size = mirror_mean(size, skeleton)
    dirs = tpose_directions(skeleton, joints if branches == "fit" else None)
    return dirs * size[:, None]


# The joints whose twist the next joint's bend sets (`motion/joint_ik.py`): hips (knee bend),
# knees (ankle: the foot's direction) and shoulders (elbow bend).
_HINGES = {"humanml3d": (1, 2, 4, 5, 16, 17), "kit": (11, 16, 12, 17, 5, 8)}


def hinge_joints(skeleton: Skeleton) -> tuple[int, ...]:
    """The joints of `skeleton` whose bone twist is set by the next bend (none if unknown)."""
    return _HINGES.get(skeleton.name, ())
