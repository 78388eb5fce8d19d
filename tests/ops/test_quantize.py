"""Contract tests of `tcat2m_jax.ops.quantize`.

Golden fixtures (`tests/fixtures/golden/quant_*.npz`) come from the official PyTorch
`QuantizeEMAReset` / `ResidualVQ` (Giat995/TCA-T2M @ 2afa644, torch 2.13.0 CPU); their layout is
(N, D, T) and ours [N, T, D], hence the transposes.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.ops import quantize as vq

TOL = 1e-5


def _ntd(x):
    return np.transpose(x, (0, 2, 1))


def _state_from(g, key_prefix="in/", suffix="_before"):
    return vq.CodebookState(
        codebook=jnp.asarray(g[f"{key_prefix}codebook{suffix}"])[None],
        code_sum=jnp.asarray(g[f"{key_prefix}code_sum{suffix}"])[None],
        code_count=jnp.asarray(g[f"{key_prefix}code_count{suffix}"])[None],
        initialized=jnp.ones((1,), bool),
    )


def test_nearest_code_first_index_on_ties():
    cb = jnp.array([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    assert int(vq.nearest_code(jnp.array([0.9, 0.1]), cb)) == 0


def test_straight_through_gradient_is_identity():
    z = jax.random.normal(jax.random.key(0), (3, 4))
    q = jax.random.normal(jax.random.key(1), (3, 4))
    w = jax.random.normal(jax.random.key(2), (3, 4))
    g = jax.grad(lambda z: jnp.sum(w * vq.straight_through(z, q)))(z)
    np.testing.assert_array_equal(g, w)
    np.testing.assert_allclose(vq.straight_through(z, q), q, atol=1e-6)


def test_residual_quantize_gradient_is_identity():
    cbs = jax.random.normal(jax.random.key(3), (3, 8, 4))
    z = jax.random.normal(jax.random.key(4), (2, 5, 4))
    w = jax.random.normal(jax.random.key(5), (2, 5, 4))
    g = jax.jit(jax.grad(lambda z: jnp.sum(w * vq.residual_quantize(z, cbs)[0])))(z)
    np.testing.assert_array_equal(g, w)


def test_official_per_layer_straight_through_scales_gradient():
    cbs = jax.random.normal(jax.random.key(3), (3, 8, 4))
    z = jax.random.normal(jax.random.key(4), (2, 5, 4))
    w = jax.random.normal(jax.random.key(5), (2, 5, 4))
    state = vq.CodebookState(cbs, cbs, jnp.ones((3, 8)), jnp.ones(3, bool))

    def loss(z, n, ema):
        if ema:
            out = vq.residual_quantize_ema(None, state, z, num_active=n,
                                           per_layer_straight_through=True)[0]
        else:
            out = vq.residual_quantize_with_aux(z, cbs, num_active=n,
                                                per_layer_straight_through=True)[0]
        return jnp.sum(w * out)

    grad = jax.jit(jax.grad(loss), static_argnums=2)
    for ema in (False, True):
        for n in (3, 2):
            np.testing.assert_allclose(grad(z, n, ema), n * w, rtol=1e-6)


def test_quant_ema_eval_parity(golden):
    # Fixture: quant_ema_eval (QuantizeEMAReset eval forward, official).
    g = golden("quant_ema_eval")
    x = jnp.asarray(_ntd(g["in/x"]))
    z_q, codes, commit, aux = jax.jit(vq.residual_quantize_with_aux)(
        x, jnp.asarray(g["param/codebook"])[None])
    np.testing.assert_array_equal(codes[..., 0], g["out/code_idx"])
    np.testing.assert_allclose(z_q, _ntd(g["out/x_d"]), atol=TOL)
    np.testing.assert_allclose(commit, g["out/commit_loss"], rtol=TOL)
    np.testing.assert_allclose(aux["perplexity"], g["out/perplexity"], rtol=TOL)


@pytest.mark.parametrize("name", ["quant_ema_train_allused", "quant_ema_train_reset",
                                  "quant_ema_train_firstinit"])
def test_quant_ema_train_parity(golden, name):
    # Fixtures: quant_ema_train_{allused,reset,firstinit} (official training forward, mu 0.99,
    # temperature 0, so no key is needed: N*T = 48 >= K = 16 makes resets deterministic).
    g = golden(name)
    x = jnp.asarray(_ntd(g["in/x"]))
    if name.endswith("firstinit"):
        state = vq.ema_init(1, 16, 8)
    else:
        state = _state_from(g)
    fn = jax.jit(lambda s, x: vq.residual_quantize_ema(None, s, x, decay=0.99))
    z_q, codes, commit, new, aux = fn(state, x)
    np.testing.assert_array_equal(codes[..., 0], g["out/code_idx"])
    np.testing.assert_allclose(z_q, _ntd(g["out/x_d"]), atol=TOL)
    np.testing.assert_allclose(commit, g["out/commit_loss"], rtol=TOL)
    np.testing.assert_allclose(aux["perplexity"], g["out/perplexity"], rtol=TOL)
    np.testing.assert_allclose(new.codebook[0], g["out/codebook_after"], atol=TOL)
    np.testing.assert_allclose(new.code_sum[0], g["out/code_sum_after"], atol=TOL)
    np.testing.assert_allclose(new.code_count[0], g["out/code_count_after"], atol=TOL)
    assert bool(new.initialized[0])
    if name.endswith("reset"):
        flat = np.asarray(x).reshape(-1, 8)
        for c in g["aux/reset_codes"]:
            np.testing.assert_allclose(new.codebook[0, c], flat[c], atol=TOL)


def test_quant_rvq_eval_parity(golden):
    # Fixture: quant_rvq_eval (ResidualVQ eval, 3 layers; forward, force_dropout_index=1,
    # get_codes_from_indices with -1 and with 2 of 3 columns).
    g = golden("quant_rvq_eval")
    x = jnp.asarray(_ntd(g["in/x"]))
    cbs = jnp.stack([jnp.asarray(g[f"param/layers.{i}.codebook"]) for i in range(3)])
    fn = jax.jit(lambda x, n: vq.residual_quantize_with_aux(x, cbs, num_active=n))
    z_q, codes, commit, aux = fn(x, 3)
    np.testing.assert_array_equal(codes, g["out/all_indices"])
    np.testing.assert_allclose(z_q, _ntd(g["out/quantized_out"]), atol=TOL)
    np.testing.assert_allclose(commit, g["out/commit_loss"], rtol=TOL)
    np.testing.assert_allclose(aux["perplexity"], g["out/perplexity"], rtol=TOL)
    used = [len(np.unique(g["out/all_indices"][..., q])) / 16 for q in range(3)]
    np.testing.assert_allclose(vq.code_usage(aux["code_counts"]), used, rtol=1e-6)
    np.testing.assert_allclose(aux["layer_codes"], g["out/all_codes"], atol=TOL)
    np.testing.assert_allclose(aux["residual"], _ntd(g["out/x_after_forward"]), atol=TOL)

    z_q, codes, commit, aux = fn(x, 2)  # force_dropout_index=1 keeps layers 0..1
    np.testing.assert_array_equal(codes, g["out/forcedrop1_all_indices"])
    np.testing.assert_allclose(z_q, _ntd(g["out/forcedrop1_quantized_out"]), atol=TOL)
    np.testing.assert_allclose(commit, g["out/forcedrop1_commit_loss"], rtol=TOL)
    np.testing.assert_allclose(aux["perplexity"], g["out/forcedrop1_perplexity"], rtol=TOL)

    np.testing.assert_allclose(vq.layer_vectors(jnp.asarray(g["out/all_indices"]), cbs),
                               g["out/codes_from_indices"], atol=TOL)
    np.testing.assert_allclose(vq.layer_vectors(jnp.asarray(g["in/indices_first2"]), cbs),
                               g["out/codes_from_indices_first2"], atol=TOL)
    np.testing.assert_allclose(vq.layer_vectors(jnp.asarray(g["in/indices_with_neg1"]), cbs),
                               g["out/codes_from_indices_with_neg1"], atol=TOL)
    np.testing.assert_allclose(vq.codes_to_latent(jnp.asarray(g["in/indices_with_neg1"]), cbs),
                               _ntd(g["out/codebook_entry_with_neg1"]), atol=TOL)


def test_decoding_codes_reproduces_z_q_and_no_recompile():
    cbs = jax.random.normal(jax.random.key(6), (4, 16, 8))
    z = jax.random.normal(jax.random.key(7), (2, 6, 8))

    @jax.jit
    @chex.assert_max_traces(n=1)  # a different num_active does not recompile
    def fn(z, n):
        return vq.residual_quantize(z, cbs, num_active=n)

    for n in (4, 2, 1):
        z_q, codes, _ = fn(z, n)
        np.testing.assert_allclose(vq.codes_to_latent(codes, cbs), z_q, atol=1e-5)
        assert np.all(np.asarray(codes[..., n:]) == -1)
        assert np.all(np.asarray(codes[..., :n]) >= 0)


def test_dropout_keeps_exactly_the_first_r_plus_1_layers():
    keys = jax.random.split(jax.random.key(8), 400)
    draw = jax.jit(jax.vmap(vq.sample_num_active, in_axes=(0, None, None)), static_argnums=1)
    n = np.asarray(draw(keys, 6, 0.5))
    assert n.min() >= 1 and n.max() <= 6
    assert set(np.unique(n[n < 6])) == {1, 2, 3, 4, 5}  # r in 0..4 seen
    assert 0.3 < np.mean(n < 6) < 0.6  # P(dropped) = 0.5 * 5/6 for r < 5
    assert np.all(np.asarray(draw(keys, 6, 0.0)) == 6)
    # The quantizer keeps exactly layers < n.
    cbs = jax.random.normal(jax.random.key(9), (6, 8, 4))
    z = jax.random.normal(jax.random.key(10), (3, 4))
    quant = jax.jit(lambda z, n: vq.residual_quantize(z, cbs, num_active=n)[1])
    for k in range(3):
        used = np.asarray(quant(z, int(n[k])) >= 0).all(axis=0)
        np.testing.assert_array_equal(used, np.arange(6) < n[k])


def test_ema_update_matches_hand_computation():
    key = jax.random.key(11)
    cb = jax.random.normal(key, (1, 4, 2))
    state = vq.CodebookState(cb, cb * 2.0, jnp.array([[2.0, 2.0, 2.0, 1.0]]), jnp.ones(1, bool))
    x = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    codes = jnp.array([[0], [0], [1], [1], [1]])
    new = jax.jit(lambda s, x, c: vq.ema_update(None, s, x, c, decay=0.9))(state, x[None], codes)
    s = np.asarray(state.code_sum[0]) * 0.9
    s[0] += 0.1 * (x[0] + x[1])
    s[1] += 0.1 * (x[2] + x[3] + x[4])
    c = np.array([2.0, 2.0, 2.0, 1.0]) * 0.9 + 0.1 * np.array([2, 3, 0, 0])
    np.testing.assert_allclose(new.code_sum[0], s, rtol=1e-6)
    np.testing.assert_allclose(new.code_count[0], c, rtol=1e-6)
    # codes 0..2 keep count >= 1 -> sum / count; code 3 (0.9 < 1) reset to row 3 of x.
    np.testing.assert_allclose(new.codebook[0, :3], s[:3] / c[:3, None], rtol=1e-6)
    np.testing.assert_allclose(new.codebook[0, 3], x[3], rtol=1e-6)


def test_ema_random_reset_and_dropped_layers_keep_state():
    state = vq.ema_init(2, 8, 3)
    z = jax.random.normal(jax.random.key(12), (4, 5, 3))
    fn = jax.jit(lambda k, s, z, n: vq.residual_quantize_ema(k, s, z, num_active=n,
                                                           temperature=0.5, reset="random"))
    _, codes, _, new, _ = fn(jax.random.key(13), state, z, 1)
    assert bool(new.initialized[0]) and not bool(new.initialized[1])
    np.testing.assert_array_equal(new.codebook[1], state.codebook[1])
    assert np.all(np.asarray(codes[..., 1]) == -1)
    again = fn(jax.random.key(13), state, z, 1)[3]
    np.testing.assert_array_equal(again.codebook, new.codebook)  # same key, same result
    # A random draw: initialised rows of layer 0 are distinct rows of the batch.
    pick = jax.jit(lambda k, x: vq.candidate_rows(k, x, 8, reset="random"))
    rows = np.asarray(pick(jax.random.key(14), z.reshape(-1, 3)))
    flat = np.asarray(z).reshape(-1, 3)
    match = [np.flatnonzero((flat == r).all(axis=1)) for r in rows]
    assert all(len(m) == 1 for m in match) and len({int(m[0]) for m in match}) == 8


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_input_messages():
    with pytest.raises(ValueError, match=r"codebooks: expected \[Q, K, D\]"):
        vq.residual_quantize(jnp.zeros((2, 4)), jnp.zeros((4, 4)))
    with pytest.raises(ValueError, match="z: expected last dim D=3"):
        vq.residual_quantize(jnp.zeros((2, 4)), jnp.zeros((1, 4, 3)))
    with pytest.raises(ValueError, match="reset: expected one of"):
        vq.ema_update(None, vq.ema_init(1, 2, 2), jnp.zeros((1, 3, 2)),
                      jnp.zeros((3, 1), int), reset="oldest")
    with pytest.raises(ValueError, match="temperature: expected > 0"):
        vq.gumbel_code(jax.random.key(0), jnp.zeros((2, 2)), jnp.zeros((3, 2)), temperature=0.0)


def test_gumbel_code_frequencies_follow_the_softmax_of_minus_distance():
    # 40,000 identical vectors, one key: every row gets its own noise, so the chosen codes are
    # 40,000 independent draws from softmax(-d / T). Each frequency within 5 standard errors.
    codebook = jnp.asarray([[0.0, 0.0], [0.5, 0.0], [1.0, 1.0], [-0.3, 0.2]])
    z = jnp.tile(jnp.asarray([[0.1, 0.1]]), (40_000, 1))
    codes = jax.jit(lambda k, z: vq.gumbel_code(k, z, codebook, temperature=0.5))(
        jax.random.key(3), z)
    d = np.sum((np.asarray(z[0]) - np.asarray(codebook)) ** 2, axis=1)
    p = np.exp(-d / 0.5) / np.sum(np.exp(-d / 0.5))
    freq = np.bincount(np.asarray(codes), minlength=4) / codes.size
    np.testing.assert_array_less(np.abs(freq - p), 5 * np.sqrt(p * (1 - p) / codes.size))
    other = vq.gumbel_code(jax.random.key(4), z, codebook, temperature=0.5)
    assert np.mean(np.asarray(other) != np.asarray(codes)) > 0.3  # keys give different draws
