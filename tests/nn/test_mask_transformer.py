"""MaskTransformer: parity with the official module (golden `mtrans_text.npz`) and invariants.

Expected values: `out/*` of `mtrans_text.npz`, produced by the official
`models/mask_transformer/transformer.py::MaskTransformer.trans_forward` (Giat995/TCA-T2M
@2afa644, torch 2.13.0 CPU, float32; see the golden README). The fixture's weights are scaled
x10, which makes the network ill-conditioned: float32 rounding alone moves the logits by
~1e-5 of their scale. Measured with a separate torch 2.13 harness (/tmp, not part of CI) that
rebuilds trans_forward from torch modules: it reproduces `out/logits` bit-exactly in float32,
and its float64 run differs from `out/logits` by 6.7e-5 (max |logit| 4.5): that is the
fixture's own float32 error; our float64 run differs from torch's float64 run by 4.2e-6 (from
the float32 positional buffer: numpy vs torch sin/exp differ by an ulp, 1.9e-6). Hence parity
is checked (a) in float64, to 2.5e-5 of the logit scale (the fixture's float32 error: 1.5e-5
of the scale here, at most 2.4e-5 over the mtrans/rtrans outputs), and (b) in float32, to 6e-5
of the scale (two float32 evaluations in different op orders: measured 3.9e-5; our own float32
error against our float64 run is 1.05e-4 absolute = 2.3e-5 of the scale, torch's 6.9e-5).
The issue's 1e-5 is below the fixture's own float32 error, so no float32 port can promise it.
A semantic error is far larger: dropping the padding mask moves the official logits by more
than 1e-2 of the scale (checked below against `aux/logits_without_padding_mask`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax import kernels
from tcat2m_jax.config import TransformerConfig
from tcat2m_jax.kernels.embed import embed_project
from tcat2m_jax.nn.mask_transformer import MaskTransformer, sinusoidal_positions
from tcat2m_jax.official.transformers import import_mask_transformer
from tcat2m_jax.ops.sampling import masked_decode

TINY = TransformerConfig(latent_dim=64, num_layers=2, num_heads=4, ff_dim=128, dropout=0.0)


def _build(config, **kw) -> MaskTransformer:
    """Construct under one jit (one compile instead of one per eager init op)."""
    return nnx.jit(lambda: MaskTransformer(config, rngs=nnx.Rngs(0), **kw))()


@pytest.fixture(scope="module")
def official(golden):
    g = golden("mtrans_text")
    # Abstract model: every parameter comes from the fixture (no random init to compile).
    m = nnx.eval_shape(lambda: MaskTransformer(TINY, num_codes=16, code_dim=32, text_dim=512,
                                               rngs=nnx.Rngs(0)))
    import_mask_transformer(m, {k[6:]: v for k, v in g.items() if k.startswith("param/")})
    m.eval()
    return g, m


def _to64(m):
    graphdef, state = nnx.split(m)
    state = jax.tree.map(lambda a: np.asarray(a, np.float64)
                         if a.dtype == jnp.float32 else a, state)
    return nnx.merge(graphdef, state)


def _run(m, g, dtype, **kw):
    ids, pm = jnp.asarray(g["in/ids"]), jnp.asarray(g["in/padding_mask"])
    cond = jnp.asarray(g["in/cond"], dtype)
    return {
        "out/logits": m.logits(ids, cond, pm),
        "out/logits_force_mask": m.logits(ids, cond, pm, force_mask=True),
        "out/logits_cond_scale4": m.guided_logits(ids, cond, pm, cond_scale=float(
            g["cfg/cond_scale"])),
    }


def test_positional_encoding_matches_official_buffer(golden):
    g = golden("mtrans_text")
    # aux/position_enc.pe[:64]: the official float32 buffer (5000, 1, d)[:64].
    np.testing.assert_allclose(sinusoidal_positions(64, 64), g["aux/position_enc.pe[:64]"][:, 0],
                               atol=4e-6)


def test_golden_parity_float32(official):
    g, m = official
    outs = nnx.jit(lambda m: _run(m, g, jnp.float32))(m)
    for name, out in outs.items():
        ref = g[name]  # official layout [B, K, N]
        scale = np.abs(ref).max()
        err = np.abs(np.asarray(out).transpose(0, 2, 1) - ref).max()
        assert err <= 6e-5 * scale, (name, err, scale)
    # The tolerance discriminates: the official no-padding-mask variant is far outside it.
    gap = np.abs(g["aux/logits_without_padding_mask"] - g["out/logits"]).max()
    assert gap > 150 * 6e-5 * np.abs(g["out/logits"]).max()


def test_golden_parity_float64(official):
    g, m = official
    with jax.enable_x64(True):
        m = _to64(m)
        outs = nnx.jit(lambda m: _run(m, g, jnp.float64))(m)
        for name, out in outs.items():
            assert out.dtype == jnp.float64
            ref = g[name]
            err = np.abs(np.asarray(out).transpose(0, 2, 1) - ref).max()
            assert err <= 2.5e-5 * np.abs(ref).max(), (name, err)


def _tiny_config(**cfg):
    return TransformerConfig(latent_dim=16, num_layers=1, num_heads=2, ff_dim=32, dropout=0.0,
                             **cfg)


@pytest.fixture(scope="module")
def tiny(official):
    """The official-fixture model (K=16, code_dim 32, text 512) reused for the invariants."""
    return official[1]


def test_folded_input_path_is_the_input_process_of_the_gathered_embeddings(tiny):
    """The cpu kernels' input path (Linear on the K+2 table rows, then a gather) against the
    official order (gather, then Linear on every position), in values and in the gradients of
    both the embedding table and the Linear."""
    ids = jnp.array([[1, 2, 3, 17, 16], [4, 5, 5, 0, 8]])
    w = jax.random.normal(jax.random.key(3), (2, 5, tiny.config.latent_dim))

    def folded(m):
        pose = m.input_process.poseEmbedding
        with kernels.using("cpu"):
            x = embed_project(m.token_emb.embedding[...], ids, pose.kernel[...], pose.bias[...])
        return jnp.sum(w * x)

    def plain(m):
        return jnp.sum(w * m.input_process(m.token_emb(ids)))

    (va, ga), (vb, gb) = nnx.jit(lambda m: (nnx.value_and_grad(folded)(m),
                                           nnx.value_and_grad(plain)(m)))(tiny)
    np.testing.assert_allclose(va, vb, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(ga), jax.tree.leaves(gb), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(b).max())
    assert np.abs(ga.token_emb.embedding[...]).max() > 0  # the gradient reaches the table


def test_padding_content_does_not_leak_and_shapes(tiny):
    m = tiny
    ids = jnp.array([[1, 2, 3, 17, 17], [4, 5, 6, 7, 8]])
    pm = jnp.array([[False, False, False, True, True], [False] * 5])
    cond = jax.random.normal(jax.random.key(0), (2, 512))

    @nnx.jit
    def run(m):
        return (m(ids, cond, pm), m(ids.at[0, 3:].set(jnp.array([0, 5])), cond, pm),
                m(ids, cond, pm, force_mask=jnp.array([True, False])),
                m(ids, jnp.zeros_like(cond), pm))

    a, b, f, zero = run(m)
    assert a.shape == (2, 5, 16)
    np.testing.assert_allclose(a[0, :3], b[0, :3], atol=1e-5)
    np.testing.assert_allclose(a[1], b[1], atol=1e-5)
    assert np.abs(a[0, 3:] - b[0, 3:]).max() > 1e-2  # padded positions do see their own ids
    # force_mask per sample = zeroing that sample's condition.
    np.testing.assert_allclose(f[0], zero[0], atol=1e-5)
    np.testing.assert_allclose(f[1], a[1], atol=1e-5)


def test_sequence_text_condition():
    m = _build(_tiny_config(text_condition="sequence"), num_codes=8, code_dim=12, text_dim=10)
    ids = jnp.array([[1, 2, 3, 4]])
    pm = jnp.zeros((1, 4), bool)
    tokens = jax.random.normal(jax.random.key(1), (1, 3, 10))
    valid = jnp.array([[True, True, False]])
    run = nnx.jit(lambda m, t: m(ids, t, pm, cond_mask=valid))
    a = run(m, tokens)
    b = run(m, tokens.at[0, 2].set(7.0))  # padded text token ignored
    assert a.shape == (1, 4, 8)
    np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="cond: expected \\[B, S, E\\]"):
        m(ids, tokens[:, 0], pm)


def test_decode_with_the_model(tiny):
    m = tiny
    cond = jax.random.normal(jax.random.key(0), (2, 512))

    @nnx.jit
    def generate(m, key, cond, lengths):
        return masked_decode(key, m.decode_fn(cond), lengths, seq_len=6, steps=3,
                             cond_scale=4.0, topk_ratio=0.5)

    out = generate(m, jax.random.key(0), cond, jnp.array([6, 2]))
    generate(m, jax.random.key(1), cond, jnp.array([3, 4]))
    out = np.asarray(out)
    assert out.shape == (2, 6) and np.all(out[0] < 16) and np.all(out[1, 2:] == m.pad_id)
    assert np.all(out[1, :2] < 16)


def test_paper_size_parameter_count():
    """Paper config (latent 384, 6 layers, 6 heads, ff 1024), K=512, code_dim 512, CLIP 512."""
    abstract = nnx.eval_shape(lambda: MaskTransformer(TransformerConfig(), rngs=nnx.Rngs(0)))
    n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(nnx.state(abstract, nnx.Param)))
    d, ff, k, c, e, layers = 384, 1024, 512, 512, 512, 6
    per_layer = 4 * d * d + 4 * d + 2 * d * ff + ff + d + 4 * d
    expected = ((k + 2) * c + c * d + d + e * d + d + layers * per_layer
                + d * d + d + 2 * d + d * k + k)
    assert n == expected


def test_bad_inputs(tiny):
    m = tiny
    ids = jnp.zeros((2, 4), jnp.int32)
    cond = jnp.zeros((2, 512))
    with pytest.raises(ValueError, match="padding_mask"):
        m(ids, cond, jnp.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="cond: expected \\[B, E\\]"):
        m(ids, jnp.zeros((2, 384)), jnp.zeros((2, 4), bool))
    with pytest.raises(ValueError, match="force_mask"):
        m(ids, cond, jnp.zeros((2, 4), bool), force_mask=jnp.array([True]))
    with pytest.raises(ValueError, match="ids"):
        m(jnp.zeros((4,), jnp.int32), cond, jnp.zeros((2, 4), bool))
