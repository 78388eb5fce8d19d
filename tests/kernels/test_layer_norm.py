"""kernels.layer_norm and nn.layer_norm.LayerNorm: the closed-form backward against autodiff of the
plain expression, and the module against nnx.LayerNorm."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from jax.test_util import check_grads

from tcat2m_jax.kernels.layer_norm import layer_norm
from tcat2m_jax.nn.layer_norm import LayerNorm


def _plain(x, scale, bias, eps):
    m = jnp.mean(x, axis=-1, keepdims=True)
    v = jnp.mean(jnp.square(x - m), axis=-1, keepdims=True)
    row = (1,) * (x.ndim - 1) + (-1,)
    return (x - m) / jnp.sqrt(v + eps) * scale.reshape(row) + bias.reshape(row)


def _inputs(shape, dtype=jnp.float64):
    k = jax.random.split(jax.random.key(sum(shape)), 4)
    return (jax.random.normal(k[0], shape, dtype) * 3 + 1,
            jax.random.normal(k[1], shape[-1:], dtype), jax.random.normal(k[2], shape[-1:], dtype),
            jax.random.normal(k[3], shape, dtype))


@pytest.mark.parametrize("shape", [(5, 8), (2, 3, 16), (7,)])
def test_values_and_gradients_equal_the_plain_expression(shape):
    with jax.enable_x64(True):
        x, s, b, ct = _inputs(shape)

        def loss(fn):
            return lambda x, s, b: jnp.sum(jnp.tanh(fn(x, s, b)) * ct)

        ours = jax.jit(lambda x, s, b: layer_norm(x, s, b, eps=1e-5))
        np.testing.assert_allclose(ours(x, s, b), _plain(x, s, b, 1e-5), rtol=1e-12, atol=1e-12)
        g = jax.jit(jax.grad(loss(lambda x, s, b: layer_norm(x, s, b, eps=1e-5)),
                             argnums=(0, 1, 2)))(x, s, b)
        r = jax.grad(loss(lambda x, s, b: _plain(x, s, b, 1e-5)), argnums=(0, 1, 2))(x, s, b)
        for a, e in zip(g, r, strict=True):
            np.testing.assert_allclose(a, e, rtol=1e-10, atol=1e-12)


def test_check_grads_second_order():
    with jax.enable_x64(True):
        x, s, b, _ = _inputs((3, 6))
        check_grads(lambda x, s, b: jnp.sin(layer_norm(x, s, b, eps=1e-12)), (x, s, b), order=2,
                    modes=("rev",))


def test_module_matches_nnx_layer_norm():
    x = jax.random.normal(jax.random.key(0), (4, 9, 32)) * 2 + 0.5
    for eps in (1e-5, 1e-12):
        ours = LayerNorm(32, epsilon=eps, use_fast_variance=False, rngs=nnx.Rngs(0))
        ref = nnx.LayerNorm(32, epsilon=eps, use_fast_variance=False, rngs=nnx.Rngs(0))
        ours.scale[...] = ref.scale[...] = jax.random.normal(jax.random.key(1), (32,))
        ours.bias[...] = ref.bias[...] = jax.random.normal(jax.random.key(2), (32,))
        assert jax.tree.structure(nnx.state(ours)) == jax.tree.structure(nnx.state(ref))
        np.testing.assert_allclose(ours(x), ref(x), rtol=1e-5, atol=1e-5)

        def grads(m):
            return nnx.grad(lambda m, x: jnp.sum(jnp.sin(m(x))), argnums=(0, 1))(m, x)

        for a, e in zip(jax.tree.leaves(grads(ours)), jax.tree.leaves(grads(ref)), strict=True):
            np.testing.assert_allclose(a, e, rtol=1e-4, atol=1e-5)


def test_module_falls_back_outside_the_plain_case():
    fast_var = LayerNorm(8, use_fast_variance=True, rngs=nnx.Rngs(0))
    no_bias = LayerNorm(8, use_bias=False, rngs=nnx.Rngs(0))
    x = jnp.arange(16.0).reshape(2, 8)
    for m in (fast_var, no_bias):
        assert not m._plain(x)
        assert m(x).shape == (2, 8)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="expected x \\[..., D\\] with scale and bias \\[D\\]"):
        layer_norm(jnp.zeros((2, 4)), jnp.ones(3), jnp.zeros(4), eps=1e-5)
