"""LengthEstimator: parity with the official module (golden `length_estimator.npz`).

Expected values: `out/logits` of `length_estimator.npz`, the official
`models/vq/model.py::LengthEstimator(512, 50)` in eval mode (Giat995/TCA-T2M @2afa644,
torch 2.13.0 CPU, float32; golden README). Matched to 1e-5 (measured 4.2e-7).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.nn.length_estimator import LengthEstimator, lengths_from_logits
from tcat2m_jax.official.transformers import import_length_estimator


def _build(**kw) -> LengthEstimator:
    return nnx.jit(lambda: LengthEstimator(rngs=nnx.Rngs(0), **kw))()


def test_golden_parity(golden):
    g = golden("length_estimator")
    m = nnx.eval_shape(lambda: LengthEstimator(512, 50, rngs=nnx.Rngs(0)))  # filled by import
    import_length_estimator(m, {k[6:]: v for k, v in g.items() if k.startswith("param/")})
    m.eval()
    out = nnx.jit(lambda m, x: m(x))(m, jnp.asarray(g["in/text_emb"]))
    np.testing.assert_allclose(out, g["out/logits"], atol=1e-5, rtol=0)


def test_minilm_size_dropout_and_lengths():
    m = _build(text_dim=384, num_classes=50)
    x = jax.random.normal(jax.random.key(0), (3, 384))
    train = nnx.jit(lambda m, x: (m(x), m(x)))
    a, b = train(m, x)
    assert a.shape == (3, 50) and not np.allclose(a, b)  # dropout active in train mode
    m.eval()
    a, b = train(m, x)
    np.testing.assert_array_equal(a, b)
    logits = jnp.full((2, 50), -1e9).at[0, 12].set(0.0).at[1, 0].set(0.0)
    np.testing.assert_array_equal(lengths_from_logits(jax.random.key(0), logits), [48, 4])
    with pytest.raises(ValueError, match="text_emb: expected \\[B, E=384\\]"):
        m(jnp.zeros((3, 512)))
