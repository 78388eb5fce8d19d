"""The body model in JAX on a synthetic SMPL-layout model: rest pose, skinning, blend shapes,
and clear errors for a missing or malformed model file."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.motion.body_model import body_forward, load_body_model, rest_joints, rodrigues
from tests.motion._synthetic_body import rest_skeleton, write_synthetic_body


def test_zero_pose_is_the_shaped_template(tmp_path):
    model = load_body_model(write_synthetic_body(tmp_path / "b.npz"))
    assert model.num_joints == 24 and model.parents[:4] == (-1, 0, 0, 0)
    np.testing.assert_allclose(np.asarray(rest_joints(model, np.zeros(10))), rest_skeleton(),
                               atol=1e-5)
    betas = np.linspace(-1, 1, 10)
    verts, joints = body_forward(model, betas, np.zeros((2, 24, 3)), np.ones((2, 3)))
    with np.load(tmp_path / "b.npz") as f:
        shaped = f["v_template"] + np.einsum("vcb,b->vc", f["shapedirs"], betas)
    np.testing.assert_allclose(np.asarray(verts[0]), shaped + 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(joints[1]), np.asarray(rest_joints(model, betas)) + 1.0,
                               atol=1e-5)


def test_a_rotated_root_turns_the_whole_body(tmp_path):
    model = load_body_model(write_synthetic_body(tmp_path / "b.npz"))
    with np.load(tmp_path / "b.npz") as f:
        posedirs_zero = dict(f)
    posedirs_zero["posedirs"] = np.zeros_like(posedirs_zero["posedirs"])
    np.savez(tmp_path / "flat.npz", **posedirs_zero)
    flat = load_body_model(tmp_path / "flat.npz")
    pose = np.zeros((1, 24, 3))
    pose[0, 0] = (0.0, np.pi / 2, 0.0)
    verts, _ = body_forward(flat, np.zeros(10), pose, np.zeros((1, 3)))
    rot = np.asarray(rodrigues(np.asarray(pose[0, 0], np.float32)))
    base = np.asarray(posedirs_zero["v_template"])
    root = rest_skeleton()[0]
    np.testing.assert_allclose(np.asarray(verts[0]), (base - root) @ rot.T + root, atol=1e-5)
    # Pose blend shapes move the vertices of the real-layout model away from pure skinning.
    bent, _ = body_forward(model, np.zeros(10), pose + 0.3, np.zeros((1, 3)))
    flat_bent, _ = body_forward(flat, np.zeros(10), pose + 0.3, np.zeros((1, 3)))
    assert np.abs(np.asarray(bent) - np.asarray(flat_bent)).max() > 1e-3


def test_missing_or_malformed_model_files_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_body_model(tmp_path / "none.npz")
    with pytest.raises(ValueError, match="needs chumpy"):
        load_body_model(tmp_path / "SMPL_NEUTRAL.pkl")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz: not a"):
        load_body_model(tmp_path / "junk.npz")
    path = write_synthetic_body(tmp_path / "b.npz")
    with np.load(path) as f:
        arrays = dict(f)
    del arrays["weights"]
    np.savez(tmp_path / "noweights.npz", **arrays)
    with pytest.raises(ValueError, match=r"missing arrays \['weights'\]"):
        load_body_model(tmp_path / "noweights.npz")
    with np.load(path) as f:
        arrays = dict(f)
    arrays["posedirs"] = arrays["posedirs"][..., :100]
    np.savez(tmp_path / "badpose.npz", **arrays)
    with pytest.raises(ValueError, match=r"posedirs has shape .* expected \[288, 3, 207\]"):
        load_body_model(tmp_path / "badpose.npz")
    arrays["posedirs"] = np.array([{"a": 1}], dtype=object)
    np.savez(tmp_path / "pickled.npz", **arrays)
    with pytest.raises(ValueError, match="not a numbers-only .npz"):
        load_body_model(tmp_path / "pickled.npz")
