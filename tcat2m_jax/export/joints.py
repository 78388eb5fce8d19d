"""Joint sequences as plain files: `.npy` and `.json` (BVH: `export/bvh.py`).

    check_joints(joints, skeleton) -> (joints float64 [T, J, 3], Skeleton)  ValueError if not
    write_npy(joints [T, J, 3], path) -> Path
    write_json(joints [T, J, 3], path, *, skeleton, fps, text) -> Path
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps
from tcat2m_jax.export.bone_names import JOINT_NAMES
from tcat2m_jax.formats.npy import check_magnitude
from tcat2m_jax.motion.skeleton import Skeleton, get_skeleton

__all__ = ["check_joints", "write_json", "write_npy"]


def check_joints(joints, skeleton) -> tuple[np.ndarray, Skeleton]:
    """`(joints as float64 [T, J, 3], Skeleton)`; ValueError naming what is wrong."""
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (skel.joints_num, 3) or len(arr) < 1:
        raise ValueError(f"joints: expected shape [T, {skel.joints_num}, 3] (T >= 1) for skeleton "
                         f"{skel.name!r}, got {tuple(arr.shape)}")
    check_magnitude(arr, None, what="joints")
    return arr, skel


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
