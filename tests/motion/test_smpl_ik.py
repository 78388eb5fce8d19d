"""SMPL parameters from joints: the analytic IK reproduces real HumanML3D joints and a synthetic
SMPL-layout body's joints; the optax fit lowers an error; betas fitted to bone lengths."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.motion.body_model import body_forward, fit_betas, load_body_model, rest_joints
from tcat2m_jax.motion.rest_pose import fit_bone_lengths
from tcat2m_jax.motion.skeleton import HUMANML3D
from tcat2m_jax.motion.smpl_ik import refine_fit, smpl_from_joints, smpl_joints
from tests.motion._synthetic_body import write_synthetic_body


@pytest.fixture(scope="module")
def body(tmp_path_factory):
    return load_body_model(write_synthetic_body(tmp_path_factory.mktemp("body") / "smpl.npz"))


def test_ik_reproduces_real_humanml3d_joints(shared_data):
    for clip in ("000000", "012314", "M010968"):
        joints = np.load(shared_data / "humanml3d" / "new_joints" / f"{clip}.npy")[:196]
        fit = smpl_from_joints(joints)
        assert fit.poses.shape == (len(joints), 24, 3) and fit.trans.shape == (len(joints), 3)
        err = np.linalg.norm(smpl_joints(fit) - joints, axis=-1)
        assert err.mean() < 1e-5 and err.max() < 1e-4, (clip, err.mean(), err.max())
        assert np.abs(fit.poses[:, 22:]).max() == 0.0


def test_ik_drives_a_synthetic_smpl_body_onto_its_joints(body):
    rng = np.random.default_rng(0)
    betas = rng.normal(0.0, 1.0, 10)
    poses = rng.normal(0.0, 0.35, (12, 24, 3))
    trans = rng.normal(0.0, 0.5, (12, 3))
    _, joints = body_forward(body, betas, poses, trans)
    joints = np.asarray(joints, np.float64)[:, :22]
    fit = smpl_from_joints(joints, np.asarray(rest_joints(body, betas)))
    _, again = body_forward(body, betas, fit.poses, fit.trans)
    err = np.linalg.norm(np.asarray(again)[:, :22] - joints, axis=-1)
    assert err.mean() < 1e-5 and err.max() < 1e-4, (err.mean(), err.max())
    # The hips, knees and shoulders get the twist their next bend fixes: the knee and elbow
    # rotations bend the next bone within the rest bending plane (x for legs).
    est_betas = fit_betas(body, fit_bone_lengths(joints, HUMANML3D))
    true_len = fit_bone_lengths(joints, HUMANML3D)
    rest = np.asarray(rest_joints(body, est_betas))
    parents = np.maximum(np.asarray(HUMANML3D.parents), 0)
    got_len = np.linalg.norm(rest[:22] - rest[parents], axis=-1)
    assert np.abs(got_len - true_len)[1:].mean() < 0.002


def test_optax_fit_lowers_the_joint_error(shared_data):
    joints = np.load(shared_data / "humanml3d" / "new_joints" / "012314.npy")[:64]
    fit = smpl_from_joints(joints)
    noisy = fit._replace(poses=fit.poses + np.random.default_rng(1).normal(0, 0.05,
                                                                         fit.poses.shape))
    before = np.linalg.norm(smpl_joints(noisy) - joints, axis=-1).mean()
    after = np.linalg.norm(smpl_joints(refine_fit(noisy, joints, steps=30)) - joints,
                           axis=-1).mean()
    assert after < 0.5 * before, (before, after)


def test_bad_joints_give_clear_errors():
    with pytest.raises(ValueError, match=r"joints: expected HumanML3D joints \[T, 22, 3\]"):
        smpl_from_joints(np.zeros((5, 21, 3)))
    with pytest.raises(ValueError, match="NaN"):
        smpl_from_joints(np.full((5, 22, 3), np.nan))
