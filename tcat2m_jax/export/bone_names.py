"""Joint names: the skeletons' own (SMPL names for HumanML3D) and the rig map of
`tcat2m_jax/assets/bone_map.json` (Mixamo, Blender Rigify) for the HumanML3D joints.

    JOINT_NAMES[skeleton_name] -> tuple of J names
    rig_names(skeleton, rig) -> tuple of J names ("smpl" = JOINT_NAMES)
    body_joint_names(num_joints, rig="smpl") -> names of an SMPL (24), SMPL-H (52) or SMPL-X (55)
                                               body model's joints
    bone_map() -> {rig: [22 names]} (the JSON file's rigs)
    humanml3d_index(name) -> the HumanML3D joint a name of any rig (or CMU mocap) stands for
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

from tcat2m_jax.motion.skeleton import Skeleton

__all__ = ["BONE_MAP_FILE", "JOINT_NAMES", "body_joint_names", "bone_map", "humanml3d_index",
           "rig_names"]

BONE_MAP_FILE = Path(__file__).resolve().parents[1] / "assets" / "bone_map.json"

JOINT_NAMES = {
    "humanml3d": (
        "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
        "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
        "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist",
    ),
    "kit": (
        "root", "spine1", "spine2", "neck", "head", "right_shoulder", "right_elbow",
        "right_wrist", "left_shoulder", "left_elbow", "left_wrist", "right_hip", "right_knee",
        "right_ankle", "right_ball", "right_toe", "left_hip", "left_knee", "left_ankle",
        "left_ball", "left_toe",
    ),
}  # fmt: skip


@functools.cache
def bone_map() -> dict[str, tuple[str, ...]]:
    """`{rig: 22 names in HumanML3D joint order}` from `assets/bone_map.json`."""
    doc = json.loads(BONE_MAP_FILE.read_text())
    return {k: tuple(v) for k, v in doc.items() if isinstance(v, list)}


def rig_names(skeleton: Skeleton, rig: str = "smpl") -> tuple[str, ...]:
    """The J joint names of `skeleton` in `rig` ("smpl": the skeleton's own names)."""
    own = JOINT_NAMES.get(skeleton.name, tuple(f"joint{j}" for j in range(skeleton.joints_num)))
    if rig == "smpl":
        return own
    rigs = bone_map()
    if rig not in rigs:
        others = sorted(k for k in rigs if k != "smpl")
        raise ValueError(f"names: expected 'smpl' or one of {others}, got {rig!r}")
    if skeleton.name != "humanml3d":
        raise ValueError(f"names={rig!r}: the rig map is for the humanml3d skeleton, not "
                         f"{skeleton.name!r}; use names='smpl'")
    return rigs[rig]


_FINGERS = tuple(f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb")
                 for k in (1, 2, 3))
# The joints after the 22 body joints, by the model's joint count (the SMPL family's order).
_BODY_MODEL_EXTRA = {
    24: ("left_hand", "right_hand"),
    52: tuple(f"left_{f}" for f in _FINGERS) + tuple(f"right_{f}" for f in _FINGERS),
    55: ("jaw", "left_eye_smplhf", "right_eye_smplhf") + tuple(f"left_{f}" for f in _FINGERS)
        + tuple(f"right_{f}" for f in _FINGERS),
}


def body_joint_names(num_joints: int, rig: str = "smpl") -> tuple[str, ...]:
    """Names of a body model's `num_joints` joints: the 22 body joints in `rig` (see
    `rig_names`), then SMPL's (24), SMPL-H's (52) or SMPL-X's (55) hand / face joints; a model
    of another size gets `joint22`, `joint23`, ... for the joints past the body."""
    from tcat2m_jax.motion.skeleton import HUMANML3D

    if num_joints < 22:
        raise ValueError(f"num_joints: expected >= 22 (the SMPL body joints), got {num_joints}")
    extra = _BODY_MODEL_EXTRA.get(num_joints,
                                  tuple(f"joint{j}" for j in range(22, num_joints)))
    return rig_names(HUMANML3D, rig) + extra


# Names of other mocap sources for the same joints (CMU / Mixamo without the prefix).
_ALIASES = {
    "hips": 0, "root": 0, "leftupleg": 1, "rightupleg": 2, "lefthip": 1, "righthip": 2,
    "spine": 3, "leftleg": 4, "rightleg": 5, "leftknee": 4, "rightknee": 5, "spine1": 6,
    "leftfoot": 7, "rightfoot": 8, "leftankle": 7, "rightankle": 8, "spine2": 9, "chest": 9,
    "lefttoebase": 10, "righttoebase": 11, "lefttoe": 10, "righttoe": 11, "neck": 12,
    "leftshoulder": 13, "rightshoulder": 14, "leftcollar": 13, "rightcollar": 14, "head": 15,
    "leftarm": 16, "rightarm": 17, "leftuparm": 16, "rightuparm": 17, "leftforearm": 18,
    "rightforearm": 19, "leftelbow": 18, "rightelbow": 19, "lefthand": 20, "righthand": 21,
    "leftwrist": 20, "rightwrist": 21,
}  # fmt: skip


def humanml3d_index(name: str) -> int | None:
    """The HumanML3D joint that a joint `name` of a BVH file stands for, or None.

    Exact names of any rig of `bone_map()` first (SMPL names win), then, ignoring case, a
    `prefix:` and `_`, the common mocap names (Hips, LeftUpLeg, ..., LeftHand)."""
    for names in bone_map().values():
        if name in names:
            return names.index(name)
    key = name.split(":")[-1].replace("_", "").lower()
    return _ALIASES.get(key)
