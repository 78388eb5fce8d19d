"""kernels.linear: dense maps with re-oriented weight gradients, and nn.linear.Linear / LinearT."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from jax.test_util import check_grads

from tcat2m_jax.kernels.linear import linear, linear_t, row_contract
from tcat2m_jax.nn.linear import Linear, LinearT

# (in, out): wider output, wider input, square. The weight gradient takes the barrier path
# exactly when its output has more rows than columns.
SHAPES = [(3, 5), (6, 2), (4, 4)]


def _operands(i, o, key=0):
    ks = jax.random.split(jax.random.key(key), 4)
    x = jax.random.normal(ks[0], (2, 7, i), jnp.float64)
    kernel = jax.random.normal(ks[1], (i, o), jnp.float64)
    bias = jax.random.normal(ks[2], (o,), jnp.float64)
    cot = jax.random.normal(ks[3], (2, 7, o), jnp.float64)
    return x, kernel, bias, cot


@pytest.mark.parametrize("i,o", SHAPES)
@pytest.mark.parametrize("with_bias", [True, False])
def test_linear_value_and_vjp_match_plain_expression(i, o, with_bias):
    with jax.enable_x64(True):
        x, kernel, bias, cot = _operands(i, o)
        bias = bias if with_bias else None

        def plain(x, k, b):
            y = jnp.einsum("bti,io->bto", x, k)
            return y if b is None else y + b[None, None]

        got, got_vjp = jax.vjp(jax.jit(linear), x, kernel, bias)
        want, want_vjp = jax.vjp(plain, x, kernel, bias)
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
        for g, w in zip(jax.jit(got_vjp)(cot), want_vjp(cot), strict=True):
            if w is None:
                assert g is None
            else:
                assert g.shape == w.shape and g.dtype == w.dtype
                np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("i,o", SHAPES)
def test_linear_t_is_linear_of_the_transposed_weight(i, o):
    with jax.enable_x64(True):
        x, kernel, bias, cot = _operands(i, o, key=1)
        weight = kernel.T  # torch layout [out, in]
        np.testing.assert_allclose(jax.jit(linear_t)(x, weight, bias), linear(x, kernel, bias),
                                   rtol=1e-13, atol=1e-13)
        _, vjp_t = jax.vjp(linear_t, x, weight, bias)
        _, vjp = jax.vjp(linear, x, kernel, bias)
        (dx_t, dw_t, db_t), (dx, dk, db) = vjp_t(cot), vjp(cot)
        np.testing.assert_allclose(dx_t, dx, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dw_t, dk.T, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(db_t, db, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("i,o", SHAPES)
def test_check_grads_reverse_mode(i, o):
    with jax.enable_x64(True):
        x, kernel, bias, _ = _operands(i, o, key=2)
        loss = jax.jit(lambda x, k, b: jnp.sum(jnp.tanh(linear(x, k, b))))
        check_grads(loss, (x, kernel, bias), order=1, modes=("rev",))
        loss_t = jax.jit(lambda x, w, b: jnp.sum(jnp.tanh(linear_t(x, w, b))))
        check_grads(loss_t, (x, kernel.T, bias), order=1, modes=("rev",))


@pytest.mark.parametrize("p,q", [(5, 3), (3, 5), (4, 4)])
def test_row_contract(p, q):
    a = jax.random.normal(jax.random.key(3), (9, p))
    b = jax.random.normal(jax.random.key(4), (9, q))
    np.testing.assert_allclose(jax.jit(row_contract)(a, b), np.asarray(a).T @ np.asarray(b),
                               rtol=1e-5, atol=1e-5)
    text = jax.jit(row_contract).lower(a, b).as_text()
    assert ("optimization_barrier" in text) == (p > q)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_row_contract_rejects_different_rows():
    with pytest.raises(ValueError, match="same rows"):
        row_contract(jnp.ones((3, 2)), jnp.ones((4, 2)))


def test_module_matches_nnx_linear_and_keeps_its_parameters():
    ours = Linear(6, 3, rngs=nnx.Rngs(0))
    ref = nnx.Linear(6, 3, rngs=nnx.Rngs(0))
    assert jax.tree.map(jnp.shape, nnx.state(ours)) == jax.tree.map(jnp.shape, nnx.state(ref))
    x = jax.random.normal(jax.random.key(5), (4, 6))
    np.testing.assert_allclose(ours(x), ref(x), rtol=1e-6, atol=1e-6)

    def loss(model, x):
        return jnp.sum(model(x) ** 2)

    g_ours = nnx.grad(loss)(ours, x)
    g_ref = nnx.grad(loss)(ref, x)
    for a, b in zip(jax.tree.leaves(g_ours), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_module_falls_back_for_non_default_settings_and_checks_inputs():
    half = Linear(4, 2, dtype=jnp.float16, rngs=nnx.Rngs(0))
    assert half(jnp.ones((3, 4))).dtype == jnp.float16
    with pytest.raises(ValueError, match=r"expected inputs \[\.\.\., 4\]"):
        Linear(4, 2, rngs=nnx.Rngs(0))(jnp.ones((3, 5)))


@pytest.mark.parametrize("use_bias", [True, False])
def test_linear_t_module_is_linear_with_the_weight_transposed(use_bias):
    ref = Linear(6, 3, use_bias=use_bias, rngs=nnx.Rngs(0))
    ours = LinearT(6, 3, use_bias=use_bias, rngs=nnx.Rngs(0))
    assert ours.weight[...].shape == (3, 6)  # torch layout [out, in]
    np.testing.assert_array_equal(ours.weight[...], ref.kernel[...].T)  # same initial values
    assert (ours.bias is None) == (not use_bias)
    x = jax.random.normal(jax.random.key(5), (2, 4, 6))
    np.testing.assert_allclose(ours(x), ref(x), rtol=1e-6, atol=1e-6)

    def loss(model, x):
        return jnp.sum(jnp.sin(model(x)))

    g_ours, g_ref = nnx.grad(loss)(ours, x), nnx.grad(loss)(ref, x)
    np.testing.assert_allclose(g_ours.weight[...], g_ref.kernel[...].T, rtol=1e-5, atol=1e-5)
    if use_bias:
        np.testing.assert_allclose(g_ours.bias[...], g_ref.bias[...], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"LinearT: expected inputs \[\.\.\., 6\]"):
        ours(jnp.ones((3, 5)))


def test_narrowing_linear_t_weight_gradient_needs_no_transpose():
    """The reason LinearT exists: a narrowing layer's weight gradient in the parameter's layout.

    A narrowing `Linear` (kernel [6, 2]) gets its gradient as the transpose of the fast dot's
    output; `LinearT` (weight [2, 6]) gets the dot's output itself.
    """
    x = jnp.ones((8, 6))

    def grad_hlo(module):
        graphdef, params = nnx.split(module)

        def loss(p):
            return jnp.sum(nnx.merge(graphdef, p)(x) ** 2)

        return jax.jit(jax.grad(loss)).lower(params).compile().as_text()

    def has_transpose(hlo):  # an HLO transpose instruction, not the jvp "transpose" metadata
        return re.search(r" transpose\(%", hlo) is not None

    assert has_transpose(grad_hlo(Linear(6, 2, use_bias=False, rngs=nnx.Rngs(0))))
    assert not has_transpose(grad_hlo(LinearT(6, 2, use_bias=False, rngs=nnx.Rngs(0))))
