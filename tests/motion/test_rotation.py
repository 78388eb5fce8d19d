"""Quaternion / rotation-matrix / cont6d helpers: invariants, float64 gradient checks, errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.motion import (
    cont6d_to_matrix,
    cont6d_to_quaternion,
    matrix_to_cont6d,
    matrix_to_quaternion,
    qbetween,
    qfix,
    qinv,
    qmul,
    qnormalize,
    qrot,
    quat_from_axis_angle,
    quat_identity,
    quat_y,
    quaternion_to_cont6d,
    quaternion_to_matrix,
)


def _quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _vecs(n, seed=1):
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)


def test_qmul_composes_rotations_and_qinv_inverts():
    q, r, v = _quats(16), _quats(16, 2), _vecs(16)
    both = jax.jit(lambda q, r, v: qrot(qmul(q, r), v))(q, r, v)
    np.testing.assert_allclose(both, qrot(q, qrot(r, v)), atol=1e-5)
    np.testing.assert_allclose(qmul(q, qinv(q)), quat_identity((16,)), atol=1e-6)
    np.testing.assert_allclose(qrot(qinv(q), qrot(q, v)), v, atol=1e-5)


def test_qrot_matches_matrix_and_preserves_length():
    q, v = _quats(16), _vecs(16)
    rotated = jax.jit(qrot)(q, v)
    mat = jax.jit(quaternion_to_matrix)(q)
    np.testing.assert_allclose(rotated, jnp.einsum("nij,nj->ni", mat, v), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(rotated, axis=-1), np.linalg.norm(v, axis=-1),
                               rtol=1e-5)
    np.testing.assert_allclose(jnp.einsum("nji,njk->nik", mat, mat), np.broadcast_to(np.eye(3),
                               (16, 3, 3)), atol=1e-5)


def test_known_rotation_about_y():
    # +90 degrees about y takes +z to +x (right-handed).
    q = quat_y(jnp.asarray(np.pi / 2, jnp.float32))
    np.testing.assert_allclose(qrot(q, jnp.asarray([0.0, 0.0, 1.0])), [1.0, 0.0, 0.0], atol=1e-6)
    axis = jnp.asarray([0.0, 1.0, 0.0])
    np.testing.assert_allclose(quat_from_axis_angle(axis, jnp.asarray(np.pi / 2)), q, atol=1e-7)


def test_matrix_quaternion_round_trip_including_near_pi():
    q = _quats(64)
    q = np.where(q[:, :1] < 0, -q, q)
    # Rotations by ~pi (w ~ 0) exercise the non-w pivots.
    q[:3] = np.asarray([[0, 1, 0, 0], [0, 0, 1, 0], [1e-4, 0, 0, 1]], np.float32)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    back = jax.jit(matrix_to_quaternion)(quaternion_to_matrix(q))
    np.testing.assert_allclose(back, q, atol=1e-5)


@jax.jit
def _cont6d_round_trip(q):
    mat = quaternion_to_matrix(q)
    c = quaternion_to_cont6d(q)
    # Gram-Schmidt ignores scale and the part of the second column along the first.
    noisy = jnp.concatenate([2.0 * c[:, :3], c[:, 3:] + 0.3 * c[:, :3]], axis=-1)
    return mat, c, matrix_to_cont6d(mat), cont6d_to_matrix(c), cont6d_to_matrix(noisy), (
        cont6d_to_quaternion(c))


def test_cont6d_round_trip():
    q = _quats(32)
    mat, c, c_from_mat, mat_back, mat_noisy, q_back = _cont6d_round_trip(q)
    np.testing.assert_allclose(c, c_from_mat, atol=1e-6)
    np.testing.assert_allclose(c, np.concatenate([mat[..., 0], mat[..., 1]], -1), atol=0)
    np.testing.assert_allclose(mat_back, mat, atol=1e-5)
    np.testing.assert_allclose(mat_noisy, mat, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(q_back * q, -1)), 1.0, atol=1e-5)


def test_qbetween():
    u, v = _vecs(16), _vecs(16, 3)
    q = jax.jit(qbetween)(u, v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    unit = lambda x: x / np.linalg.norm(x, axis=-1, keepdims=True)
    np.testing.assert_allclose(unit(qrot(q, u)), unit(v), atol=1e-5)
    # Shortest arc: the rotation axis is perpendicular to both vectors.
    np.testing.assert_allclose(np.sum(q[:, 1:] * u, -1), 0.0, atol=1e-5)


def test_qfix_makes_sequence_continuous():
    # A smooth sequence (small increments: consecutive dots > 0) with random sign flips.
    t = np.linspace(0.0, 3.0, 10, dtype=np.float32)[:, None]
    axis = jnp.asarray(np.random.default_rng(4).normal(size=(1, 3, 3)).astype(np.float32))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    smooth = np.asarray(quat_from_axis_angle(axis, jnp.asarray(t * np.arange(1, 4))))  # [10, 3, 4]
    signs = np.where(np.random.default_rng(5).random((10, 3, 1)) < 0.5, -1.0, 1.0)
    flipped = (smooth * signs).astype(np.float32)
    fixed = np.asarray(jax.jit(qfix)(flipped))
    # Undoes the flips up to the sign of frame 0, which is kept.
    np.testing.assert_allclose(fixed, smooth * signs[:1], atol=1e-6)
    assert (np.sum(fixed[1:] * fixed[:-1], -1) > 0).all()


def test_gradients_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        q = jnp.asarray(rng.normal(size=(3, 4)))
        v = jnp.asarray(rng.normal(size=(3, 3)))
        c = jnp.asarray(rng.normal(size=(3, 6)))
        check_grads(jax.jit(lambda q, v: qrot(qnormalize(q), v)), (q, v), order=1, modes=["rev"])
        check_grads(jax.jit(qmul), (q, v[:, :1] * q), order=1, modes=["rev"])
        check_grads(jax.jit(cont6d_to_matrix), (c,), order=1, modes=["rev"])
        check_grads(jax.jit(quaternion_to_matrix), (q,), order=1, modes=["rev"])


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match=r"q: expected shape \[\.\.\., 4\], got \(5, 3\)"):
        qmul(np.zeros((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match=r"v: expected shape \[\.\.\., 3\]"):
        qrot(np.zeros((5, 4)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match=r"matrix: expected shape \[\.\.\., 3, 3\]"):
        matrix_to_quaternion(np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"cont6d: expected shape \[\.\.\., 6\]"):
        cont6d_to_matrix(np.zeros((5, 9)))
    with pytest.raises(ValueError, match=r"q: expected shape \[T, \.\.\., 4\]"):
        qfix(np.zeros((4,)))
