"""Masking schedule and training masks (docs/design.md section 5; MoMask's
MaskTransformer.forward)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.ops.masking import (
    cosine_schedule,
    lengths_to_mask,
    lowest_k_mask,
    num_masked,
    training_mask,
)


def test_cosine_schedule_values_and_grads():
    t = jnp.array([0.0, 0.5, 1.0, 1 / 3])
    np.testing.assert_allclose(cosine_schedule(t), np.cos(np.pi * np.asarray(t) / 2), atol=1e-7)
    assert cosine_schedule(0.0) == 1.0 and abs(float(cosine_schedule(1.0))) < 1e-7
    with jax.enable_x64(True):
        check_grads(cosine_schedule, (jnp.array([0.1, 0.7], jnp.float32),), order=1, atol=1e-2)


def test_num_masked_rounds_and_keeps_one():
    g = jnp.array([0.0, 0.5, 0.26, 1.0, 0.3])
    lengths = jnp.array([10, 5, 10, 7, 0])
    # round(0)=0 -> 1; round(2.5)=2 (half to even, as torch.round); round(2.6)=3; 7; length 0 -> 0
    np.testing.assert_array_equal(num_masked(g, lengths), [1, 2, 3, 7, 0])


def test_lowest_k_mask_respects_eligibility_and_ties():
    scores = jnp.array([[0.5, 0.1, 0.1, 0.9], [0.3, 0.2, 0.1, 0.0]])
    eligible = jnp.array([[True, True, True, True], [True, True, False, False]])
    out = lowest_k_mask(scores, jnp.array([2, 3]), eligible)
    np.testing.assert_array_equal(out, [[False, True, True, False], [True, True, False, False]])


def test_training_mask_invariants_and_proportions():
    k, b, n = 512, 1024, 40
    key = jax.random.key(0)
    codes = jax.random.randint(jax.random.key(1), (b, n), 0, k)
    lengths = jax.random.randint(jax.random.key(2), (b,), 1, n + 1)
    out = jax.jit(lambda key, c, l: training_mask(key, c, l, num_codes=k))(key, codes, lengths)
    inputs, labels, masked = map(np.asarray, out)
    codes, lengths = np.asarray(codes), np.asarray(lengths)
    valid = np.arange(n)[None] < lengths[:, None]

    assert not np.any(masked & ~valid)
    assert np.all(masked.sum(1) >= 1)
    np.testing.assert_array_equal(inputs[~valid], k + 1)  # pad id
    np.testing.assert_array_equal(inputs[valid & ~masked], codes[valid & ~masked])
    np.testing.assert_array_equal(labels[masked], codes[masked])
    np.testing.assert_array_equal(labels[~masked], k)  # ignore id = mask id
    # Share masked = max(1, round(gamma(t) L)) / L, t ~ U(0, 1): its expectation by quadrature
    # over t for the drawn lengths (about 2/pi plus the at-least-one term); sample std ~ 0.01.
    t = (np.arange(4000) + 0.5) / 4000
    per_len = {L: np.mean(np.maximum(1, np.round(np.cos(np.pi * t / 2) * L))) / L
               for L in np.unique(lengths)}
    expected_share = np.mean([per_len[L] for L in lengths])
    assert abs((masked.sum(1) / lengths).mean() - expected_share) < 0.03
    # Of masked positions: 10% random code, 0.9 * 0.88 mask id, rest kept.
    m = masked.sum()
    is_mask_id = (inputs == k) & masked
    is_random = (inputs != codes) & (inputs != k) & masked  # a random draw equal to the code
    expected = {"mask": 0.9 * 0.88, "random": 0.1 * (1 - 1 / k)}  # counts as kept
    for name, hits in (("mask", is_mask_id.sum()), ("random", is_random.sum())):
        p = expected[name]
        assert abs(hits / m - p) < 5 * np.sqrt(p * (1 - p) / m), name


def test_training_mask_is_deterministic_in_key_and_full_lengths():
    codes = jnp.arange(12).reshape(2, 6) % 5
    lengths = jnp.array([6, 6])
    a = training_mask(jax.random.key(3), codes, lengths, num_codes=5)
    b = training_mask(jax.random.key(3), codes, lengths, num_codes=5)
    c = training_mask(jax.random.key(4), codes, lengths, num_codes=5)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    np.testing.assert_array_equal(lengths_to_mask(lengths, 6), np.ones((2, 6), bool))


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_training_mask_bad_input():
    with pytest.raises(ValueError, match="codes: expected \\[B, N\\]"):
        training_mask(jax.random.key(0), jnp.zeros((4,), jnp.int32), jnp.array([4]), num_codes=3)
    with pytest.raises(ValueError, match="lengths: expected shape"):
        training_mask(jax.random.key(0), jnp.zeros((2, 4), jnp.int32), jnp.array([4]),
                      num_codes=3)
