"""Counter-based hash bits for dropout masks (tcat2m_jax/kernels/random.py).

Contract: a pure function of (key, shape); uniform bits (each of the 32 bit positions set half
of the time, Bernoulli means at the requested p); different keys and neighbouring positions
uncorrelated; the edge probabilities exact; clear errors. The dropout module built on it keeps
the expected value of its input.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.kernels.random import hash_bernoulli, hash_bits, hash_gumbel, hash_uniform
from tcat2m_jax.nn.dropout import Dropout

N = 1 << 20


def test_bits_are_deterministic_and_differ_between_keys():
    k = jax.random.key(0)
    bits = jax.jit(hash_bits, static_argnums=1)
    a, b = np.asarray(bits(k, (N,))), np.asarray(bits(k, (N,)))
    np.testing.assert_array_equal(a, b)
    c = np.asarray(bits(jax.random.fold_in(k, 1), (N,)))
    assert np.mean(a == c) < 1e-4
    assert len(np.unique(a)) > 0.999 * N  # a bijection of the counter: almost no repeats


def test_every_bit_position_is_balanced():
    a = np.asarray(hash_bits(jax.random.key(3), (N,)))
    ones = (a[:, None] >> np.arange(32, dtype=np.uint32)) & 1
    # Binomial(N, 1/2): std 0.0005 per position; 6 sigma.
    np.testing.assert_allclose(ones.mean(axis=0), 0.5, atol=6 * 0.5 / np.sqrt(N))


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_bernoulli_mean_and_independence(p):
    k = jax.random.key(7)
    x = np.asarray(hash_bernoulli(k, p, (1024, 1024)), np.float64)
    sd = np.sqrt(p * (1 - p) / x.size)
    assert abs(x.mean() - p) < 6 * sd
    y = np.asarray(hash_bernoulli(jax.random.fold_in(k, 1), p, (1024, 1024)), np.float64)
    for u, v in ((x, y), (x[:, :-1], x[:, 1:]), (x[:-1], x[1:])):
        assert abs(np.corrcoef(u.ravel(), v.ravel())[0, 1]) < 6 / np.sqrt(u.size)


def test_edges_and_errors():
    k = jax.random.key(0)
    assert not np.asarray(hash_bernoulli(k, 0.0, (1000,))).any()
    assert np.asarray(hash_bernoulli(k, 1.0, (1000,))).all()
    with pytest.raises(ValueError, match="p: expected a probability"):
        hash_bernoulli(k, 1.5, (3,))
    with pytest.raises(ValueError, match="fewer than 2\\^32"):
        hash_bits(k, (1 << 16, 1 << 16))


def test_dropout_scales_kept_values_and_keeps_the_mean():
    drop = Dropout(0.25, rngs=nnx.Rngs(0))
    x = jnp.ones((512, 512))
    y = np.asarray(nnx.jit(lambda m, x: m(x))(drop, x))
    assert set(np.unique(y)) == {0.0, np.float32(1 / 0.75)}
    assert abs((y == 0).mean() - 0.25) < 6 * np.sqrt(0.25 * 0.75 / y.size)
    assert abs(y.mean() - 1.0) < 0.01
    drop.eval()
    np.testing.assert_array_equal(drop(x), x)
    with pytest.raises(ValueError, match="rngs"):
        Dropout(0.5)(x)
    with pytest.raises(ValueError, match="no `deterministic` flag"):
        Dropout(0.5, deterministic=None, rngs=nnx.Rngs(0))(x)


def test_uniform_is_open_unit_interval_and_gumbel_has_its_moments():
    k = jax.random.key(11)
    u = np.asarray(jax.jit(hash_uniform, static_argnums=1)(k, (N,)))
    assert u.dtype == np.float32 and u.min() > 0.0 and u.max() < 1.0
    # Uniform(0, 1): mean 1/2, variance 1/12; 6 sigma of the mean.
    np.testing.assert_allclose(u.mean(), 0.5, atol=6 * np.sqrt(1 / 12 / N))
    np.testing.assert_allclose(u.var(), 1 / 12, rtol=0.01)
    g = np.asarray(jax.jit(hash_gumbel, static_argnums=1)(k, (N,)))
    assert np.all(np.isfinite(g)) and np.abs(g).max() < 17.4
    # Standard Gumbel: mean = Euler's gamma, variance pi^2 / 6.
    np.testing.assert_allclose(g.mean(), np.euler_gamma, atol=6 * np.sqrt(np.pi**2 / 6 / N))
    np.testing.assert_allclose(g.var(), np.pi**2 / 6, rtol=0.02)
    np.testing.assert_array_equal(g, np.asarray(hash_gumbel(k, (N,))))
