"""Length buckets (`transformer_train.length_buckets`, `TokenSet.batch`): each batch holds the
clips of one length group, cut to that group's longest clip, and every clip is drawn as often
as without buckets."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.train.token_cache import TokenSet

CLIPS, TOKENS = 120, 49


def token_set() -> TokenSet:
    rng = np.random.default_rng(0)
    lengths = rng.integers(10, TOKENS + 1, CLIPS).astype(np.int32)
    codes = rng.integers(0, 16, (CLIPS, TOKENS, 2)).astype(np.int32)
    codes = np.where(np.arange(TOKENS)[None, :, None] < lengths[:, None, None], codes, -1)
    return TokenSet(codes=codes, lengths=lengths, frames=4 * lengths,
                    category=np.zeros(CLIPS, np.int32), caption_start=np.arange(CLIPS),
                    caption_count=np.ones(CLIPS, np.int32),
                    text=rng.normal(size=(CLIPS, 3)).astype(np.float32))


def test_buckets_split_the_clips_by_length():
    tokens = token_set()
    groups = tokens.length_buckets(4)
    assert sorted(np.concatenate(groups).tolist()) == list(range(CLIPS))
    assert [len(g) for g in groups] == [30, 30, 30, 30]
    for shorter, longer in zip(groups, groups[1:], strict=False):
        assert tokens.lengths[shorter].max() <= tokens.lengths[longer].min()
    with pytest.raises(ValueError, match=r"length_buckets: expected 1\.\.120"):
        tokens.length_buckets(0)


def _clips(tokens: TokenSet, batch) -> list[int]:
    """The batch's clips: the rows of `text` it gathered (one caption per clip, in order)."""
    return [int(np.flatnonzero((tokens.text == c).all(1))[0]) for c in batch["cond"]]


def test_a_bucketed_batch_is_one_group_cut_to_its_longest_clip():
    tokens = token_set()
    groups = tokens.length_buckets(4)
    member = np.empty(CLIPS, np.int64)
    for k, g in enumerate(groups):
        member[g] = k
    counts, widths = np.zeros(CLIPS), set()
    for step in range(1500):
        batch = tokens.batch(7, step, 8, length_buckets=4)
        clips = _clips(tokens, batch)
        assert len(set(member[clips])) == 1 and len(set(clips)) == 8
        n = batch["codes"].shape[1]
        assert n == tokens.lengths[groups[member[clips[0]]]].max()
        np.testing.assert_array_equal(batch["codes"], tokens.codes[clips, :n])  # nothing cut
        widths.add(n)
        counts[clips] += 1
    assert widths == {int(tokens.lengths[g].max()) for g in groups}
    # 1500 x 8 draws: 100 per clip, a standard deviation of about 10
    assert counts.min() > 55 and counts.max() < 145


def test_bucketed_draws_are_stateless_and_one_bucket_is_the_plain_batch():
    tokens = token_set()
    a, b = tokens.batch(3, 11, 8, length_buckets=4), tokens.batch(3, 11, 8, length_buckets=4)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    plain, one = tokens.batch(3, 11, 8), tokens.batch(3, 11, 8, length_buckets=1)
    for key in plain:
        np.testing.assert_array_equal(plain[key], one[key])
    assert plain["codes"].shape[1] == TOKENS


def test_a_bucket_smaller_than_the_batch_is_refused():
    with pytest.raises(ValueError, match="length_buckets=8: the smallest bucket holds 15 clips, "
                                         "fewer than the batch of 16"):
        token_set().batch(0, 0, 16, length_buckets=8)
