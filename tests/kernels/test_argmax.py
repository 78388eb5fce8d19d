"""kernels.argmax: argmax over the last axis as max + min-of-iota, identical to jnp.argmax."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.kernels.argmax import argmax_last


@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 4, 513), (512, 512)])
def test_equals_jnp_argmax_on_random_values(shape):
    x = jax.random.normal(jax.random.key(len(shape)), shape)
    got = jax.jit(argmax_last)(x)
    assert got.dtype == jnp.int32 and got.shape == shape[:-1]
    np.testing.assert_array_equal(got, jnp.argmax(x, axis=-1))


def test_ties_infinities_and_nans_follow_jnp_argmax():
    nan, inf = jnp.nan, jnp.inf
    x = jnp.asarray([
        [1.0, 3.0, 3.0, 0.0],        # tie: first index
        [-inf, -inf, -inf, -inf],    # all -inf: index 0
        [0.0, inf, 2.0, inf],        # +inf tie
        [1.0, nan, 5.0, nan],        # first NaN wins
        [nan, 1.0, 2.0, 3.0],
        [2.0, 2.0, 2.0, 2.0],
    ])
    np.testing.assert_array_equal(jax.jit(argmax_last)(x), jnp.argmax(x, axis=-1))
    np.testing.assert_array_equal(argmax_last(x), [1, 0, 1, 1, 0, 0])


def test_integer_input():
    x = jnp.asarray([[3, 9, 9], [1, 0, -2]], jnp.int32)
    np.testing.assert_array_equal(argmax_last(x), [1, 0])


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_shape():
    with pytest.raises(ValueError, match="expected \\[..., K\\]"):
        argmax_last(jnp.zeros(()))
    with pytest.raises(ValueError, match="K >= 1"):
        argmax_last(jnp.zeros((3, 0)))
