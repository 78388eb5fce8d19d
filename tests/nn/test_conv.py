"""Contract tests of `tcat2m_jax.nn.conv` (Encoder, Decoder, Resnet1D).

Golden fixtures encdec_encoder / encdec_decoder: the official `models/vq/encdec.py`
Encoder/Decoder(263, 32, down_t=2, stride_t=2, width=32, depth=3, growth=3) in eval mode
(Giat995/TCA-T2M @ 2afa644, torch 2.13.0 CPU). Torch layout (N, C, T); ours [N, T, C].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.nn.conv import Decoder, Encoder, Resnet1D
from tcat2m_jax.official.tokenizer import load_decoder, load_encoder

TOL = 1e-5
KW = dict(width=32, down_t=2, stride_t=2, depth=3, dilation_growth_rate=3)


def _params(g):
    return {k[len("param/"):]: v for k, v in g.items() if k.startswith("param/")}


def test_encoder_parity(golden):
    # Fixture: encdec_encoder (official Encoder eval forward).
    g = golden("encdec_encoder")
    enc = Encoder(263, 32, **KW, rngs=nnx.Rngs(0))
    load_encoder(enc, _params(g), source="encdec_encoder")
    enc.eval()
    y = nnx.jit(lambda m, x: m(x))(enc, jnp.asarray(g["in/x"]).transpose(0, 2, 1))
    assert y.shape == (2, 16, 32)
    np.testing.assert_allclose(y, g["out/y"].transpose(0, 2, 1), atol=TOL, rtol=TOL)


def test_decoder_parity(golden):
    # Fixture: encdec_decoder (official Decoder eval forward; it returns (N, T, C)).
    g = golden("encdec_decoder")
    dec = Decoder(263, 32, **KW, rngs=nnx.Rngs(0))
    load_decoder(dec, _params(g), source="encdec_decoder")
    dec.eval()
    y = nnx.jit(lambda m, z: m(z))(dec, jnp.asarray(g["in/x"]).transpose(0, 2, 1))
    assert y.shape == (2, 64, 263)
    np.testing.assert_allclose(y, g["out/y"], atol=TOL, rtol=TOL)


def test_shapes_dilations_and_dropout_modes():
    assert Resnet1D(8, 3, 3, dropout=0.0, rngs=nnx.Rngs(0)).dilations == (9, 3, 1)
    enc = Encoder(11, 8, width=8, down_t=2, stride_t=2, depth=1, dilation_growth_rate=3,
                  dropout=0.5, rngs=nnx.Rngs(1))
    x = jax.random.normal(jax.random.key(0), (2, 12, 11))
    twice = nnx.jit(lambda m, x: (m(x), m(x)))
    enc.eval()
    a, b = twice(enc, x)
    assert a.shape == (2, 3, 8)
    np.testing.assert_array_equal(a, b)  # eval: deterministic
    enc.train()
    a, b = twice(enc, x)
    assert not np.allclose(a, b)  # train: dropout draws differ per call


def test_bad_input_and_bad_checkpoint(golden):
    enc = Encoder(263, 32, **KW, rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match=r"x: expected \[B, T, 263\]"):
        enc(jnp.zeros((1, 263, 8)))
    params = _params(golden("encdec_encoder"))
    missing = {k: v for k, v in params.items() if k != "model.2.1.model.1.conv1.weight"}
    with pytest.raises(KeyError, match="missing key 'model.2.1.model.1.conv1.weight'"):
        load_encoder(enc, missing, source="ckpt")
    bad = dict(params, **{"model.4.bias": np.zeros(31, np.float32)})
    with pytest.raises(ValueError, match=r"'model.4.bias' has shape \(31,\), expected \(32,\)"):
        load_encoder(enc, bad, source="ckpt")
