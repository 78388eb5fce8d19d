"""IK / FK / retargeting / smoothing / mirroring (tcat2m_jax.motion.kinematics)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.motion import (
    HUMANML3D,
    KIT,
    bone_offsets,
    facing_direction,
    forward_kinematics,
    forward_kinematics_cont6d,
    gaussian_smooth,
    inverse_kinematics,
    mirror_joints,
    qbetween,
    quat_identity,
    quaternion_to_cont6d,
    retarget,
    yaw_to_face_z,
)

# One jitted callable per function, shared by the tests (eager first calls compile op by op).
_fk = jax.jit(forward_kinematics, static_argnums=3)
_fk6 = jax.jit(lambda q, root, offsets, skeleton: forward_kinematics_cont6d(
    quaternion_to_cont6d(q), root, offsets, skeleton), static_argnums=3)
_ik = jax.jit(inverse_kinematics, static_argnums=1)
_facing = jax.jit(facing_direction, static_argnums=1, static_argnames="ik_convention")
_yaw = jax.jit(yaw_to_face_z)
_retarget = jax.jit(retarget, static_argnums=1)

KIT_OFFSETS = KIT.raw_offsets_array * np.linspace(50.0, 300.0, 21)[:, None]  # mm, arbitrary


def _random_clip(skeleton, offsets, t=4, seed=0):
    """[T, J, 3] joints by FK of random local rotations (small, so the pose stays human-like)."""
    rng = np.random.default_rng(seed)
    q = np.concatenate([np.ones((t, skeleton.joints_num, 1)),
                        0.4 * rng.normal(size=(t, skeleton.joints_num, 3))], -1)
    q = (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)
    root = rng.normal(size=(t, 3)).astype(np.float32)
    return _fk(q, root, offsets, skeleton)


@pytest.mark.parametrize("skeleton,offsets", [(HUMANML3D, HUMANML3D.reference_offsets),
                                              (KIT, KIT_OFFSETS)])
def test_fk_inverts_ik(skeleton, offsets):
    joints = _random_clip(skeleton, offsets)
    root_quat = _yaw(_facing(joints, skeleton))
    local = _ik(joints, skeleton, root_quat)
    np.testing.assert_allclose(local[:, 0], root_quat, atol=0)
    np.testing.assert_allclose(jnp.linalg.norm(local, axis=-1), 1.0, atol=1e-5)
    scale = np.abs(offsets).max()
    np.testing.assert_allclose(_fk(local, joints[:, 0], offsets, skeleton), joints,
                               atol=1e-5 * scale)
    np.testing.assert_allclose(_fk6(local, joints[:, 0], offsets, skeleton),
                               joints, atol=1e-5 * scale)


def test_rest_pose_faces_plus_z():
    # Identity rotations put every bone along its rest direction: left is +x, toes +z.
    rest = _fk(quat_identity((4, HUMANML3D.joints_num)), jnp.zeros((4, 3)),
               HUMANML3D.reference_offsets, HUMANML3D)
    np.testing.assert_allclose(_facing(rest, HUMANML3D)[0], [0.0, 0.0, 1.0], atol=1e-6)
    # HumanML3D's IK `across` (shoulders minus hips width) agrees here: shoulders are wider.
    np.testing.assert_allclose(_facing(rest, HUMANML3D, ik_convention=True)[0],
                               [0.0, 0.0, 1.0], atol=1e-6)


def test_retarget_equals_ik_then_fk_on_target():
    # HumanML3D's uniform_skeleton: IK, then FK with the target offsets from the scaled root.
    joints = _random_clip(HUMANML3D, bone_offsets(np.asarray(_random_clip(
        HUMANML3D, HUMANML3D.reference_offsets * 1.3)[0]), HUMANML3D), seed=1)
    out = _retarget(joints, HUMANML3D)
    root_quat = _yaw(_facing(joints, HUMANML3D))
    local = _ik(joints, HUMANML3D, root_quat)
    src = np.linalg.norm(bone_offsets(np.asarray(joints[0]), HUMANML3D), axis=-1)
    tgt = np.linalg.norm(HUMANML3D.reference_offsets, axis=-1)
    legs = list(HUMANML3D.leg_joints)
    scale = tgt[legs].sum() / src[legs].sum()
    expected = _fk(local, joints[:, 0] * scale, HUMANML3D.reference_offsets, HUMANML3D)
    np.testing.assert_allclose(out, expected, atol=1e-5)
    for frame in np.asarray(out):
        np.testing.assert_allclose(bone_offsets(frame, HUMANML3D), HUMANML3D.reference_offsets,
                                   atol=1e-5)


def test_retarget_without_reference_makes_bones_rigid():
    joints = np.asarray(_random_clip(KIT, KIT_OFFSETS, seed=2))
    stretched = joints * np.linspace(1.0, 1.2, len(joints))[:, None, None]
    out = _retarget(stretched.astype(np.float32), KIT)
    for frame in np.asarray(out):
        np.testing.assert_allclose(bone_offsets(frame, KIT), bone_offsets(stretched[0], KIT),
                                   rtol=1e-5, atol=1e-3)


def test_gaussian_smooth_matches_scipy():
    from scipy.ndimage import gaussian_filter1d

    x = np.random.default_rng(3).normal(size=(37, 3))
    with jax.enable_x64(True):
        out = jax.jit(gaussian_smooth, static_argnums=1)(jnp.asarray(x), 20.0)
        assert out.dtype == jnp.float64
        np.testing.assert_allclose(out, gaussian_filter1d(x, 20, axis=0, mode="nearest"),
                                   atol=1e-12)


def test_yaw_to_face_z():
    angles = np.linspace(-3.0, 3.0, 7, dtype=np.float32)
    forward = np.stack([np.sin(angles), np.zeros(7, np.float32), np.cos(angles)], -1)
    q = _yaw(forward)
    z = np.broadcast_to(np.asarray([0.0, 0.0, 1.0], np.float32), forward.shape)
    np.testing.assert_allclose(q, qbetween(forward, z), atol=1e-6)
    # Facing exactly -z: a half turn, not NaN.
    half_turn = yaw_to_face_z(np.asarray([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(jnp.abs(half_turn), [0.0, 0.0, 1.0, 0.0], atol=1e-7)


def test_mirror_joints():
    joints = _random_clip(HUMANML3D, HUMANML3D.reference_offsets, seed=4)
    mirrored = jax.jit(mirror_joints, static_argnums=1)(joints, HUMANML3D)
    np.testing.assert_array_equal(mirror_joints(mirrored, HUMANML3D), joints)
    np.testing.assert_array_equal(mirrored[:, 7, 0], -joints[:, 8, 0])  # l_ankle <- r_ankle
    np.testing.assert_array_equal(mirrored[:, 0, 1:], joints[:, 0, 1:])
    # Mirroring flips the facing direction's x.
    f, fm = _facing(joints, HUMANML3D), _facing(mirrored, HUMANML3D)
    np.testing.assert_allclose(fm, f * np.asarray([-1.0, 1.0, 1.0], np.float32)[None], atol=1e-6)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_errors():
    with pytest.raises(ValueError, match=r"joints: expected shape \[\.\.\., 22, 3\]"):
        mirror_joints(np.zeros((4, 21, 3)), HUMANML3D)
    with pytest.raises(ValueError, match=r"root_quat: expected shape \(4, 4\)"):
        inverse_kinematics(np.ones((4, 22, 3)), HUMANML3D, np.ones((4, 3)))
    with pytest.raises(ValueError, match=r"offsets: expected shape \[\.\.\., 21, 3\]"):
        forward_kinematics(np.ones((21, 4)), np.zeros(3), np.zeros((22, 3)), KIT)
    with pytest.raises(ValueError, match=r"target_offsets: expected shape \(22, 3\)"):
        retarget(np.ones((4, 22, 3)), HUMANML3D, np.zeros((21, 3)))
