"""ResidualTransformer: parity with the official module (golden `rtrans_text_*.npz`), invariants.

Expected values: `out/*` and `in/history_sum` of `rtrans_text_shareweight.npz` (share_weight=True,
the official recipe) and `rtrans_text_noshare.npz` (share_weight=False, whose official output is
2 (W h) + b), produced by the official `ResidualTransformer` (Giat995/TCA-T2M @2afa644, torch
2.13.0 CPU, float32; golden README). As for `mtrans_text` (measurements in
test_mask_transformer.py), the x10-scaled weights make float32 results differ from the exact
ones by up to 2.4e-5 of the output scale (torch's own float32 error, on `out/trans_forward`
of the share-weight file). Outputs are checked in float64 to 3.5e-5 of the scale and in
float32 to 1.2e-4 of the scale (measured at most 8.1e-5); `history_sum` (a gather and a sum) and the
tied tables are exact.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import TransformerConfig
from tcat2m_jax.nn.residual_transformer import ResidualTransformer
from tcat2m_jax.official.transformers import import_residual_transformer
from tcat2m_jax.ops.sampling import residual_decode

FIXTURES = {"rtrans_text_shareweight": True, "rtrans_text_noshare": False}


def _build(config, **kw) -> ResidualTransformer:
    return nnx.jit(lambda: ResidualTransformer(config, rngs=nnx.Rngs(0), **kw))()


def _official(g, share):
    cfg = TransformerConfig(latent_dim=64, num_layers=2, num_heads=4, ff_dim=128, dropout=0.0,
                            share_weight=share)
    kw = dict(num_codes=16, code_dim=32, text_dim=512, num_quantizers=3)
    if share:  # abstract model, filled by the importer (no random init to compile)
        m = nnx.eval_shape(lambda: ResidualTransformer(cfg, rngs=nnx.Rngs(0), **kw))
    else:  # a concrete, randomly initialised model, overwritten by the importer
        m = _build(cfg, **kw)
    import_residual_transformer(m, {k[6:]: v for k, v in g.items() if k.startswith("param/")})
    m.eval()
    return m


def _run(m, g, dtype):
    q, pm = jnp.asarray(g["in/qids"]), jnp.asarray(g["in/padding_mask"])
    cond = jnp.asarray(g["in/cond"], dtype)
    hist = m.history_sum(jnp.asarray(g["in/all_indices"]), q)
    h = m.hidden(hist, q, cond, pm)
    hf = m.hidden(hist, q, cond, pm, force_mask=True)
    # forward_with_cond_scale(history_sum_q2, q_id=2, cond_scale=2), in one batched pass.
    h2 = jnp.asarray(g["in/history_sum_q2"], dtype)
    both = m.project(m.hidden(jnp.concatenate([h2, h2]), 2, jnp.concatenate([cond, cond]),
                              jnp.concatenate([pm, pm]),
                              force_mask=jnp.arange(6) >= 3), 2)
    scale = float(g["cfg/cond_scale"])
    return hist, {
        "out/trans_forward": h, "out/trans_forward_force_mask": hf,
        "out/logits": m.project(h, q), "out/logits_force_mask": m.project(hf, q),
        "out/logits_cond_scale2_q2": both[3:] + scale * (both[:3] - both[3:]),
    }


@pytest.fixture(scope="module")
def official(golden):
    """Both official fixtures with their imported models, built once per module."""
    models = {}

    def get(name):
        if name not in models:
            g = golden(name)
            models[name] = (g, _official(g, FIXTURES[name]))
        return models[name]

    return get


@pytest.mark.parametrize("name", list(FIXTURES))
def test_golden_parity(official, name):
    g, m = official(name)
    hist, outs = nnx.jit(lambda m: _run(m, g, jnp.float32))(m)
    np.testing.assert_array_equal(hist, g["in/history_sum"])  # exact: gather + sum
    for key, out in outs.items():
        ref = g[key]  # official layout [B, C or K+1, N]
        err = np.abs(np.asarray(out).transpose(0, 2, 1) - ref).max()
        assert err <= 1.2e-4 * np.abs(ref).max(), (key, err)
    with jax.enable_x64(True):
        graphdef, state = nnx.split(m)
        state = jax.tree.map(lambda a: np.asarray(a, np.float64)
                             if a.dtype == jnp.float32 else a, state)
        _, outs = nnx.jit(lambda m: _run(m, g, jnp.float64))(nnx.merge(graphdef, state))
        for key, out in outs.items():
            ref = g[key]
            err = np.abs(np.asarray(out).transpose(0, 2, 1) - ref).max()
            assert err <= 3.5e-5 * np.abs(ref).max(), (key, err)
    # The tied tables equal the official `process_embed_proj_weight()` results.
    np.testing.assert_array_equal(m.token_embed_weight, g["aux/token_embed_weight"])
    if FIXTURES[name]:
        np.testing.assert_array_equal(m.output_proj_weight, g["aux/output_proj_weight"])
    else:  # stored doubled: the official 2 (W h) + b
        np.testing.assert_array_equal(m.output_proj_weight, 2 * g["aux/output_proj_weight"])


@pytest.fixture(scope="module")
def tiny(official):
    """The share-weight official model (K=16, C=32, Q=3) reused for the invariants."""
    return official("rtrans_text_shareweight")[1]


def test_weight_sharing_ties_output_to_next_embedding(tiny):
    m = tiny
    emb, out = np.asarray(m.token_embed_weight), np.asarray(m.output_proj_weight)
    assert emb.shape == out.shape == (2, 17, 32)
    # Output projection of layer q (row q-1) is the input embedding of layer q (row q), q < Q-1.
    np.testing.assert_array_equal(out[:-1], emb[1:])


def test_history_sum_uses_layers_below_q_only(tiny):
    m = tiny
    codes = jnp.array([[[1, 2, 3], [5, 16, 7]]])  # [1, 2, 3]; 16 = pad id
    table = np.asarray(m.token_embed_weight)
    for q in (1, 2):
        got = np.asarray(m.history_sum(codes, jnp.array([q])))
        want = sum(table[layer][np.asarray(codes)[0, :, layer]] for layer in range(q))
        np.testing.assert_allclose(got[0], want, atol=1e-6)


def test_residual_decode_with_the_model(tiny):
    m = tiny
    cond = jax.random.normal(jax.random.key(0), (2, 512))
    base = jnp.array([[1, 2, 3, 4, 5], [6, 7, 0, 0, 0]])

    @nnx.jit
    def run(m, key):
        return residual_decode(key, m.decode_fn(cond), base, jnp.array([5, 2]),
                               num_quantizers=3, num_codes=16, cond_scale=5.0)

    out = np.asarray(run(m, jax.random.key(0)))
    assert out.shape == (2, 5, 3)
    np.testing.assert_array_equal(out[0, :, 0], [1, 2, 3, 4, 5])
    assert np.all(out[0] < 16) and np.all(out[1, :2] < 16) and np.all(out[1, 2:] == m.pad_id)


def test_paper_size_parameter_count():
    abstract = nnx.eval_shape(lambda: ResidualTransformer(TransformerConfig(), rngs=nnx.Rngs(0)))
    n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(nnx.state(abstract, nnx.Param)))
    d, ff, k, c, e, layers, q = 384, 1024, 512, 512, 512, 6, 6
    per_layer = 4 * d * d + 4 * d + 2 * d * ff + ff + d + 4 * d
    tables = q * (k + 1) * c  # Q-2 shared + 1 input-only + 1 output-only
    expected = (tables + c * d + d + q * d + d + e * d + d + layers * per_layer
                + d * d + d + 2 * d + d * c + c)
    assert n == expected


def test_bad_arguments(tiny):
    with pytest.raises(ValueError, match="num_quantizers"):
        ResidualTransformer(TransformerConfig(latent_dim=8, num_heads=2), num_quantizers=1,
                            rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="q: expected a scalar or a \\[B\\]"):
        tiny.history_sum(jnp.zeros((2, 3, 3), jnp.int32), jnp.array([1, 2, 3]))
    with pytest.raises(ValueError, match="codes: expected \\[B, N, Q\\]"):
        tiny.history_sum(jnp.zeros((2, 3), jnp.int32), 1)
