"""The official loader's crops in the token cache (`train/token_cache.py`, `random_crop`): every
crop it can draw is enumerated and tokenized, and batches draw them as it does (the coin, then a
uniform start)."""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.train.token_cache import DOUBLE_PROB, build_token_set, crop_variants

MAX_FRAMES = 24


def test_crop_variants_are_every_start_of_both_lengths():
    rows = crop_variants(np.array([21, 24]), 4, MAX_FRAMES)
    expected = [(0, s, 20) for s in range(2)] + [(0, s, 16) for s in range(6)] \
        + [(1, 0, 24)] + [(1, s, 20) for s in range(5)]
    assert rows.tolist() == [list(r) for r in expected]
    # a clip longer than the longest motion: both crops capped, starting anywhere in it
    assert crop_variants(np.array([26]), 4, MAX_FRAMES).tolist() == \
        [[0, s, 24] for s in range(3)] + [[0, s, 20] for s in range(7)]
    with pytest.raises(ValueError, match="clip 0: 5 frames, too short"):
        crop_variants(np.array([5]), 4, MAX_FRAMES)


class _Tokenizer:
    """codes[b, n, q] = round(feature 0 at frame 4n of the crop) + q: a shifted crop, other
    codes."""

    def tokenize(self, motion, codebook):
        n = motion.shape[1] // 4
        base = jnp.round(motion[:, ::4][:, :n, 0]).astype(jnp.int32)
        return base[..., None] + jnp.arange(codebook.shape[0])[None, None]


class _Dataset:
    """Clips whose feature 0 counts frames (10 * clip + frame), read like MotionDataset."""

    def __init__(self, frames):
        self.config = SimpleNamespace(unit_length=4, max_motion_length=MAX_FRAMES)
        self.clips = [SimpleNamespace(id=str(i), captions=[SimpleNamespace(text=f"c{i}")],
                                      motion=np.stack([100.0 * i + np.arange(n),
                                                       np.zeros(n)], 1).astype(np.float32))
                      for i, n in enumerate(frames)]

    def iter_batches(self, batch_size):
        for first in range(0, len(self.clips), batch_size):
            clips = self.clips[first:first + batch_size]
            cut = np.array([min(c.motion.shape[0] // 4 * 4, MAX_FRAMES) for c in clips])
            x = np.zeros((len(clips), MAX_FRAMES, 2), np.float32)
            for k, (c, n) in enumerate(zip(clips, cut, strict=True)):
                x[k, :n] = c.motion[:n]
            yield {"motion": x, "length": cut, "category": np.zeros(len(clips), np.int32)}


class _TextCache:
    encoder = SimpleNamespace(identity="enc")

    def pooled(self, captions):
        return np.ones((len(captions), 3), np.float32)


@pytest.fixture(scope="module")
def tokens():
    return build_token_set(_Dataset([21, 24, 26, 19]), _Tokenizer(), jnp.zeros((2, 4, 1)),
                           _TextCache(), batch_size=3, crops=True)


def test_each_crop_is_tokenized_from_its_own_start(tokens):
    rows = crop_variants(np.array([21, 24, 26, 19]), 4, MAX_FRAMES)
    assert tokens.variant_codes.shape == (len(rows), MAX_FRAMES // 4, 2)
    for v, (clip, start, length) in enumerate(rows):
        n = length // 4
        expected = 100 * clip + start + 4 * np.arange(n)
        np.testing.assert_array_equal(tokens.variant_codes[v, :n, 0], expected)
        np.testing.assert_array_equal(tokens.variant_codes[v, :n, 1], expected + 1)
        assert np.all(tokens.variant_codes[v, n:] == -1) and tokens.variant_lengths[v] == n
    # the clip's own tokens (frame 0, whole units) are its first crop
    np.testing.assert_array_equal(tokens.variant_codes[tokens.variant_start], tokens.codes)
    assert tokens.single_count.tolist() == [2, 1, 3, 4]
    assert tokens.double_count.tolist() == [6, 5, 7, 8]


def test_random_crop_batches_draw_the_official_crops(tokens):
    plain = tokens.batch(3, 5, 8)
    a, b = tokens.batch(3, 5, 8, random_crop=True), tokens.batch(3, 5, 8, random_crop=True)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])  # stateless: (seed, step) decides
    np.testing.assert_array_equal(a["cond"], plain["cond"])
    draws = [tokens.batch(0, s, 16, random_crop=True) for s in range(300)]
    shorter = np.concatenate([tokens.batch(0, s, 16)["frames"] - d["frames"]
                              for s, d in enumerate(draws)])
    assert set(np.unique(shorter)) == {0, 4}
    # 4800 draws: the share's standard deviation is 0.007
    assert abs(np.mean(shorter == 4) - DOUBLE_PROB) < 0.03
    starts = {int(d["codes"][k, 0, 0]) for d in draws for k in range(16)}
    # first codes 100 * clip + start: every start of both crop lengths of every clip is drawn
    assert starts == {100 * c + s for c, n in enumerate([21, 24, 26, 19])
                      for s in range(n - min(n // 4 * 4 - 4, MAX_FRAMES) + 1)}


def test_random_crop_needs_the_crops():
    bare = build_token_set(_Dataset([21, 24]), _Tokenizer(), jnp.zeros((2, 4, 1)), _TextCache())
    assert not bare.has_crops
    with pytest.raises(ValueError, match="built without the crops"):
        bare.batch(0, 0, 2, random_crop=True)
