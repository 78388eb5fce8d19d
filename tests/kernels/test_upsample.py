"""kernels.upsample: nearest upsampling + 'same' conv computed on the frames before repeating."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.kernels.upsample import upsample_conv
from tests.kernels._conv_reference import conv_operands, reference_conv


def _plain(x, kernel, bias, factor, padding):
    return reference_conv(jnp.repeat(x, factor, axis=1), kernel, bias, padding=(padding, padding))


def _inputs(key, t, k, dtype=jnp.float64):
    return conv_operands(key, 2, t, k, dtype)


@pytest.mark.parametrize(("factor", "kernel", "padding"),
                         [(2, 3, 1), (3, 3, 1), (2, 5, 2), (4, 3, 1), (1, 3, 1), (2, 1, 0)])
def test_equals_repeat_then_conv(factor, kernel, padding):
    with jax.enable_x64(True):
        x, w, b = _inputs(jax.random.key(factor * 10 + kernel), 7, kernel)
        f = jax.jit(upsample_conv, static_argnames=("factor", "padding"))
        got = f(x, w, b, factor=factor, padding=padding)
        assert got.shape == (2, 7 * factor, 4)
        np.testing.assert_allclose(got, _plain(x, w, b, factor, padding), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f(x, w, None, factor=factor, padding=padding),
                                   _plain(x, w, None, factor, padding), rtol=1e-12, atol=1e-12)


def test_gradients_equal_the_plain_expression_and_check_grads():
    with jax.enable_x64(True):
        x, w, b = _inputs(jax.random.key(1), 6, 3)
        ct = jax.random.normal(jax.random.key(2), (2, 12, 4), jnp.float64)

        def loss(fn):
            return lambda x, w, b: jnp.sum(jnp.sin(fn(x, w, b)) * ct)

        ours = jax.jit(jax.grad(loss(lambda x, w, b: upsample_conv(x, w, b, factor=2, padding=1)),
                                argnums=(0, 1, 2)))(x, w, b)
        ref = jax.grad(loss(lambda x, w, b: _plain(x, w, b, 2, 1)), argnums=(0, 1, 2))(x, w, b)
        for a, r in zip(ours, ref, strict=True):
            np.testing.assert_allclose(a, r, rtol=1e-12, atol=1e-12)
        check_grads(lambda x, w, b: upsample_conv(x, w, b, factor=2, padding=1), (x, w, b),
                    order=2, modes=("rev",))


def test_float32_matches_at_rounding_level():
    x, w, b = _inputs(jax.random.key(3), 16, 3, jnp.float32)
    got = jax.jit(upsample_conv, static_argnames=("factor", "padding"))(x, w, b, factor=2,
                                                                        padding=1)
    np.testing.assert_allclose(got, _plain(x, w, b, 2, 1), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("x_shape", "k_shape", "factor", "padding", "match"), [
    ((2, 7), (3, 5, 4), 2, 1, "expected x"),
    ((2, 7, 6), (3, 5, 4), 2, 1, "expected x"),
    ((2, 7, 5), (3, 5, 4), 2, 0, "kernel size 2 \\* padding"),
    ((2, 7, 5), (4, 5, 4), 2, 1, "kernel size 2 \\* padding"),
    ((2, 7, 5), (3, 5, 4), 0, 1, "factor >= 1"),
])
@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_shapes_raise(x_shape, k_shape, factor, padding, match):
    with pytest.raises(ValueError, match=match):
        upsample_conv(jnp.zeros(x_shape), jnp.zeros(k_shape), None, factor=factor,
                      padding=padding)
