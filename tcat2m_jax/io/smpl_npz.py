"""AMASS-style SMPL parameter files (`.npz`), as AMASS and the SMPL tools built on it read them.

    write_smpl_npz(path, poses [T, J, 3], trans [T, 3], *, betas, fps, gender="neutral") -> Path
    read_smpl_npz(path) -> dict

Arrays: `poses [T, 156]` (AMASS's SMPL-H layout: 52 joints x axis-angle; body joints 0..21 in
columns 0:66, the rest zero when the input has fewer joints), `trans [T, 3]` (metres, y up as
HumanML3D; AMASS itself is z up), `betas [B]`, `mocap_framerate` (scalar), `gender` (string:
"neutral", "male" or "female"). `np.load(path)` reads it without pickles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps

__all__ = ["AMASS_POSE_JOINTS", "read_smpl_npz", "write_smpl_npz"]

AMASS_POSE_JOINTS = 52


def write_smpl_npz(path, poses, trans, *, betas, fps: float,
                   gender: str = "neutral") -> Path:
    """Write the AMASS-style file (see the module); returns the path."""
    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or not 22 <= poses.shape[1] <= 55:
        raise ValueError(f"poses: expected [T, J, 3] axis-angle with 22 <= J <= 55, got "
                         f"{tuple(poses.shape)}")
    if trans.shape != (len(poses), 3):
        raise ValueError(f"trans: expected shape ({len(poses)}, 3), got {tuple(trans.shape)}")
    if gender not in ("neutral", "male", "female"):
        raise ValueError(f"gender: expected 'neutral', 'male' or 'female', got {gender!r}")
    fps = check_fps(fps)
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path: expected a .npz file name, got {str(path)!r}")
    flat = np.zeros((len(poses), max(AMASS_POSE_JOINTS, poses.shape[1]) * 3))
    flat[:, : poses.shape[1] * 3] = poses.reshape(len(poses), -1)
    return fs.save_npz(path, poses=flat, trans=trans, betas=np.asarray(betas, dtype=np.float64),
                       mocap_framerate=np.float64(fps), gender=np.str_(gender))


def read_smpl_npz(path) -> dict:
    """`{"poses" [T, 156], "trans", "betas", "mocap_framerate", "gender"}` of an AMASS file."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as f:
        missing = [k for k in ("poses", "trans", "betas", "mocap_framerate") if k not in f.files]
        if missing:
            raise ValueError(f"{path}: not an AMASS-style file, missing {missing}")
        out = {k: f[k] for k in f.files}
    out["mocap_framerate"] = float(out["mocap_framerate"])
    if "gender" in out:
        out["gender"] = str(out["gender"])
    return out
