"""Export joint sequences: `.npy` and `.json`; BVH lives in `io/bvh.py` (re-exported here).

`write_bvh(..., rest="frame0")` writes what this module wrote before the T-pose rest pose: frame 0
of each motion as its rest pose.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps
from tcat2m_jax.io.bone_names import JOINT_NAMES
from tcat2m_jax.io.bvh import bvh_forward_kinematics, check_joints, read_bvh, write_bvh

__all__ = ["JOINT_NAMES", "bvh_forward_kinematics", "read_bvh", "write_bvh", "write_json",
           "write_npy"]


def write_npy(joints, path) -> Path:
    """`joints [T, J, 3]` as float32 `.npy`; returns the path."""
    arr = np.asarray(joints)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"joints: expected shape [T, J, 3], got {tuple(arr.shape)}")
    return fs.save_npy(path, arr.astype(np.float32))


def write_json(joints, path, *, skeleton="humanml3d", fps: float = 20.0,
               text: str | None = None) -> Path:
    """`{"skeleton", "fps", "joint_names", "parents", "text", "frames": [T][J][3]}` (y up)."""
    arr, skel = check_joints(joints, skeleton)
    fps = check_fps(fps)
    doc = {
        "skeleton": skel.name, "fps": fps,
        "joint_names": list(JOINT_NAMES.get(skel.name, ())), "parents": list(skel.parents),
        "text": text, "frames": np.round(arr, 6).tolist(),
    }
    return fs.write_text(path, json.dumps(doc))
