"""kernels.conv.conv1d: values and gradients equal lax.conv_general_dilated's; the nnx wrapper."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from jax.test_util import check_grads

from tcat2m_jax.kernels.conv import conv1d
from tcat2m_jax.nn.conv import Conv1d
from tcat2m_jax.nn.conv import conv1d as conv1d_layer
from tests.kernels._conv_reference import conv_operands, reference_conv


def _plain(x, kernel, bias, stride, padding, dilation):
    return reference_conv(x, kernel, bias, stride=stride, padding=padding, dilation=dilation)


def _inputs(key, t, k, dtype=jnp.float64):
    return conv_operands(key, 3, t, k, dtype)


# (frames, kernel, stride, padding, dilation): unit-stride 'same' / dilated / asymmetric /
# unpadded convs, the blocked strided path (K a multiple of the stride, odd and even lengths),
# and strided cases that fall back to XLA's conv (K not a multiple, dilation, asymmetric pad).
# Dilated ones run per tap: (8, 3, 1, (9, 9), 9) has its side taps wholly in the padding, and
# in (1, 3, 1, (7, 3), 5) every tap of the one output frame reads padding (bias only).
CASES = [(9, 3, 1, (1, 1), 1), (9, 3, 1, (3, 3), 3), (12, 3, 1, (9, 9), 9), (8, 1, 1, (0, 0), 1),
         (8, 3, 1, (9, 9), 9), (1, 3, 1, (7, 3), 5), (16, 3, 1, (9, 9), 9), (6, 2, 1, (0, 3), 3),
         (8, 2, 1, (1, 0), 1), (8, 2, 1, (0, 1), 1), (10, 3, 1, (2, 0), 2), (7, 4, 1, (0, 0), 1),
         (16, 4, 2, (1, 1), 1), (15, 4, 2, (1, 1), 1), (9, 6, 3, (1, 1), 1), (12, 2, 2, (0, 0), 1),
         (11, 3, 2, (1, 1), 1), (12, 3, 2, (2, 2), 2), (12, 4, 2, (2, 1), 1)]


@pytest.mark.parametrize(("t", "k", "stride", "padding", "dilation"), CASES)
def test_values_and_gradients_equal_lax_conv(t, k, stride, padding, dilation):
    with jax.enable_x64(True):
        x, w, b = _inputs(jax.random.key(t * 100 + k * 10 + stride), t, k)

        def ours(x, w, b):
            return conv1d(x, w, b, stride=stride, padding=padding, dilation=dilation)

        def ref(x, w, b):
            return _plain(x, w, b, stride, padding, dilation)

        got = jax.jit(ours)(x, w, b)
        want = ref(x, w, b)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        ct = jax.random.normal(jax.random.key(7), want.shape, jnp.float64)

        def loss(fn):
            return lambda x, w, b: jnp.sum(jnp.tanh(fn(x, w, b)) * ct)

        g_ours = jax.jit(jax.grad(loss(ours), argnums=(0, 1, 2)))(x, w, b)
        g_ref = jax.grad(loss(ref), argnums=(0, 1, 2))(x, w, b)
        for a, r in zip(g_ours, g_ref, strict=True):
            np.testing.assert_allclose(a, r, rtol=1e-11, atol=1e-11)


def test_check_grads_second_order_and_no_bias():
    with jax.enable_x64(True):
        x, w, _ = _inputs(jax.random.key(3), 10, 3)
        check_grads(lambda x, w: conv1d(x, w, padding=(3, 3), dilation=3), (x, w), order=2,
                    modes=("rev",))
        x, w, _ = _inputs(jax.random.key(4), 12, 4)
        check_grads(lambda x, w: conv1d(x, w, stride=2, padding=(1, 1)), (x, w), order=2,
                    modes=("rev",))


def test_float32_matches_at_rounding_level_and_backward_has_no_kernel_flip():
    x, w, b = _inputs(jax.random.key(5), 32, 3, jnp.float32)
    x = jnp.tile(x, (1, 1, 20))
    w = jax.random.normal(jax.random.key(6), (3, 100, 64), jnp.float32) * 0.1

    def loss(fn):
        return lambda x, w: jnp.sum(fn(x, w) ** 2)

    def ours(x, w):
        return conv1d(x, w, padding=(1, 1))

    def ref(x, w):
        return _plain(x, w, None, 1, (1, 1), 1)

    np.testing.assert_allclose(jax.jit(ours)(x, w), ref(x, w), rtol=1e-5, atol=1e-5)
    grad = jax.jit(jax.grad(loss(ours), argnums=(0, 1)))
    for a, r in zip(grad(x, w), jax.grad(loss(ref), argnums=(0, 1))(x, w), strict=True):
        np.testing.assert_allclose(a, r, rtol=2e-4, atol=2e-3)
    # The point of the op: no reversed copy of the kernel [3, 100, 64] in the compiled backward.
    hlo = grad.lower(x, w).compile().as_text()
    kernel_reverses = [line for line in hlo.splitlines()
                       if " reverse(" in line and "[3,100,64]" in line.split("=")[1][:40]]
    assert kernel_reverses == []


def test_one_by_one_conv_is_a_dense_map_in_values_gradients_and_compiled_form():
    x = jax.random.normal(jax.random.key(11), (4, 12, 24), jnp.float32)
    w = jax.random.normal(jax.random.key(12), (1, 24, 16), jnp.float32) * 0.2
    b = jax.random.normal(jax.random.key(13), (16,), jnp.float32)

    def loss(fn):
        return lambda x, w, b: jnp.sum(jnp.sin(fn(x, w, b)))

    def ours(x, w, b):
        return conv1d(x, w, b, dilation=3)  # dilation does not matter with one tap

    def ref(x, w, b):
        return _plain(x, w, b, 1, (0, 0), 1)

    np.testing.assert_allclose(jax.jit(ours)(x, w, b), ref(x, w, b), rtol=1e-5, atol=1e-5)
    grad = jax.jit(jax.grad(loss(ours), argnums=(0, 1, 2)))
    for a, r in zip(grad(x, w, b), jax.grad(loss(ref), argnums=(0, 1, 2))(x, w, b), strict=True):
        assert a.shape == r.shape
        np.testing.assert_allclose(a, r, rtol=1e-4, atol=1e-4)
    # Forward and backward are dots: no convolution (whose kernel gradient reads the
    # activations transposed) is left in the compiled program.
    hlo = grad.lower(x, w, b).compile().as_text()
    assert " convolution(" not in hlo
    assert " dot(" in hlo or "dot_general" in hlo or "ynn" in hlo


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_arguments_raise():
    x = jnp.zeros((2, 8, 5))
    with pytest.raises(ValueError, match=r"x \[B, T, I\] and kernel \[K, I, O\]"):
        conv1d(x, jnp.zeros((3, 4, 4)))
    with pytest.raises(ValueError, match=r"x \[B, T, I\]"):
        conv1d(jnp.zeros((8, 5)), jnp.zeros((3, 5, 4)))
    with pytest.raises(ValueError, match="stride >= 1"):
        conv1d(x, jnp.zeros((3, 5, 4)), stride=0)
    with pytest.raises(ValueError, match="padding >= 0"):
        conv1d(x, jnp.zeros((3, 5, 4)), padding=(-1, 1))
    with pytest.raises(ValueError, match="fewer than the kernel's span"):
        conv1d(jnp.zeros((2, 2, 5)), jnp.zeros((3, 5, 4)), dilation=2)


def test_layer_matches_nnx_conv_in_values_parameters_and_gradients():
    x = jax.random.normal(jax.random.key(8), (2, 16, 6), jnp.float32)
    for kwargs in ({"padding": 3, "dilation": 3}, {"stride": 2, "padding": 1}):
        kernel = 4 if "stride" in kwargs else 3
        ours = conv1d_layer(6, 7, kernel, rngs=nnx.Rngs(0), **kwargs)
        assert isinstance(ours, Conv1d) and isinstance(ours, nnx.Conv)
        plain = nnx.Conv(6, 7, kernel, strides=kwargs.get("stride", 1),
                         padding=[(kwargs["padding"],) * 2],
                         kernel_dilation=kwargs.get("dilation", 1), rngs=nnx.Rngs(1))
        nnx.update(plain, nnx.state(ours))
        assert jax.tree.structure(nnx.state(ours)) == jax.tree.structure(nnx.state(plain))
        np.testing.assert_allclose(ours(x), nnx.Conv.__call__(plain, x), rtol=1e-5, atol=1e-5)

        def loss(m):
            return jnp.sum(jnp.sin(m(x)))

        g_ours = nnx.grad(loss)(ours)
        g_plain = nnx.grad(lambda m: jnp.sum(jnp.sin(nnx.Conv.__call__(m, x))))(plain)
        for a, r in zip(jax.tree.leaves(g_ours), jax.tree.leaves(g_plain), strict=True):
            np.testing.assert_allclose(a, r, rtol=1e-4, atol=1e-5)


def test_layer_falls_back_to_nnx_conv_outside_the_op():
    layer = Conv1d(4, 3, 3, padding="SAME", rngs=nnx.Rngs(0))
    x = jax.random.normal(jax.random.key(9), (2, 5, 4))
    np.testing.assert_allclose(layer(x), nnx.Conv.__call__(layer, x), rtol=1e-6, atol=1e-6)
    unbatched = jax.random.normal(jax.random.key(10), (5, 4))
    assert layer(unbatched).shape == (5, 3)
    int_padded = Conv1d(4, 3, 3, padding=1, rngs=nnx.Rngs(0))
    np.testing.assert_allclose(int_padded(x), nnx.Conv.__call__(int_padded, x), rtol=1e-6,
                               atol=1e-6)
