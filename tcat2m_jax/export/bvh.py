"""BVH files of joint sequences, for Blender / Mixamo / game engines.

    write_bvh(joints [T, J, 3], path, *, skeleton="humanml3d", fps=20, rest="tpose",
              lengths="fit", branches="fixed", names="smpl", scale=1.0) -> Path

Reading a BVH file back and its forward kinematics: `formats/bvh.py` (the text format itself).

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
from tcat2m_jax.export.bone_names import rig_names
from tcat2m_jax.export.joints import check_joints
from tcat2m_jax.formats.bvh import continuous_euler, euler_zyx, format_bvh
from tcat2m_jax.motion.joint_ik import forward_kinematics, global_rotations, local_rotations
from tcat2m_jax.motion.rest_pose import hinge_joints, rest_offsets

__all__ = ["write_bvh"]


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
    euler = continuous_euler(euler_zyx(local))  # [T, J, 3]
    root = arr[:, 0].copy()
    feet = list(skel.fid_l) + list(skel.fid_r)
    written = forward_kinematics(local, root, parents, offsets)
    root[:, 1] += arr[:, feet, 1].min() - written[:, feet, 1].min()  # the floor, re-fitted
    text = format_bvh(labels, parents, offsets * scale, root * scale, euler, fps)
    return fs.write_text(path, text)
