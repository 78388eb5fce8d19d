"""Attention layers against a hand-written numpy reference of torch's formulas.

Reference semantics: PyTorch 2.x docs of `nn.MultiheadAttention` (packed in_proj, scaled dot
product, bool mask True = blocked, key_padding_mask True = padded) and
`nn.TransformerEncoderLayer` / `nn.TransformerDecoderLayer` (post-norm x = norm(x + f(x)),
pre-norm x = x + f(norm(x))). The official-weight parity of the encoder layer is covered by the
`mtrans_text` golden fixture in tests/nn/test_mask_transformer.py.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax import kernels
from tcat2m_jax.kernels.attention import AffineMemory
from tcat2m_jax.nn.attention import (
    MultiHeadAttention,
    TransformerDecoderLayer,
    TransformerEncoderLayer,
    project_memory,
)

B, T, S, D, H = 2, 5, 4, 8, 2


def _np(x):
    return np.asarray(x, np.float64)


def ref_mha(m: MultiHeadAttention, q, k, v, allowed=None, bias=None):
    """numpy float64 reference; allowed [B, T, S] bool (True = may attend)."""
    w, bi = _np(m.in_proj_kernel[...]).T, _np(m.in_proj_bias[...])  # torch's [3D, D]
    d = w.shape[1]
    h = m.num_heads
    qp, kp, vp = (x @ w[i * d:(i + 1) * d].T + bi[i * d:(i + 1) * d]
                  for i, x in enumerate((_np(q), _np(k), _np(v))))

    def split(x):
        return x.reshape(x.shape[0], x.shape[1], h, d // h).transpose(0, 2, 1, 3)

    qh, kh, vh = split(qp), split(kp), split(vp)
    scores = qh @ kh.transpose(0, 1, 3, 2) / math.sqrt(d // h)
    if bias is not None:
        scores = scores + bias[:, None]
    if allowed is not None:
        scores = np.where(allowed[:, None], scores, -np.inf)
    scores = scores - scores.max(-1, keepdims=True)
    p = np.exp(scores)
    p = p / p.sum(-1, keepdims=True)
    out = (p @ vh).transpose(0, 2, 1, 3).reshape(q.shape[0], q.shape[1], d)
    return out @ _np(m.out_proj.kernel[...]) + _np(m.out_proj.bias[...]), p.mean(1)


def ref_ln(ln, x, eps):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * _np(ln.scale[...]) + _np(ln.bias[...])


def ref_ff(layer, x, activation):
    h = x @ _np(layer.linear1.kernel[...]) + _np(layer.linear1.bias[...])
    if activation == "relu":
        h = np.maximum(h, 0)
    else:
        from scipy.special import erf
        h = 0.5 * h * (1 + erf(h / math.sqrt(2)))
    return h @ _np(layer.linear2.weight[...]).T + _np(layer.linear2.bias[...])  # torch layout


def _inputs(seed=0):
    r = np.random.default_rng(seed)
    return (r.normal(size=(B, T, D)).astype(np.float32),
            r.normal(size=(B, S, D)).astype(np.float32))


def _perturb(module, seed=1):
    """Give every parameter random values (zero biases / unit scales would hide bugs)."""
    graphdef, params, rest = nnx.split(module, nnx.Param, ...)
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    leaves = [x + 0.3 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves, strict=True)]
    return nnx.merge(graphdef, jax.tree.unflatten(treedef, leaves), rest)


def test_mha_matches_reference_with_masks():
    m = _perturb(MultiHeadAttention(D, H, rngs=nnx.Rngs(0)))
    x, mem = _inputs()
    kpm = np.array([[False, False, True, True], [False, False, False, False]])
    am = np.zeros((T, S), bool)
    am[0, 1] = True
    out, w = jax.jit(lambda m, x, mem: m(x, mem, mem, key_padding_mask=jnp.asarray(kpm),
                                          attn_mask=jnp.asarray(am), return_weights=True))(
        m, x, mem)
    allowed = ~kpm[:, None, :] & ~am[None]
    ref, ref_w = ref_mha(m, x, mem, mem, allowed=allowed)
    np.testing.assert_allclose(out, ref, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(w, ref_w, atol=1e-6)
    assert np.all(np.asarray(w)[0, :, 2:] == 0)  # padded keys get exactly zero weight


def test_mha_float_mask_is_additive_and_batched_mask():
    m = _perturb(MultiHeadAttention(D, H, rngs=nnx.Rngs(1)))
    x, _ = _inputs(1)
    r = np.random.default_rng(3)
    fmask = r.normal(size=(B, T, T)).astype(np.float32)
    out = m(x, x, x, attn_mask=jnp.asarray(fmask))
    ref, _ = ref_mha(m, x, x, x, bias=_np(fmask))
    np.testing.assert_allclose(out, ref, atol=1e-5, rtol=1e-5)


def test_fully_blocked_row_is_finite():
    m = MultiHeadAttention(D, H, rngs=nnx.Rngs(0))
    x, mem = _inputs()
    out = m(x, mem, mem, key_padding_mask=jnp.ones((B, S), bool))
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("norm_first,activation", [(False, "gelu"), (True, "relu")])
def test_encoder_layer_matches_reference(norm_first, activation):
    eps = 1e-5
    layer = _perturb(TransformerEncoderLayer(D, H, ff_dim=16, dropout=0.2, activation=activation,
                                             layer_norm_eps=eps, norm_first=norm_first,
                                             rngs=nnx.Rngs(0)))
    layer.eval()
    x, _ = _inputs()
    kpm = np.array([[False] * 3 + [True] * 2, [False] * 5])
    out = jax.jit(lambda l, x: l(x, key_padding_mask=jnp.asarray(kpm)))(layer, x)
    allowed = np.broadcast_to(~kpm[:, None, :], (B, T, T))
    xs = _np(x)

    def sa(h):
        return ref_mha(layer.self_attn, h, h, h, allowed=allowed)[0]

    if norm_first:
        xs = xs + sa(ref_ln(layer.norm1, xs, eps))
        ref = xs + ref_ff(layer, ref_ln(layer.norm2, xs, eps), activation)
    else:
        xs = ref_ln(layer.norm1, xs + sa(xs), eps)
        ref = ref_ln(layer.norm2, xs + ref_ff(layer, xs, activation), eps)
    np.testing.assert_allclose(out, ref, atol=2e-5, rtol=2e-5)


@pytest.mark.parametrize("norm_first", [False, True])
def test_decoder_layer_matches_reference(norm_first):
    eps = 1e-6
    layer = _perturb(TransformerDecoderLayer(D, H, ff_dim=16, dropout=0.0, activation="relu",
                                             layer_norm_eps=eps, norm_first=norm_first,
                                             rngs=nnx.Rngs(0)))
    x, mem = _inputs(2)
    causal = np.triu(np.ones((T, T), bool), 1)  # True = blocked (torch bool meaning)
    mkpm = np.array([[False, True, False, False], [False] * 4])
    out = layer(x, mem, tgt_mask=jnp.asarray(causal),
                memory_key_padding_mask=jnp.asarray(mkpm))
    xs = _np(x)
    allowed_t = np.broadcast_to(~causal[None], (B, T, T))
    allowed_m = np.broadcast_to(~mkpm[:, None, :], (B, T, S))

    def sa(h):
        return ref_mha(layer.self_attn, h, h, h, allowed=allowed_t)[0]

    def ca(h):
        return ref_mha(layer.multihead_attn, h, mem, mem, allowed=allowed_m)[0]

    if norm_first:
        xs = xs + sa(ref_ln(layer.norm1, xs, eps))
        xs = xs + ca(ref_ln(layer.norm2, xs, eps))
        ref = xs + ref_ff(layer, ref_ln(layer.norm3, xs, eps), "relu")
    else:
        xs = ref_ln(layer.norm1, xs + sa(xs), eps)
        xs = ref_ln(layer.norm2, xs + ca(xs), eps)
        ref = ref_ln(layer.norm3, xs + ref_ff(layer, xs, "relu"), eps)
    np.testing.assert_allclose(out, ref, atol=2e-5, rtol=2e-5)


@pytest.mark.parametrize("norm_first", [False, True])
def test_decoder_memory_projection_is_folded_exactly(norm_first):
    """layer(x, AffineMemory(c, P)) == layer(x, P(c)): the fold only reassociates; a memory
    of the wrong width is refused."""
    layer = _perturb(TransformerDecoderLayer(D, H, ff_dim=16, dropout=0.0, norm_first=norm_first,
                                             rngs=nnx.Rngs(0)))
    proj = nnx.Linear(3, D, rngs=nnx.Rngs(1))
    c = jax.random.normal(jax.random.key(2), (B, S, 3))
    x, _ = _inputs(2)
    folded = jax.jit(lambda x, c: layer(x, _affine(proj, c)))(x, c)
    explicit = jax.jit(lambda x, c: layer(x, proj(c)))(x, c)
    np.testing.assert_allclose(folded, explicit, atol=2e-6, rtol=2e-6)
    with pytest.raises(ValueError, match="last dims embed_dim=8, got 8 and 3"):
        layer.multihead_attn(x, c, c)


def test_wide_memory_is_folded_into_the_key_value_weights():
    """C >= Dh: the projection folds into the key/value maps (no narrow heads)."""
    m = _perturb(MultiHeadAttention(D, H, rngs=nnx.Rngs(3)))
    proj = _perturb(nnx.Linear(5, D, rngs=nnx.Rngs(4)))
    assert 5 >= D // H
    c = jax.random.normal(jax.random.key(5), (B, S, 5))
    x, _ = _inputs(6)
    mem = lambda c: _affine(proj, c)  # noqa: E731
    got = jax.jit(lambda x, c: m(x, mem(c), mem(c)))(x, c)
    ref = jax.jit(lambda x, c: m(x, proj(c), proj(c)))(x, c)
    np.testing.assert_allclose(got, ref, atol=2e-6, rtol=2e-6)


def _affine(proj, c):
    return AffineMemory(c, proj.kernel[...], proj.bias[...])


def test_narrow_memory_attention_matches_explicit_keys_and_values():
    """C < Dh memory: C-dim heads over the shared memory == attending to proj(memory),
    with padding, a float mask and the returned weights; under dropout the value bias is
    scaled by the kept weight mass (rate 1 keeps nothing: only the output bias remains)."""
    m = _perturb(MultiHeadAttention(D, H, rngs=nnx.Rngs(3)))
    proj = _perturb(nnx.Linear(3, D, rngs=nnx.Rngs(4)))
    assert 3 < D // H
    c = jax.random.normal(jax.random.key(5), (B, S, 3))
    x, _ = _inputs(6)
    pad = jnp.zeros((B, S), bool).at[0, -2:].set(True)
    float_mask = jax.random.normal(jax.random.key(7), (T, S))

    def run(x, c, affine):
        mem = _affine(proj, c) if affine else proj(c)
        return m(x, mem, mem, key_padding_mask=pad, attn_mask=float_mask, return_weights=True)

    out, w = jax.jit(lambda x, c: run(x, c, True))(x, c)
    ref_out, ref_w = jax.jit(lambda x, c: run(x, c, False))(x, c)
    np.testing.assert_allclose(out, ref_out, atol=2e-6, rtol=2e-6)
    np.testing.assert_allclose(w, ref_w, atol=2e-6, rtol=2e-6)
    assert np.all(np.asarray(w)[0, :, -2:] == 0)
    dropped = MultiHeadAttention(D, H, dropout=1.0, rngs=nnx.Rngs(3))
    dropped.in_proj_bias[...] = m.in_proj_bias[...] + 1.0
    dropped.out_proj.bias[...] = jnp.arange(D, dtype=jnp.float32)
    mem = _affine(proj, c)
    got = dropped(x, mem, mem)
    np.testing.assert_allclose(got, jnp.broadcast_to(jnp.arange(D, dtype=jnp.float32), got.shape),
                               atol=1e-6)


@pytest.mark.parametrize("setting", ["cpu", "plain"])
def test_project_memory_is_affine_under_cpu_kernels_and_formed_under_plain(setting):
    proj = nnx.Linear(3, D, rngs=nnx.Rngs(1))
    c = jax.random.normal(jax.random.key(2), (B, S, 3))
    with kernels.using(setting):
        mem = project_memory(proj, c)
    if setting == "cpu":
        assert isinstance(mem, AffineMemory) and mem.shape == (B, S, D) and mem.ndim == 3
    else:
        np.testing.assert_allclose(mem, proj(c), atol=1e-6)


def test_dropout_active_in_train_and_off_in_eval():
    layer = TransformerEncoderLayer(D, H, ff_dim=16, dropout=0.5, rngs=nnx.Rngs(0))
    x, _ = _inputs()
    twice = nnx.jit(lambda l, x: (l(x), l(x)))
    a, b = twice(layer, x)
    assert not np.allclose(a, b)  # fresh dropout masks per call
    layer.eval()
    a, b = twice(layer, x)
    np.testing.assert_array_equal(a, b)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="activation"):
        TransformerEncoderLayer(D, H, activation="swish", rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="num_heads"):
        MultiHeadAttention(D, 3, rngs=nnx.Rngs(0))
    m = MultiHeadAttention(D, H, rngs=nnx.Rngs(0))
    x, mem = _inputs()
    with pytest.raises(ValueError, match="key_padding_mask.*\\[B, S\\]"):
        m(x, mem, mem, key_padding_mask=jnp.zeros((B, T), bool))
    with pytest.raises(ValueError, match="key_padding_mask.*bool"):
        m(x, mem, mem, key_padding_mask=jnp.zeros((B, S), jnp.int32))
    with pytest.raises(ValueError, match="attn_mask"):
        m(x, mem, mem, attn_mask=jnp.zeros((S, T), bool))
    with pytest.raises(ValueError, match="embed_dim"):
        m(x[..., :4], mem, mem)
