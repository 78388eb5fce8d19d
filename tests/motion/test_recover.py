"""recover_root_rot_pos / recover_from_ric: golden parity with the official PyTorch code and the
real HumanML3D files."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.motion import (
    HUMANML3D,
    KIT,
    feature_slices,
    recover_from_ric,
    recover_from_rot,
    recover_root_rot_pos,
)

REAL_IDS = ("000000", "007005", "009548", "011673", "012314", "M010655", "M010968")

_recover = jax.jit(recover_from_ric, static_argnums=1)
_root = jax.jit(recover_root_rot_pos)


@pytest.mark.parametrize("name,joints", [("ric_J22", 22), ("ric_J21", 21)])
def test_golden_parity(golden, name, joints):
    # Expected values: official utils/motion_process.py::recover_from_ric / recover_root_rot_pos
    # (Giat995/TCA-T2M @2afa644, torch 2.13.0 CPU, float32), see tests/fixtures/golden/README.md.
    g = golden(name)
    assert int(g["cfg/joints_num"]) == joints
    out = _recover(g["in/data"], joints)
    assert out.shape == g["out/joints"].shape
    np.testing.assert_allclose(out, g["out/joints"], atol=1e-5, rtol=0)
    quat, pos = _root(g["in/data"])
    np.testing.assert_allclose(quat, g["out/root_rot_quat"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(pos, g["out/root_pos"], atol=1e-5, rtol=0)


@pytest.mark.parametrize("clip", REAL_IDS)
def test_real_files(shared_data, clip):
    # Expected: new_joints/ID.npy, which HumanML3D computes as recover_from_ric(new_joint_vecs, 22)
    # in float32 (../shared/data/README.md).
    feats = np.load(shared_data / "humanml3d" / "new_joint_vecs" / f"{clip}.npy")
    joints = np.load(shared_data / "humanml3d" / "new_joints" / f"{clip}.npy")
    out = _recover(feats.astype(np.float32), HUMANML3D)
    assert out.shape == joints.shape
    assert np.abs(np.asarray(out) - joints).max() <= 1e-5


def test_batched_equals_per_clip_and_no_recompile():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(2, 3, 9, KIT.feature_dim)).astype(np.float32)
    f = jax.jit(recover_from_ric, static_argnums=1)
    batched = f(feats, 21)
    single = f(feats[1, 2], 21)
    np.testing.assert_allclose(batched[1, 2], single, atol=1e-6)
    before = f._cache_size()
    f(feats + 1.0, 21)
    assert f._cache_size() == before


def test_root_is_joint_zero_and_height_is_channel_3():
    rng = np.random.default_rng(1)
    feats = jnp.asarray(rng.normal(size=(7, HUMANML3D.feature_dim)).astype(np.float32))
    joints = _recover(feats, 22)
    _, pos = _root(feats)
    np.testing.assert_array_equal(joints[:, 0], pos)
    np.testing.assert_array_equal(pos[:, 1], feats[:, 3])
    # Frame 0 has no rotation and sits at the origin in x/z: joints = root + ric offsets.
    ric = feats[0, 4:67].reshape(21, 3)
    np.testing.assert_allclose(joints[0, 1:, 0], ric[:, 0], atol=1e-6)
    np.testing.assert_allclose(joints[0, 1:, 2], ric[:, 2], atol=1e-6)


def test_feature_slices_partition_the_features():
    for skel in (HUMANML3D, KIT):
        s = feature_slices(skel.joints_num)
        covered = np.concatenate([np.arange(skel.feature_dim)[v] for v in s.values()])
        np.testing.assert_array_equal(covered, np.arange(skel.feature_dim))
    s = feature_slices(22)
    assert (s["ric"].start, s["ric"].stop, s["rot"].stop, s["vel"].stop) == (4, 67, 193, 259)
    assert s["contacts"] == slice(259, 263)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_input_messages():
    with pytest.raises(ValueError, match=r"features: expected shape \[\.\.\., T, 263\]"):
        recover_from_ric(np.zeros((5, 251), np.float32), 22)
    with pytest.raises(ValueError, match="joints_num"):
        recover_from_ric(np.zeros((5, 263), np.float32), 1)
    with pytest.raises(ValueError, match="features"):
        recover_root_rot_pos(np.zeros((5,), np.float32))


def test_gradients_float64():
    # The KCB differentiates through recover_from_ric.
    from jax.test_util import check_grads

    with jax.enable_x64(True):
        feats = jnp.asarray(np.random.default_rng(2).normal(size=(3, KIT.feature_dim)) * 0.3)
        check_grads(jax.jit(lambda f: recover_from_ric(f, KIT)), (feats,), order=1, modes=["rev"])


@pytest.mark.parametrize("clip", ("M010968",))
def test_recover_from_rot_agrees_with_ric_on_real_files(shared_data, clip):
    # The cont6d rotations + reference offsets rebuild the same joints as the ric positions.
    feats = np.load(shared_data / "humanml3d" / "new_joint_vecs" / f"{clip}.npy")
    feats = feats.astype(np.float32)
    by_rot = jax.jit(recover_from_rot, static_argnums=1)(feats, HUMANML3D)
    np.testing.assert_allclose(by_rot, _recover(feats, 22), atol=1e-5)


def test_recover_from_rot_needs_offsets_for_kit():
    with pytest.raises(ValueError, match="offsets: skeleton 'kit' has no reference offsets"):
        recover_from_rot(np.zeros((3, KIT.feature_dim), np.float32), KIT)
