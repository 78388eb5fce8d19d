"""The run-time shape checks are on: jaxtyping's import hook (pyproject.toml `addopts`,
`--jaxtyping-packages=...,beartype.beartype`) checks the jaxtyping-annotated signatures of
`tcat2m_jax.ops`, `tcat2m_jax.kernels` and `tcat2m_jax.motion` on every call under pytest.

Each call below is wrong only in its shapes. Unchecked, it raises something else (the
function's own ValueError, or JAX's rank-promotion error that tests/conftest.py turns on), so
each test fails when the hook is not installed: a run without the option
(`--jaxtyping-packages=`), or a package imported before the hook (the plugin installs the hook
before any conftest.py is loaded, and refuses to run when a listed package is already
imported)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import TypeCheckError

from tcat2m_jax.kernels.layer_norm import layer_norm
from tcat2m_jax.motion import quaternion
from tcat2m_jax.ops import masking


def test_ops_wrong_rank_raises():
    # lengths must be [B]; [B, 1] would broadcast to a [B, 1, N] mask unchecked.
    lengths = jnp.array([[2], [3]], jnp.int32)
    with pytest.raises(TypeCheckError):
        masking.lengths_to_mask(lengths, 4)


def test_ops_inconsistent_dimension_raises():
    # scores [B, N] and eligible [B, N] with different N: unchecked, the [2, 1] broadcasts.
    scores = jnp.zeros((2, 3), jnp.float32)
    eligible = jnp.ones((2, 1), bool)
    with pytest.raises(TypeCheckError):
        masking.lowest_k_mask(scores, jnp.array([1, 1], jnp.int32), eligible)


def test_ops_checked_under_jit_too():
    # Under jit the checker sees the tracers' shapes (at trace time).
    with pytest.raises(TypeCheckError):
        jax.jit(masking.lengths_to_mask, static_argnums=1)(jnp.array([[2], [3]], jnp.int32), 4)


def test_the_correct_call_passes():
    valid = masking.lengths_to_mask(jnp.array([2, 3], jnp.int32), 4)
    np.testing.assert_array_equal(np.asarray(valid).sum(1), [2, 3])


def test_kernels_wrong_dimension_raises():
    # scale and bias are [D] of x [..., D]; unchecked, layer_norm's own ValueError.
    with pytest.raises(TypeCheckError):
        layer_norm(jnp.zeros((2, 4)), jnp.ones((3,)), jnp.zeros((4,)), eps=1e-5)


def test_motion_wrong_dimension_raises():
    # Quaternions are [..., 4]; unchecked, qmul's own ValueError.
    with pytest.raises(TypeCheckError):
        quaternion.qmul(jnp.zeros((2, 4)), jnp.zeros((2, 3)))
