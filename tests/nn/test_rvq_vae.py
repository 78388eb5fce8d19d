"""Contract tests of `tcat2m_jax.nn.rvq_vae.RVQVAE`.

Golden fixtures rvqvae_frb / rvqvae_nofrb: the official `models/vq/model.py::RVQVAE` (width 32,
code_dim 32, 16 codes, 3 quantizers, KCB "frb" with 6 layers, 8 heads, ff 2048) in eval mode
(Giat995/TCA-T2M @ 2afa644, torch 2.13.0 CPU), loaded through `official.tokenizer`. The official
behaviours are selected with the `official_*` switches of VQConfig.
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import DataConfig, VQConfig
from tcat2m_jax.nn.rvq_vae import RVQVAE, count_params
from tcat2m_jax.official.tokenizer import load_rvqvae
from tcat2m_jax.ops import quantize as vq_ops

TOL = 1e-5
OFFICIAL = dict(width=32, code_dim=32, num_codes=16, num_quantizers=3, kcb_layers=6,
                kcb_heads=8, kcb_ff_dim=2048, official_kcb_normalized=True,
                official_kcb_batch_attention=True, official_tcc_on_residual=True,
                official_tcc_channels_as_time=True)


def _params(g):
    return {k[len("param/"):]: v for k, v in g.items() if k.startswith("param/")}


def _ntd(x):
    return np.transpose(x, (0, 2, 1))


def _official_model(g, use_kcb: bool):
    model = RVQVAE(VQConfig(**OFFICIAL, use_kcb=use_kcb), DataConfig(), rngs=nnx.Rngs(0))
    books = load_rvqvae(model, _params(g), source="fixture")
    return model, books


@nnx.jit
def _eval_all(model, x, books, codes_in):
    out = model(x, books)
    return out, model.decode_codes(codes_in, books), model.tokenize(x, books)


@pytest.mark.parametrize("name", ["rvqvae_frb", "rvqvae_nofrb"])
def test_official_rvqvae_parity(golden, name):
    # Fixtures: rvqvae_frb (KCB on) and rvqvae_nofrb (KCB off), official eval forward.
    g = golden(name)
    model, books = _official_model(g, use_kcb=name == "rvqvae_frb")
    x = jnp.asarray(g["in/x"])
    out, from_codes, codes = _eval_all(model, x, books, jnp.asarray(g["in/code_indices"]))
    np.testing.assert_allclose(out["z_e"], _ntd(g["out/x_encoder"]), atol=TOL, rtol=TOL)
    np.testing.assert_array_equal(out["codes"], g["out/code_idx"])
    np.testing.assert_array_equal(codes, g["out/encode_code_idx"])
    np.testing.assert_allclose(out["z_q"], _ntd(g["out/quantized"]), atol=TOL, rtol=TOL)
    np.testing.assert_allclose(out["residual"], _ntd(g["out/final_residual"]), atol=TOL)
    # Official TCC input: the final residual, laid out (B, code_dim, T') = channels as time.
    np.testing.assert_allclose(out["tcc_embs"], g["out/final_residual"], atol=TOL)
    np.testing.assert_allclose(out["recon"], g["out/x_out"], atol=TOL, rtol=TOL)
    np.testing.assert_allclose(out["commit_loss"], g["out/commit_loss"], rtol=TOL)
    np.testing.assert_allclose(out["perplexity"], g["out/perplexity"], rtol=TOL)
    np.testing.assert_allclose(from_codes, g["out/forward_decoder"], atol=TOL, rtol=TOL)
    if name == "rvqvae_frb":
        np.testing.assert_allclose(out["decoded"], g["out/x_decoder"], atol=TOL, rtol=TOL)
        cond = model.kcb.conditions(out["decoded"])
        np.testing.assert_allclose(cond, g["out/r_cond"], atol=TOL, rtol=TOL)
        # Official batch-axis attention: sample 0 alone gives a different output.
        alone = nnx.jit(lambda m, x, b: m(x, b)["recon"])(model, x[:1], books)
        np.testing.assert_allclose(alone, g["aux/x_out_when_batch_is_only_sample0"],
                                   atol=TOL, rtol=TOL)
        _check_official_tcc(g, out)


def _check_official_tcc(g, out):
    """The official TCC loss of rvqvae_frb (all ordered pairs, l2) on our `tcc_embs`."""
    from tcat2m_jax.ops.tcc import alignment_loss, all_ordered_pairs

    pairs = jnp.asarray(all_ordered_pairs(2))
    for loss_type in ("classification", "regression_mse"):
        got = alignment_loss(out["tcc_embs"], pairs, loss_type=loss_type, similarity="l2")
        np.testing.assert_allclose(got, g[f"out/tcc_loss_encoder_{loss_type}"], rtol=TOL)
    # Channels-as-time alone (on z_e, before the in-place residual mutation).
    got = alignment_loss(out["z_e"].transpose(0, 2, 1), pairs, loss_type="classification")
    np.testing.assert_allclose(got, g["aux/tcc_classification_on_unmutated_encoder_output"],
                               rtol=TOL)


def _tiny_model(**kw):
    vq = VQConfig(width=8, code_dim=8, depth=1, num_codes=8, num_quantizers=3, kcb_layers=1,
                  kcb_heads=2, kcb_ff_dim=16, **kw)
    return RVQVAE(vq, DataConfig(), rngs=nnx.Rngs(0))


def test_train_forward_jit_no_recompile_ema_and_straight_through():
    model = _tiny_model(use_kcb=False)
    state = model.init_codebooks()
    x = jax.random.normal(jax.random.key(0), (2, 16, 263))

    @nnx.jit
    @chex.assert_max_traces(n=1)  # another num_active and another state: no recompilation
    def step(model, state, x, key, n):

        def loss_fn(model):
            out = model(x, state, key=key, train=True, num_active=n)
            return jnp.mean((out["recon"] - x) ** 2) + out["commit_loss"], out
        (loss, out), grads = nnx.value_and_grad(loss_fn, has_aux=True)(model)
        return loss, out, grads

    loss, out, grads = step(model, state, x, jax.random.key(1), 3)
    new = out["codebook_state"]
    assert bool(jnp.all(new.initialized))
    assert out["codes"].shape == (2, 4, 3) and out["z_e"].shape == (2, 4, 8)
    np.testing.assert_allclose(vq_ops.codes_to_latent(out["codes"], out["codebooks_used"]),
                               out["z_q"], atol=1e-5)
    assert np.isfinite(float(loss))
    assert float(jnp.abs(grads["encoder"]["conv_in"]["kernel"][...]).sum()) > 0
    loss2, out2, _ = step(model, new, x, jax.random.key(2), 1)
    assert np.all(np.asarray(out2["codes"][..., 1:]) == -1)
    # Dropped layers keep their EMA state.
    np.testing.assert_array_equal(out2["codebook_state"].code_sum[1:], new.code_sum[1:])


def test_eval_forward_decodes_its_own_codes():
    model = _tiny_model(use_kcb=False)
    books = jax.random.normal(jax.random.key(3), (3, 8, 8))
    x = jax.random.normal(jax.random.key(4), (2, 16, 263))
    out = nnx.jit(lambda m, x, b: m(x, b, num_active=2))(model, x, books)
    np.testing.assert_allclose(vq_ops.codes_to_latent(out["codes"], books), out["z_q"],
                               atol=1e-5)
    # Paper defaults: TCC sees z_e with time as the sequence axis.
    np.testing.assert_array_equal(out["tcc_embs"], out["z_e"])


def test_tcc_switches_are_independent():
    books = jax.random.normal(jax.random.key(5), (3, 8, 8))
    x = jax.random.normal(jax.random.key(6), (1, 8, 263))
    model = _tiny_model(use_kcb=False, official_tcc_on_residual=True)
    out = model(x, books)
    np.testing.assert_array_equal(out["tcc_embs"], out["residual"])
    model = _tiny_model(use_kcb=False, official_tcc_channels_as_time=True)
    out = model(x, books)
    np.testing.assert_array_equal(out["tcc_embs"], out["z_e"].transpose(0, 2, 1))


def test_paper_param_count():
    # HumanML3D paper config (docs/design.md section 3); shapes only, no forward at paper size.
    vq = VQConfig()
    counts = {}
    for use_kcb in (True, False):
        cfg = dataclasses.replace(vq, use_kcb=use_kcb)
        model = nnx.eval_shape(lambda c=cfg: RVQVAE(c, DataConfig(), rngs=nnx.Rngs(0)))
        counts[use_kcb] = count_params(model)
    print(f"RVQVAE params: with KCB {counts[True]:,}, without {counts[False]:,}")
    # Encoder + decoder (no KCB): counted by hand from the layer list in docs/design.md section 3.
    w, f, k = 512, 263, 3
    res = 3 * (w * w * 3 + w + w * w + w)
    enc = (f * w * k + w) + 2 * (w * w * 4 + w + res) + (w * w * k + w)
    dec = (w * w * k + w) + 2 * (res + w * w * k + w) + (w * w * k + w) + (w * f * k + f)
    assert counts[False] == enc + dec
    layer = 2 * (3 * w * w + 3 * w + w * w + w) + (w * 2048 + 2048 + 2048 * w + w) + 6 * w
    kcb = (f * w + w) + (48 * w + w) + 6 * layer + (w * f + f)
    assert counts[True] - counts[False] == kcb


def test_bad_input_messages():
    model = _tiny_model(use_kcb=False)
    books = jnp.zeros((3, 8, 8))
    with pytest.raises(ValueError, match=r"x: expected \[B, T, 263\]"):
        model(jnp.zeros((1, 8, 251)), books)
    with pytest.raises(ValueError, match="x: expected T a multiple of 4"):
        model(jnp.zeros((1, 10, 263)), books)
    with pytest.raises(ValueError, match=r"codebooks: expected \[Q, K, D\] = \(3, 8, 8\)"):
        model(jnp.zeros((1, 8, 263)), jnp.zeros((2, 8, 8)))
    with pytest.raises(ValueError, match="key: required when train=True"):
        model(jnp.zeros((1, 8, 263)), books, train=True)
    with pytest.raises(ValueError, match=r"mean: expected shape \(263,\)"):
        RVQVAE(VQConfig(width=8, code_dim=8, use_kcb=False), DataConfig(), rngs=nnx.Rngs(0),
               mean=np.zeros(251))


def test_kcb_window_is_the_training_window():
    assert _tiny_model().kcb.window == DataConfig().window_size
    assert _tiny_model(kcb_windowed=False).kcb.window is None
    assert _tiny_model(official_kcb_batch_attention=True).kcb.window is None


def test_decodes_windowed_needs_a_kcb():
    assert VQConfig().decodes_windowed
    assert not VQConfig(kcb_windowed=False).decodes_windowed
    assert not VQConfig(use_kcb=False).decodes_windowed  # nothing to window
    assert not VQConfig(official_kcb_batch_attention=True).decodes_windowed
