"""BVH (frame 0 as rest pose, `rest="frame0"`) / npy / json export: the BVH parses back, and its
forward kinematics gives the joints. The T-pose BVH: tests/export/test_bvh.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcat2m_jax.data.synth_motions import CATEGORIES, generate_clip
from tcat2m_jax.export.bone_names import JOINT_NAMES
from tcat2m_jax.export.bvh import write_bvh
from tcat2m_jax.export.joints import write_json, write_npy
from tcat2m_jax.formats.bvh import bvh_forward_kinematics, read_bvh

# The file stores 6 decimals (metres, degrees): FK of it reproduces the input to ~2e-6 m.
FK_TOL = 1e-5


def _reorder(bvh: dict, skeleton: str) -> list[int]:
    """Index of each skeleton joint in the BVH's (depth-first) joint order."""
    return [bvh["names"].index(n) for n in JOINT_NAMES[skeleton]]


@pytest.mark.parametrize("category", CATEGORIES)
def test_bvh_round_trip_reproduces_synthetic_joints(category, tmp_path):
    joints = generate_clip(np.random.default_rng(2), category).joints[:40]
    path = write_bvh(joints, tmp_path / f"{category}.bvh", skeleton="humanml3d", fps=20,
                     rest="frame0")
    bvh = read_bvh(path)
    assert bvh["motion"].shape == (40, 6 + 3 * 21)
    assert bvh["frame_time"] == pytest.approx(0.05)
    assert bvh["channels"][0][:3] == ["Xposition", "Yposition", "Zposition"]
    assert all(len(c) == 3 and c[0].endswith("rotation") for c in bvh["channels"][1:])
    pos = bvh_forward_kinematics(bvh)[:, _reorder(bvh, "humanml3d")]
    np.testing.assert_allclose(pos, joints, atol=FK_TOL)


def test_bvh_round_trip_on_real_humanml3d_joints(shared_data, tmp_path):
    # Real data: `new_joints/012314.npy` of the official HumanML3D release.
    joints = np.load(shared_data / "humanml3d" / "new_joints" / "012314.npy")[:60]
    bvh = read_bvh(write_bvh(joints, tmp_path / "real.bvh", rest="frame0"))
    pos = bvh_forward_kinematics(bvh)[:, _reorder(bvh, "humanml3d")]
    np.testing.assert_allclose(pos, joints, atol=FK_TOL)


def test_bvh_hierarchy_follows_the_kinematic_tree(tmp_path):
    from tcat2m_jax.motion.skeleton import HUMANML3D

    joints = generate_clip(np.random.default_rng(0), "wave").joints[:5]
    bvh = read_bvh(write_bvh(joints, tmp_path / "w.bvh", rest="frame0"))
    idx = _reorder(bvh, "humanml3d")
    for j, p in enumerate(HUMANML3D.parents):
        parent_in_file = bvh["parents"][idx[j]]
        assert parent_in_file == (-1 if p < 0 else idx[p])
    # Offsets are frame 0's bones.
    parents = np.maximum(np.asarray(HUMANML3D.parents), 0)
    np.testing.assert_allclose(bvh["offsets"][idx][1:], (joints[0] - joints[0, parents])[1:],
                               atol=1e-6)
    # Frame 0 is the rest pose: all joint rotations ~0.
    assert np.abs(bvh["motion"][0, 3:]).max() < 1e-3


def test_bvh_kit_skeleton(tmp_path):
    from tcat2m_jax.motion.skeleton import KIT

    rng = np.random.default_rng(0)
    rest = np.zeros((21, 3))
    for j, p in enumerate(KIT.parents):
        if p >= 0:
            rest[j] = rest[p] + (np.asarray(KIT.raw_offsets[j]) + rng.normal(0, 0.1, 3)) * 150.0
    # Rigid motion of the whole body (rotation about y + translation): exactly representable.
    ang = np.linspace(0, 1.0, 6)
    rot = np.stack([np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
                    for a in ang])
    joints = np.einsum("tij,kj->tki", rot, rest) + np.arange(6)[:, None, None] * 20.0
    bvh = read_bvh(write_bvh(joints, tmp_path / "kit.bvh", skeleton="kit", fps=12.5,
                              rest="frame0"))
    pos = bvh_forward_kinematics(bvh)[:, _reorder(bvh, "kit")]
    np.testing.assert_allclose(pos, joints, atol=1e-3)  # millimetres, 6 decimals


def test_npy_and_json(tmp_path):
    joints = generate_clip(np.random.default_rng(0), "jump").joints[:7]
    np.testing.assert_array_equal(np.load(write_npy(joints, tmp_path / "j.npy")), joints)
    doc = json.loads(write_json(joints, tmp_path / "j.json", fps=20, text="a jump").read_text())
    assert doc["skeleton"] == "humanml3d" and doc["fps"] == 20 and doc["text"] == "a jump"
    assert len(doc["joint_names"]) == 22 and len(doc["parents"]) == 22
    np.testing.assert_allclose(np.asarray(doc["frames"]), joints, atol=1e-6)


def test_bad_input_gives_clear_errors(tmp_path):
    joints = generate_clip(np.random.default_rng(0), "walk").joints[:5]
    with pytest.raises(ValueError, match=r"joints: expected shape \[T, 22, 3\]"):
        write_bvh(joints[:, :20], tmp_path / "x.bvh")
    with pytest.raises(ValueError, match=r"path: expected a \.bvh"):
        write_bvh(joints, tmp_path / "x.txt")
    with pytest.raises(ValueError, match=r"fps: expected frames per second in \(0, 1000\]"):
        write_bvh(joints, tmp_path / "x.bvh", fps=0)
    with pytest.raises(ValueError, match="NaN"):
        write_json(np.full_like(joints, np.nan), tmp_path / "x.json")
    with pytest.raises(ValueError, match=r"joints: expected shape \[T, J, 3\]"):
        write_npy(joints[0, 0], tmp_path / "x.npy")
    bad = tmp_path / "bad.bvh"
    bad.write_text("not a bvh")
    with pytest.raises(ValueError, match="not a BVH file"):
        read_bvh(bad)
