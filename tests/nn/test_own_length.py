"""`nn.own_length.map_at_lengths`: each row of a padded batch computed as if it were alone.

The regression it guards: the tokenizer's convolutions and KCB attention see a clip's padding,
so a clip reconstructed inside a batch padded to the longest differed from the same clip alone
(docs/quality.md, "Padding"). Every path that tokenizes or decodes a batch of clips of
different lengths (evaluation, the token cache, generation) goes through `map_at_lengths`.
"""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import DataConfig, VQConfig
from tcat2m_jax.eval.run_eval import _tokenizer_reconstructor
from tcat2m_jax.nn.own_length import independent_rows, map_at_lengths
from tcat2m_jax.nn.rvq_vae import RVQVAE


def _suffix_sum(x):
    """[B, T, ...] -> sum over t' >= t: every step depends on what follows it (like padding)."""
    return np.flip(np.cumsum(np.flip(np.asarray(x), 1), 1), 1)


def test_rows_equal_their_own_length_result_and_padding_would_not():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(11, 12, 3)).astype(np.float32)
    lengths = np.asarray([12, 3, 7, 7, 12, 1, 3, 7, 7, 7, 7])  # a group larger than the chunk
    calls = []

    def fn(batch):
        calls.append(batch.shape)
        return _suffix_sum(batch)

    out = map_at_lengths(fn, x, lengths, chunk=4, fill=-5.0)
    for b, n in enumerate(lengths):
        np.testing.assert_allclose(out[b, :n], _suffix_sum(x[b:b + 1, :n])[0], rtol=1e-6)
        assert np.all(out[b, n:] == -5.0)
    assert {s[0] for s in calls} == {4}  # chunks of one row count: one program per length
    padded = _suffix_sum(x)
    assert not np.allclose(padded[1, :3], out[1, :3])  # the padded batch is what it fixes


@pytest.mark.parametrize("ratio", [4, Fraction(1, 4)])
def test_ratio_scales_lengths(ratio):
    x = np.arange(2 * 16, dtype=np.float32).reshape(2, 16, 1)
    lengths = np.asarray([16, 8]) if ratio == Fraction(1, 4) else np.asarray([4, 2])
    x = x[:, :16 if ratio == Fraction(1, 4) else 4]

    def fn(batch):
        if ratio == 4:
            return np.repeat(batch, 4, axis=1)
        return batch[:, ::4]

    out = map_at_lengths(fn, x, lengths, ratio=ratio, fill=-1)
    assert out.shape[1] == int(x.shape[1] * ratio)
    n1 = int(lengths[1] * ratio)
    np.testing.assert_array_equal(out[1, :n1], fn(x[1:2, :lengths[1]])[0])
    assert np.all(out[1, n1:] == -1)


@pytest.mark.parametrize("lengths, match", [
    ([3, 0], "1..5"), ([3, 6], "1..5"), ([3], "one length per row"), ([3, 2], "not an integer"),
])
def test_bad_lengths_are_refused(lengths, match):
    x = np.zeros((2, 5, 1), np.float32)
    with pytest.raises(ValueError, match=match):
        map_at_lengths(lambda b: b[:, ::4], x, lengths, ratio=Fraction(1, 4))


def test_fn_with_the_wrong_output_length_is_named():
    with pytest.raises(ValueError, match="fn: returned 2 steps for 4 input steps"):
        map_at_lengths(lambda b: b[:, :2], np.zeros((1, 4, 1)), [4])


def _tokenizer():
    vq = VQConfig(width=32, code_dim=16, depth=1, num_codes=16, num_quantizers=2, kcb_layers=1,
                  kcb_heads=2, kcb_ff_dim=32, use_kcb=True)
    data = DataConfig()
    model = RVQVAE(vq, data, rngs=nnx.Rngs(3))
    books = jax.random.normal(jax.random.key(1), (2, 16, 16))
    return model, books, data.feature_dim


def test_a_padded_clip_reconstructs_as_it_does_alone():
    """The evaluation's reconstruction of clips padded to the batch's longest equals each clip
    reconstructed alone at its own length; decoding the padded batch as one does not."""
    model, books, f = _tokenizer()
    rng = np.random.default_rng(4)
    lengths = np.asarray([48, 20, 32])
    raw = np.zeros((3, 48, f), np.float32)
    for b, n in enumerate(lengths):
        raw[b, :n] = rng.normal(size=(n, f))
    reconstruct = _tokenizer_reconstructor(SimpleNamespace(vq_model=model, codebook=books))
    recon = reconstruct(raw, lengths)
    mean = np.asarray(model.mean[...]).reshape(1, 1, -1)
    std = np.asarray(model.std[...]).reshape(1, 1, -1)
    whole = np.asarray(model((raw - mean) / std, books)["recon"]) * std + mean
    for b, n in enumerate(lengths):
        alone = np.asarray(model(jnp.asarray((raw[b:b + 1, :n] - mean) / std), books)["recon"])
        np.testing.assert_allclose(recon[b, :n], alone[0] * std[0] + mean[0], atol=1e-4)
    assert np.abs(whole[1, :20] - recon[1, :20]).max() > 1e-2  # padding changed it before


def test_batch_attention_tokenizers_run_the_batch_whole():
    """The official batch-axis KCB attention mixes rows, so such a tokenizer decodes the padded
    batch in one call, as the official code does (the golden parity of the import holds)."""
    assert independent_rows(VQConfig())
    assert not independent_rows(VQConfig(official_kcb_batch_attention=True))
    assert independent_rows(VQConfig(official_kcb_batch_attention=True, use_kcb=False))
    x = np.random.default_rng(1).normal(size=(3, 8, 2)).astype(np.float32)
    calls = []

    def fn(batch):
        calls.append(batch.shape)
        return _suffix_sum(batch)

    out = map_at_lengths(fn, x, [8, 4, 2], fill=0.0, rows_independent=False)
    assert calls == [(3, 8, 2)]
    np.testing.assert_allclose(out[1, :4], _suffix_sum(x)[1, :4])
    assert np.all(out[1, 4:] == 0.0) and np.all(out[2, 2:] == 0.0)
