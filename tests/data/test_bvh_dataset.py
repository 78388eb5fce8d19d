"""`tcat2m data from-bvh`: a folder of BVH files (Mixamo names, centimetres, 30 fps) becomes a
HumanML3D-layout dataset whose joints are the files' joints."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.data.bvh_dataset import bvh_folder_to_dataset, bvh_joints
from tcat2m_jax.export.bvh import write_bvh


def _real(shared_data, clip):
    return np.load(shared_data / "humanml3d" / "new_joints" / f"{clip}.npy")[:80]


def test_a_mixamo_bvh_in_centimetres_gives_its_joints_back(shared_data, tmp_path):
    joints = _real(shared_data, "012314")
    path = write_bvh(joints, tmp_path / "clip.bvh", names="mixamo", scale=100.0, rest="frame0")
    np.testing.assert_allclose(bvh_joints(path), joints, atol=1e-5)
    at30 = write_bvh(joints, tmp_path / "fast.bvh", names="rigify", fps=30.0, rest="frame0")
    resampled = bvh_joints(at30, fps=20.0)
    assert len(resampled) == int((len(joints) - 1) * 20 / 30) + 1
    np.testing.assert_allclose(resampled[2], joints[3], atol=1e-5)  # t = 0.1 s is frame 3 at 30


def test_folder_to_dataset(shared_data, tmp_path):
    src = tmp_path / "mocap"
    src.mkdir()
    joints = _real(shared_data, "000000")
    write_bvh(joints, src / "walk.bvh", names="mixamo", scale=100.0)
    (src / "walk.txt").write_text("a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0\n")
    write_bvh(_real(shared_data, "012314"), src / "other.bvh")
    (src / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 "
                                    "Xposition Yposition Zposition\n}\nMOTION\nFrames: 2\n"
                                    "Frame Time: 0.05\n0 0 0\n0 0 0\n")
    report = bvh_folder_to_dataset(src, tmp_path / "data")
    assert report["clips"] == 2 and report["captions"] == 1
    assert "left_hip" in report["skipped"]["broken.bvh"]
    feats = np.load(tmp_path / "data" / "new_joint_vecs" / "walk.npy")
    assert feats.shape == (79, 263) and np.isfinite(feats).all()
    back = np.load(tmp_path / "data" / "new_joints" / "walk.npy")
    # The clip was already in HumanML3D's frame (origin, facing +z): its joints come back, to
    # within the T-pose BVH's fixed pelvis / shoulder shape (< 1 cm).
    assert np.linalg.norm(back - joints[:79], axis=-1).mean() < 0.01
    assert (tmp_path / "data" / "Std.npy").is_file()
    assert (tmp_path / "data" / "train.txt").read_text().split() == ["other", "walk"]


def test_unknown_units_and_empty_folders_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no .bvh files"):
        bvh_folder_to_dataset(tmp_path, tmp_path / "out")
    joints = np.zeros((3, 22, 3))
    joints[:, :, 1] = np.linspace(0, 20.0, 22)  # 20 units tall: no known unit
    joints[:, :, 0] = np.arange(22) * 0.1
    path = write_bvh(joints, tmp_path / "odd.bvh", rest="frame0")
    with pytest.raises(ValueError, match="cannot tell the units"):
        bvh_joints(path)
