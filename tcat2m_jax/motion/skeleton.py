"""Skeleton definitions of HumanML3D (22 SMPL joints) and KIT-ML (21 MMM joints).

Facts (joint order, kinematic chains, unit "raw offset" directions, foot/face/leg joints, foot
contact thresholds) come from the public HumanML3D / MoMask code (`utils/paramUtil.py`,
`motion_representation` / `utils/motion_process.py`), read for facts only.

HumanML3D joints: 0 pelvis, 1 l_hip, 2 r_hip, 3 spine1, 4 l_knee, 5 r_knee, 6 spine2, 7 l_ankle,
8 r_ankle, 9 spine3, 10 l_foot (toe), 11 r_foot, 12 neck, 13 l_collar, 14 r_collar, 15 head,
16 l_shoulder, 17 r_shoulder, 18 l_elbow, 19 r_elbow, 20 l_wrist, 21 r_wrist. Facing +z, left is +x.

KIT-ML joints: 0 root, 1-4 spine up to the head (4), 5-7 right arm (shoulder, elbow, wrist),
8-10 left arm, 11-15 right leg (hip, knee, ankle, ball, toe-ish), 16-20 left leg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["HUMANML3D", "KIT", "SKELETONS", "Skeleton", "bone_offsets", "get_skeleton"]


@dataclass(frozen=True, kw_only=True)
class Skeleton:
    """A kinematic tree with the joint roles the HumanML3D pipeline needs. Hashable (jit-static).

    Attributes:
      name: "humanml3d" or "kit".
      joints_num: J.
      fps: frames per second of the processed data.
      kinematic_chains: chains of joint ids, each starting at an already placed joint (root first).
      raw_offsets: [J, 3] unit direction of each bone (joint minus parent) in the rest pose; the
        IK measures every bone rotation from this direction. Row 0 (root) is zero.
      fid_l, fid_r: (ankle, toe) joint ids of the left / right foot, for foot contacts.
      face_joints: (r_hip, l_hip, r_shoulder, l_shoulder), for the facing direction.
      leg_joints: the two lower-leg bones (by child joint) whose lengths set the retargeting scale.
      kcb_feet: (l_ankle, r_ankle, l_toe, r_toe) used by the kinematic constraint block.
      mirror_pairs: (left, right) joint pairs swapped by a mirror.
      feet_threshold: squared per-frame foot displacement below which a foot is in contact.
      reference_bone_lengths: length of each bone of the target skeleton ([J], root 0), or None
        (no fixed target; see `KIT`). Offsets are `raw_offsets * lengths`, see
        `reference_offsets`.
    """

    name: str
    joints_num: int
    fps: float
    kinematic_chains: tuple[tuple[int, ...], ...]
    # int | float: the unit directions are written as integers (0, 1, -1); beartype, which checks
    # these fields under pytest, does not count an int as a float.
    raw_offsets: tuple[tuple[int | float, int | float, int | float], ...]
    fid_l: tuple[int, int]
    fid_r: tuple[int, int]
    face_joints: tuple[int, int, int, int]
    leg_joints: tuple[int, int]
    kcb_feet: tuple[int, int, int, int]
    mirror_pairs: tuple[tuple[int, int], ...]
    feet_threshold: float
    reference_bone_lengths: tuple[float, ...] | None = None
    parents: tuple[int, ...] = field(init=False)

    def __post_init__(self):
        j = self.joints_num
        if j < 2:
            raise ValueError(f"Skeleton {self.name!r}: joints_num must be >= 2, got {j}")
        if len(self.raw_offsets) != j or any(len(o) != 3 for o in self.raw_offsets):
            raise ValueError(
                f"Skeleton {self.name!r}: raw_offsets must be {j} triples, got "
                f"{len(self.raw_offsets)}"
            )
        parents = [-2] * j
        parents[0] = -1
        for chain in self.kinematic_chains:
            if parents[chain[0]] == -2:
                raise ValueError(
                    f"Skeleton {self.name!r}: kinematic chain {chain} starts at joint {chain[0]} "
                    "before it is placed by an earlier chain"
                )
            for a, b in zip(chain[:-1], chain[1:], strict=True):
                if parents[b] != -2:
                    raise ValueError(f"Skeleton {self.name!r}: joint {b} appears in two chains")
                parents[b] = a
        missing = [i for i, p in enumerate(parents) if p == -2]
        if missing:
            raise ValueError(f"Skeleton {self.name!r}: joints {missing} are in no chain")
        ids = [*self.fid_l, *self.fid_r, *self.face_joints, *self.leg_joints, *self.kcb_feet]
        ids += [i for pair in self.mirror_pairs for i in pair]
        if any(not 0 <= i < j for i in ids):
            raise ValueError(f"Skeleton {self.name!r}: joint ids must be in [0, {j}), got {ids}")
        lengths = self.reference_bone_lengths
        if lengths is not None and len(lengths) != j:
            raise ValueError(
                f"Skeleton {self.name!r}: reference_bone_lengths must have {j} entries, got "
                f"{len(lengths)}"
            )
        object.__setattr__(self, "parents", tuple(parents))

    @property
    def feature_dim(self) -> int:
        """Per-frame feature size `12 J - 1` (263 for J=22, 251 for J=21)."""
        return 12 * self.joints_num - 1

    @property
    def raw_offsets_array(self) -> np.ndarray:
        """`[J, 3]` float64."""
        return np.asarray(self.raw_offsets, dtype=np.float64)

    @property
    def reference_offsets(self) -> np.ndarray | None:
        """`[J, 3]` float64 bone offsets of the target skeleton, or None."""
        if self.reference_bone_lengths is None:
            return None
        return self.raw_offsets_array * np.asarray(self.reference_bone_lengths)[:, None]

    @property
    def mirror_permutation(self) -> tuple[int, ...]:
        """Joint permutation that swaps each (left, right) pair: `mirrored[j] = joints[perm[j]]`."""
        perm = list(range(self.joints_num))
        for a, b in self.mirror_pairs:
            perm[a], perm[b] = b, a
        return tuple(perm)


def bone_offsets(joints: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Bone offsets of one pose: `|joint - parent| * raw_offset` per joint. `[J, 3] -> [J, 3]`.

    This is how HumanML3D derives its target skeleton from frame 0 of a reference clip.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (skeleton.joints_num, 3):
        raise ValueError(
            f"joints: expected shape ({skeleton.joints_num}, 3) for skeleton "
            f"{skeleton.name!r}, got {joints.shape}"
        )
    parents = np.asarray(skeleton.parents)
    lengths = np.linalg.norm(joints - joints[np.maximum(parents, 0)], axis=-1)
    lengths[0] = 0.0
    return skeleton.raw_offsets_array * lengths[:, None]


# Bone lengths (metres) of HumanML3D's target skeleton: `|joint - parent|` in frame 0 of the raw
# clip 000021 (`joints/000021.npy`, first 22 of its 52 joints), rounded to float32 as HumanML3D's
# float32 offsets are. Recomputed by tests/motion/test_skeleton.py when the file is present.
_HUMANML3D_BONE_LENGTHS = (
    0.0,
    0.10307396948337555, 0.1098833680152893, 0.13156823813915253, 0.3936232626438141,
    0.39018821716308594, 0.14319021999835968, 0.4324331283569336, 0.42564353346824646,
    0.05736473575234413, 0.1433817595243454, 0.14941902458667755, 0.21936005353927612,
    0.1374867707490921, 0.14338283240795135, 0.1030392274260521, 0.13161398470401764,
    0.122984379529953, 0.2568400204181671, 0.2630918622016907, 0.26601171493530273,
    0.2698764204978943,
)  # fmt: skip

HUMANML3D = Skeleton(
    name="humanml3d",
    joints_num=22,
    fps=20.0,
    kinematic_chains=(
        (0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15),
        (9, 14, 17, 19, 21), (9, 13, 16, 18, 20),
    ),
    raw_offsets=(
        (0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, -1, 0), (0, 1, 0),
        (0, -1, 0), (0, -1, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0),
        (-1, 0, 0), (0, 0, 1), (0, -1, 0), (0, -1, 0), (0, -1, 0), (0, -1, 0), (0, -1, 0),
        (0, -1, 0),
    ),
    fid_l=(7, 10),
    fid_r=(8, 11),
    face_joints=(2, 1, 17, 16),
    leg_joints=(5, 8),
    kcb_feet=(7, 8, 10, 11),
    mirror_pairs=((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21)),
    feet_threshold=0.002,
    reference_bone_lengths=_HUMANML3D_BONE_LENGTHS,
)  # fmt: skip

# KIT-ML's target skeleton is frame 0 of raw clip 03950 (`03950_gt.npy`), which is not available
# anywhere public. Decision: no built-in reference, so `extract_features` keeps each clip's own
# bone lengths (from its frame 0) unless `reference_offsets=` is passed (e.g. `bone_offsets` of
# frame 0 of 03950 when a user has it). KIT-ML coordinates are millimetres, hence the larger foot
# contact threshold (0.05, as in the MoMask KIT script).
KIT = Skeleton(
    name="kit",
    joints_num=21,
    fps=12.5,
    kinematic_chains=(
        (0, 11, 12, 13, 14, 15), (0, 16, 17, 18, 19, 20), (0, 1, 2, 3, 4), (3, 5, 6, 7),
        (3, 8, 9, 10),
    ),
    raw_offsets=(
        (0, 0, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, -1, 0),
        (0, -1, 0), (-1, 0, 0), (0, -1, 0), (0, -1, 0), (1, 0, 0), (0, -1, 0), (0, -1, 0),
        (0, 0, 1), (0, 0, 1), (-1, 0, 0), (0, -1, 0), (0, -1, 0), (0, 0, 1), (0, 0, 1),
    ),
    fid_l=(19, 20),
    fid_r=(14, 15),
    face_joints=(11, 16, 5, 8),
    leg_joints=(17, 18),
    kcb_feet=(19, 14, 20, 15),
    mirror_pairs=((5, 8), (6, 9), (7, 10), (11, 16), (12, 17), (13, 18), (14, 19), (15, 20)),
    feet_threshold=0.05,
    reference_bone_lengths=None,
)  # fmt: skip

SKELETONS: dict[str, Skeleton] = {"humanml3d": HUMANML3D, "t2m": HUMANML3D, "kit": KIT}


def get_skeleton(name: str) -> Skeleton:
    """`"humanml3d"` (alias `"t2m"`) or `"kit"` (case-insensitive)."""
    key = name.lower()
    if key not in SKELETONS:
        raise ValueError(f"skeleton name: expected one of {sorted(SKELETONS)}, got {name!r}")
    return SKELETONS[key]
