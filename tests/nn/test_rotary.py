"""Rotary positions (`nn/rotary.py`, `transformer.rotary`): the contract that makes them relative.

The score between a rotated query at position m and a rotated key at position n depends on m - n
only; angle 0 is the identity (so the condition tokens, at angle 0, attend as without it); the
transformers with `rotary` on differ from the official ones only through it (same parameters),
and train (finite gradients under jit).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import TransformerConfig
from tcat2m_jax.nn.attention import MultiHeadAttention
from tcat2m_jax.nn.mask_transformer import MaskTransformer
from tcat2m_jax.nn.rotary import rotary_tables, rotate

TINY = TransformerConfig(latent_dim=32, num_layers=2, num_heads=2, ff_dim=64, dropout=0.0)


def _scores(q, k):
    return jnp.einsum("bhtd,bhsd->bhts", q, k)


def test_scores_depend_on_the_offset_only():
    q, k = jax.random.normal(jax.random.key(0), (2, 1, 2, 1, 16))
    q = jnp.broadcast_to(q, (1, 2, 7, 16))  # the same vector at every position
    k = jnp.broadcast_to(k, (1, 2, 7, 16))
    shift = 5
    here, there = rotary_tables(np.arange(7), 16), rotary_tables(np.arange(7) + shift, 16)
    a = _scores(rotate(q, here), rotate(k, here))
    b = _scores(rotate(q, there), rotate(k, there))
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # and it does depend on the offset: offsets 1 and 2 score differently
    assert abs(float(a[0, 0, 0, 1] - a[0, 0, 0, 2])) > 1e-3


def test_rotation_keeps_norms_and_angle_zero_is_the_identity():
    x = jax.random.normal(jax.random.key(1), (2, 3, 5, 8))
    y = rotate(x, rotary_tables(np.arange(5), 8))
    np.testing.assert_allclose(jnp.linalg.norm(y, axis=-1), jnp.linalg.norm(x, axis=-1),
                               rtol=1e-5)
    np.testing.assert_array_equal(rotate(x, rotary_tables(np.zeros(5), 8)), x)


def test_bad_tables_and_cross_attention_are_refused():
    with pytest.raises(ValueError, match="head dimension must be even"):
        rotary_tables(np.arange(3), 7)
    x = jnp.ones((1, 2, 4, 8))
    with pytest.raises(ValueError, match=r"expected \[N, Dh / 2\] = \(4, 4\)"):
        rotate(x, rotary_tables(np.arange(3), 8))
    attn = MultiHeadAttention(16, 2, rngs=nnx.Rngs(0))
    q, m = jnp.ones((1, 4, 16)), jnp.ones((1, 3, 16))
    with pytest.raises(ValueError, match="only for self-attention"):
        attn(q, m, m, rotary=rotary_tables(np.arange(4), 8))


def _logits(config, ids, cond, pad, *, seed=0):
    m = MaskTransformer(config, num_codes=16, code_dim=16, text_dim=8, rngs=nnx.Rngs(seed))
    m.eval()
    return m.logits(ids, cond, pad)


def test_mask_transformer_with_rotary_differs_only_through_it():
    ids = jax.random.randint(jax.random.key(2), (2, 9), 0, 16)
    cond = jax.random.normal(jax.random.key(3), (2, 8))
    pad = jnp.zeros((2, 9), bool).at[1, 6:].set(True)
    plain = _logits(TINY, ids, cond, pad)
    rotary = _logits(dataclasses.replace(TINY, rotary=True), ids, cond, pad)
    assert plain.shape == rotary.shape == (2, 9, 16)
    assert float(jnp.abs(plain - rotary).max()) > 1e-3  # the option is not a no-op
    # one token: every position is at angle 0, so the rotary model is the plain one
    one = (ids[:, :1], cond, pad[:, :1])
    np.testing.assert_allclose(_logits(dataclasses.replace(TINY, rotary=True), *one),
                               _logits(TINY, *one), rtol=1e-5, atol=1e-6)


def test_mask_transformer_with_rotary_trains_under_jit():
    config = dataclasses.replace(TINY, rotary=True)
    m = MaskTransformer(config, num_codes=16, code_dim=16, text_dim=8, rngs=nnx.Rngs(0))
    ids = jax.random.randint(jax.random.key(4), (2, 9), 0, 16)
    cond = jax.random.normal(jax.random.key(5), (2, 8))
    pad = jnp.zeros((2, 9), bool)

    @nnx.jit
    def grads(model):
        def loss(model):
            logits = model.logits(ids, cond, pad)
            return -jnp.mean(jnp.take_along_axis(jax.nn.log_softmax(logits), ids[..., None], -1))
        return nnx.grad(loss)(model)

    g = grads(m)
    leaves = jax.tree.leaves(nnx.state(g, nnx.Param))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert any(float(jnp.abs(x).max()) > 0 for x in leaves)
