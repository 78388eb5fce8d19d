"""Samplers with fake logits functions (docs/design.md section 5; MoMask's generate loops)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.ops.sampling import (
    classifier_free_guidance,
    masked_decode,
    masked_inpaint,
    residual_decode,
    sample_logits,
    top_k_filter,
)

K = 16  # codes; mask id 16, pad id 17


def prefer(code, strength=20.0):
    def fn(ids, drop_cond):
        return jnp.broadcast_to(strength * jax.nn.one_hot(code, K), ids.shape + (K,))
    return fn


def test_top_k_filter_keeps_the_top_share():
    logits = jax.random.normal(jax.random.key(0), (3, 30))
    # MoMask's k = math.floor((1 - thres) * K) in Python floats ((1 - 0.9) * 30 = 2.99.. -> 2).
    k = math.floor((1 - 0.9) * 30)
    out = np.asarray(top_k_filter(logits, 0.9))
    kept = np.isfinite(out)
    assert np.all(kept.sum(-1) == k)
    topk = np.argsort(-np.asarray(logits), axis=-1)[:, :k]
    assert np.all(np.take_along_axis(kept, topk, -1))
    np.testing.assert_array_equal(out[kept], np.asarray(logits)[kept])
    np.testing.assert_array_equal(top_k_filter(logits, 0.0), logits)
    assert np.all(np.isfinite(top_k_filter(logits, 0.99)).sum(-1) == 1)  # at least one
    with pytest.raises(ValueError, match="topk_ratio"):
        top_k_filter(logits, 1.0)


@pytest.mark.parametrize("gumbel", [True, False])
def test_sample_logits_distribution_and_greedy(gumbel):
    logits = jnp.log(jnp.array([0.2, 0.5, 0.3]))
    draws = sample_logits(jax.random.key(1), jnp.broadcast_to(logits, (20000, 3)),
                          temperature=1.0, gumbel=gumbel)
    freq = np.bincount(np.asarray(draws), minlength=3) / 20000
    np.testing.assert_allclose(freq, [0.2, 0.5, 0.3], atol=0.015)
    # temperature 2 flattens: p ~ sqrt(p0).
    draws = sample_logits(jax.random.key(2), jnp.broadcast_to(logits, (20000, 3)),
                          temperature=2.0, gumbel=gumbel)
    p = np.sqrt([0.2, 0.5, 0.3])
    np.testing.assert_allclose(np.bincount(np.asarray(draws), minlength=3) / 20000, p / p.sum(),
                               atol=0.015)
    greedy = sample_logits(jax.random.key(3), jnp.broadcast_to(logits, (50, 3)),
                           temperature=0.0, gumbel=gumbel)
    assert np.all(np.asarray(greedy) == 1)


def test_classifier_free_guidance_formula():
    c, u = jnp.array([1.0, 3.0]), jnp.array([0.5, 4.0])
    np.testing.assert_allclose(classifier_free_guidance(c, u, 4.0), u + 4 * (c - u))
    np.testing.assert_array_equal(classifier_free_guidance(c, u, 1.0), c)


def test_decode_fills_preferred_code_pads_and_compiles_once():
    calls = []

    def fn(ids, drop_cond):
        calls.append(ids.shape)
        return prefer(5)(ids, drop_cond)

    # cond_scale 1: a single un-doubled call per step.
    f = jax.jit(lambda key, l: masked_decode(key, fn, l, seq_len=10, steps=4, cond_scale=1.0))
    for seed, lengths in ((0, np.array([7, 3, 10])), (1, np.array([1, 10, 4]))):
        out = np.asarray(f(jax.random.key(seed), jnp.asarray(lengths)))
        valid = np.arange(10)[None] < lengths[:, None]
        assert np.all(out[valid] == 5)
        assert np.all(out[~valid] == K + 1)
    assert f._cache_size() == 1  # new key and lengths: no recompile
    assert calls[-1] == (3, 10)


def _schedule(lengths, steps):
    t = np.linspace(0, 1, steps, dtype=np.float32)
    g = np.cos(np.float32(np.pi) * t / np.float32(2)).astype(np.float32)
    n = np.round(g[:, None] * np.asarray(lengths, np.float32)[None]).astype(int)
    return np.maximum(n, 1)


def _decode_recorded(lengths, steps, **kw):
    """A decode whose confidence rises with position (logits for code 2 grow with the index):
    the codes [B, 10] and the ids [2B, 10] the model saw at each step ([cond; uncond])."""
    seen = []

    def fn(ids, drop_cond):
        jax.debug.callback(lambda x: seen.append(np.asarray(x)), ids, ordered=True)
        pos = jnp.arange(ids.shape[1], dtype=jnp.float32)
        return jnp.broadcast_to(((pos[:, None] + 1) * 0.5) * jax.nn.one_hot(2, K)[None],
                                ids.shape + (K,))

    out = jax.jit(lambda key, l: masked_decode(key, fn, l, seq_len=10, steps=steps,
                                               cond_scale=3.0, temperature=0.0, **kw))(
        jax.random.key(0), jnp.asarray(lengths))
    jax.effects_barrier()
    return np.asarray(out), seen


def test_masked_count_follows_schedule_and_remasks_least_confident():
    lengths = np.array([7, 10, 3])
    steps = 5
    out, seen = _decode_recorded(lengths, steps)
    assert len(seen) == steps
    expected = _schedule(lengths, steps)
    for s, ids in enumerate(seen):
        assert ids.shape == (6, 10)  # one batched call: [cond; uncond]
        np.testing.assert_array_equal(ids[:3], ids[3:])
        is_mask = ids[:3] == K
        np.testing.assert_array_equal(is_mask.sum(1), expected[s], err_msg=f"step {s}")
        # The least confident are the lowest positions: masked = a prefix of each sample.
        for b in range(3):
            np.testing.assert_array_equal(is_mask[b], np.arange(10) < expected[s, b])
        assert np.all(ids[:3][np.arange(10)[None] >= lengths[:, None]] == K + 1)
    assert np.all(out[np.arange(10)[None] < lengths[:, None]] == 2)


def test_choice_temperature_randomises_which_tokens_are_kept():
    """MaskGIT's choice noise changes which positions a step re-masks, never how many, nor the
    sampled codes; 0 is the plain lowest-confidence rule (a prefix here)."""
    lengths = np.array([10, 10, 10, 10])
    steps = 4
    expected = _schedule(lengths, steps)
    out0, seen0 = _decode_recorded(lengths, steps)
    out1, seen1 = _decode_recorded(lengths, steps, choice_temperature=50.0)
    plain = [ids[:4] == K for ids in seen0]
    noisy = [ids[:4] == K for ids in seen1]
    prefix = [np.all(m == (np.arange(10)[None] < expected[s][:, None]))
              for s, m in enumerate(noisy)]
    for s in range(steps):
        np.testing.assert_array_equal(plain[s].sum(1), expected[s])
        np.testing.assert_array_equal(noisy[s].sum(1), expected[s], err_msg=f"step {s}")
    assert all(np.all(m == (np.arange(10)[None] < expected[s][:, None]))
               for s, m in enumerate(plain))
    # Step 1 re-masks expected[1] = 7 of 10 by noisy rank: a prefix by chance in 1 of
    # C(10, 7) = 120 draws per row, all four rows with probability 120**-4.
    assert not prefix[1]
    np.testing.assert_array_equal(out0, out1)
    np.testing.assert_array_equal(out1, 2)


def test_left_to_right_order_keeps_the_earliest_positions():
    """`order="left_to_right"`: a step keeps the earliest predicted positions whatever their
    confidence (here confidence rises with position, so "confidence" keeps the latest): the
    masked positions are a suffix of each row's valid ones, as many as the schedule says."""
    lengths = np.array([7, 10, 3])
    steps = 5
    expected = _schedule(lengths, steps)
    out, seen = _decode_recorded(lengths, steps, order="left_to_right")
    for s, ids in enumerate(seen):
        is_mask = ids[:3] == K
        for b in range(3):
            suffix = (np.arange(10) >= lengths[b] - expected[s, b]) & (np.arange(10) < lengths[b])
            np.testing.assert_array_equal(is_mask[b], suffix, err_msg=f"step {s} row {b}")
    assert np.all(out[np.arange(10)[None] < lengths[:, None]] == 2)
    with pytest.raises(ValueError, match="order: expected one of confidence, left_to_right"):
        _decode_recorded(lengths, steps, order="random")


def test_equal_lengths_shares_the_first_unconditioned_pass():
    """Same codes as the plain decode; the first call gets B + 1 rows, the others 2B."""
    shapes = []

    def fn(ids, drop_cond):
        jax.debug.callback(lambda s: shapes.append(tuple(s)), jnp.asarray(ids.shape),
                           ordered=True)
        # Row-wise logits that depend on the ids, the position and the condition flag.
        seen = jnp.cumsum(jax.nn.one_hot(ids, K + 2)[..., :K], axis=1)
        pos = jnp.arange(ids.shape[1], dtype=jnp.float32)[None, :, None]
        flag = jnp.where(drop_cond, 0.7, -0.3)[:, None, None]
        return jnp.sin(3.0 * seen + pos * jnp.arange(K)[None, None] + flag)

    lengths = jnp.array([8, 8, 8, 8])
    run = jax.jit(lambda key, eq: masked_decode(key, fn, lengths, seq_len=8, steps=5,
                                                cond_scale=3.0, gumbel=True,
                                                equal_lengths=eq), static_argnums=1)
    for seed in range(3):
        shapes.clear()
        shared = np.asarray(run(jax.random.key(seed), True))
        jax.effects_barrier()
        assert shapes == [(5, 8)] + [(8, 8)] * 4
        np.testing.assert_array_equal(shared, np.asarray(run(jax.random.key(seed), False)))
    with pytest.raises(ValueError, match="equal_lengths=True but the lengths differ"):
        masked_decode(jax.random.key(0), fn, jnp.array([8, 7]), seq_len=8, equal_lengths=True)
    with pytest.raises(ValueError, match=r"leading dim B\+1=5"):
        masked_decode(jax.random.key(0), lambda ids, d: fn(ids, d)[:4], lengths, seq_len=8,
                      equal_lengths=True)


def test_guidance_uses_the_drop_cond_half():
    def fn(ids, drop_cond):
        pref = jnp.where(drop_cond, 2, 1)  # cond prefers code 1, uncond code 2
        logits = 3.0 * jax.nn.one_hot(pref, K)[:, None, :] + 1.0 * jax.nn.one_hot(3, K)[None, None]
        return jnp.broadcast_to(logits, ids.shape + (K,))

    lengths = jnp.array([4, 6])
    # cond_scale traced: one compile for both scales.
    decode = jax.jit(lambda scale: masked_decode(jax.random.key(0), fn, lengths, seq_len=6,
                                                 steps=3, temperature=0.0, cond_scale=scale))
    cond, uncond = np.asarray(decode(4.0)), np.asarray(decode(0.0))
    assert np.all(cond[0, :4] == 1) and np.all(cond[1] == 1)
    assert np.all(uncond[0, :4] == 2) and np.all(uncond[1] == 2)


def test_inpainting_keeps_fixed_tokens():
    codes = jnp.array([[1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 11, 12]])
    fixed = jnp.array([[True, True, False, False, True, True],
                       [False, True, True, True, True, True]])
    lengths = jnp.array([6, 4])
    out = np.asarray(masked_inpaint(jax.random.key(0), prefer(0), codes, fixed, lengths,
                                    steps=4, cond_scale=4.0))
    np.testing.assert_array_equal(out[0], [1, 2, 0, 0, 5, 6])
    np.testing.assert_array_equal(out[1], [0, 8, 9, 10, K + 1, K + 1])


def test_residual_decode_layers_see_history_only():
    q_layers = 4
    calls = []

    def fn(codes, q, drop_cond):
        calls.append(codes.shape)
        # Preferred code = 2 + number of non-pad layers at the position (pad id = K):
        # equals q + 2 only if layers < q are filled and layers >= q are pad.
        filled = (codes != K).sum(-1)
        return 10.0 * jax.nn.one_hot(filled + 2, K + 1)

    base = jnp.array([[3, 3, 3, 3, 3], [4, 4, 4, 4, 4]])
    lengths = jnp.array([5, 2])
    out = np.asarray(residual_decode(jax.random.key(0), fn, base, lengths,
                                     num_quantizers=q_layers, num_codes=K, cond_scale=5.0))
    assert out.shape == (2, 5, q_layers) and calls[0] == (4, 5, q_layers)
    valid = np.arange(5)[None] < np.asarray(lengths)[:, None]
    np.testing.assert_array_equal(out[..., 0][valid], np.asarray(base)[valid])
    for q in range(1, q_layers):
        assert np.all(out[..., q][valid] == q + 2), q
    assert np.all(out[~valid] == K)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_arguments():
    with pytest.raises(ValueError, match="steps"):
        masked_decode(jax.random.key(0), prefer(1), jnp.array([3]), seq_len=4, steps=0)
    with pytest.raises(ValueError, match="lengths"):
        masked_decode(jax.random.key(0), prefer(1), jnp.array([[3]]), seq_len=4)
    with pytest.raises(ValueError, match="fixed"):
        masked_inpaint(jax.random.key(0), prefer(1), jnp.zeros((1, 4), jnp.int32),
                       jnp.zeros((1, 3), bool), jnp.array([3]))
    with pytest.raises(ValueError, match="choice_temperature"):
        masked_decode(jax.random.key(0), prefer(1), jnp.array([3]), seq_len=4,
                      choice_temperature=-1.0)
    with pytest.raises(ValueError, match="2B"):
        masked_decode(jax.random.key(0), lambda ids, d: jnp.zeros((1, 4, K)), jnp.array([3]),
                      seq_len=4)


def test_generation_config_keywords_are_the_samplers_parameters():
    """`GenerationConfig.base_kwargs` / `residual_kwargs` (the pipeline's one static settings
    argument, unpacked once) name parameters of the samplers, with the config's values."""
    import inspect

    from tcat2m_jax.config import GenerationConfig
    from tcat2m_jax.ops import sampling

    g = GenerationConfig(steps=3, cond_scale=2.5, res_cond_scale=1.5, temperature=0.5,
                         topk_ratio=0.8, gumbel_sample=False)
    for fn, kwargs in ((sampling.masked_decode, g.base_kwargs()),
                       (sampling.masked_inpaint, g.base_kwargs()),
                       (sampling.residual_decode, g.residual_kwargs())):
        assert set(kwargs) <= set(inspect.signature(fn).parameters), fn.__name__
    assert g.base_kwargs() == dict(steps=3, cond_scale=2.5, temperature=0.5, topk_ratio=0.8,
                                   gumbel=False, choice_temperature=0.0, order="confidence")
    assert g.residual_kwargs() == dict(cond_scale=1.5, temperature=0.5, topk_ratio=0.8)
    assert hash(g) == hash(GenerationConfig(steps=3, cond_scale=2.5, res_cond_scale=1.5,
                                            temperature=0.5, topk_ratio=0.8,
                                            gumbel_sample=False))  # a valid static argument
