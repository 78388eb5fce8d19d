"""AMASS-style SMPL parameter files (`.npz`), as AMASS and the SMPL tools built on it read them.

    write_smpl_npz(path, poses [T, J, 3], trans [T, 3], *, betas, fps, gender="neutral",
                   up="z", root_joint=(0, 0, 0)) -> Path
    read_smpl_npz(path) -> dict

The keys and shapes of an AMASS SMPL-H file: `poses [T, 156]` (52 joints x axis-angle; body joints
0..21 in columns 0:66, the rest zero when the input has fewer joints), `trans [T, 3]` (metres),
`betas [16]` (the shape; zeros past the given ones), `dmpls [T, 8]` (soft-tissue coefficients,
zero), `mocap_framerate` (scalar), `gender` (a string: AMASS's own files say "male" or
"female"; "neutral" is for a neutral body model). `np.load(path)` reads it without pickles.

`up="z"` (default, AMASS's convention): the motion (y up, HumanML3D) turned by +90 degrees about
x, so y goes to z and the figure's forward (+z) to -y: the root rotation (`poses[:, :3]`) is
premultiplied by that turn, and `trans` moves so that the pelvis, `trans + root_joint` (the body
model's rest pelvis, in SMPL's convention), turns with it. `up="y"`: as the motion is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps

__all__ = ["AMASS_BETAS", "AMASS_DMPLS", "AMASS_POSE_JOINTS", "UP_AXES", "read_smpl_npz",
           "write_smpl_npz"]

AMASS_POSE_JOINTS = 52
AMASS_BETAS = 16
AMASS_DMPLS = 8
UP_AXES = ("z", "y")
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # +90 degrees about x


def write_smpl_npz(path, poses, trans, *, betas, fps: float, gender: str = "neutral",
                   up: str = "z", root_joint=(0.0, 0.0, 0.0)) -> Path:
    """Write the AMASS-style file (see the module); returns the path."""
    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    betas = np.asarray(betas, dtype=np.float64).reshape(-1)
    root_joint = np.asarray(root_joint, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or not 22 <= poses.shape[1] <= 55:
        raise ValueError(f"poses: expected [T, J, 3] axis-angle with 22 <= J <= 55, got "
                         f"{tuple(poses.shape)}")
    if trans.shape != (len(poses), 3):
        raise ValueError(f"trans: expected shape ({len(poses)}, 3), got {tuple(trans.shape)}")
    if root_joint.shape != (3,):
        raise ValueError(f"root_joint: expected shape (3,), got {tuple(root_joint.shape)}")
    if gender not in ("neutral", "male", "female"):
        raise ValueError(f"gender: expected 'neutral', 'male' or 'female', got {gender!r}")
    if up not in UP_AXES:
        raise ValueError(f"up: expected one of {UP_AXES}, got {up!r}")
    fps = check_fps(fps)
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path: expected a .npz file name, got {str(path)!r}")
    flat = np.zeros((len(poses), max(AMASS_POSE_JOINTS, poses.shape[1]) * 3))
    flat[:, : poses.shape[1] * 3] = poses.reshape(len(poses), -1)
    if up == "z":
        root = Rotation.from_matrix(_Y_TO_Z) * Rotation.from_rotvec(flat[:, :3])
        flat[:, :3] = root.as_rotvec()
        trans = (trans + root_joint) @ _Y_TO_Z.T - root_joint
    shape = np.zeros(max(AMASS_BETAS, len(betas)))
    shape[: len(betas)] = betas
    return fs.save_npz(path, poses=flat, trans=trans, betas=shape,
                       dmpls=np.zeros((len(poses), AMASS_DMPLS)),
                       mocap_framerate=np.float64(fps), gender=np.str_(gender))


def read_smpl_npz(path) -> dict:
    """`{"poses" [T, 156], "trans", "betas", "mocap_framerate", "gender", ...}` of an AMASS file
    (every array of the file; `mocap_framerate` a float, `gender` a str)."""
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
