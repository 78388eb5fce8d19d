"""Transformer training losses (docs/design.md section 5; torch `F.cross_entropy` semantics)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.ops.transformer_losses import (
    condition_drop,
    masked_cross_entropy,
    residual_layer,
)


def _case():
    logits = jax.random.normal(jax.random.key(0), (2, 5, 7))
    labels = jnp.array([[1, 2, 7, 3, 7], [0, 7, 6, 7, 7]])  # 7: ignore id (not a class)
    weights = labels != 7
    return logits, labels, weights


def test_matches_numpy_reference_with_smoothing():
    logits, labels, weights = _case()
    x = np.asarray(logits, np.float64)
    lp = x - x.max(-1, keepdims=True)
    lp = lp - np.log(np.exp(lp).sum(-1, keepdims=True))
    sel = np.argwhere(np.asarray(weights))
    for s in (0.0, 0.1):
        terms = [-(1 - s) * lp[b, n, labels[b, n]] - s * lp[b, n].mean() for b, n in sel]
        loss, acc = jax.jit(lambda a, b, c, s=s: masked_cross_entropy(a, b, c,
                                                                     label_smoothing=s))(
            logits, labels, weights)
        np.testing.assert_allclose(loss, np.mean(terms), rtol=1e-6)
    hits = [np.argmax(np.asarray(logits)[b, n]) == labels[b, n] for b, n in sel]
    np.testing.assert_allclose(acc, np.mean(hits))


def test_unselected_positions_do_not_matter_and_grads():
    logits, labels, weights = _case()
    base, _ = masked_cross_entropy(logits, labels, weights)
    moved = logits.at[0, 2].add(100.0).at[1, 4].add(-50.0)  # both unselected
    np.testing.assert_allclose(masked_cross_entropy(moved, labels, weights)[0], base, rtol=1e-6)
    empty = masked_cross_entropy(logits, labels, jnp.zeros_like(weights))
    assert float(empty[0]) == 0.0 and float(empty[1]) == 0.0
    with jax.enable_x64(True):
        check_grads(lambda x: masked_cross_entropy(x, labels, weights, label_smoothing=0.1)[0],
                    (logits,), order=1, atol=1e-2, rtol=1e-2)


def test_condition_drop_and_residual_layer():
    drop = condition_drop(jax.random.key(0), 20000, 0.1)
    assert abs(float(drop.mean()) - 0.1) < 0.01
    q = np.asarray(residual_layer(jax.random.key(1), 6000, 6))
    assert q.min() == 1 and q.max() == 5
    assert np.all(np.abs(np.bincount(q, minlength=6)[1:] / 6000 - 0.2) < 0.03)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_inputs():
    logits, labels, weights = _case()
    with pytest.raises(ValueError, match="labels \\[B, N\\]"):
        masked_cross_entropy(logits, labels[:, :3], weights)
    with pytest.raises(ValueError, match="label_smoothing"):
        masked_cross_entropy(logits, labels, weights, label_smoothing=1.0)
    with pytest.raises(ValueError, match="num_quantizers"):
        residual_layer(jax.random.key(0), 3, 1)
