"""TextFeatureCache: encodes each distinct caption once, across instances (runs), per identity."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.store.text_cache import TextFeatureCache


class CountingEncoder:
    """A deterministic fake `TextEncoder` (features from the text's bytes) counting its calls."""

    name = "fake"

    def __init__(self, identity: str = "fake-0001", dim: int = 4, context_length=None):
        self.identity, self.dim, self.context_length = identity, dim, context_length
        self.calls, self.texts_seen = 0, []

    def encode(self, texts):
        self.calls += 1
        self.texts_seen += list(texts)
        s = self.context_length or max(len(t) for t in texts) + 2
        tokens = np.zeros((len(texts), s, self.dim), np.float32)
        mask = np.zeros((len(texts), s), bool)
        for i, t in enumerate(texts):
            codes = np.frombuffer(t.encode(), np.uint8).astype(np.float32)
            tokens[i, :len(codes), :] = codes[:, None] + np.arange(self.dim)
            mask[i, :len(codes)] = True
        pooled = tokens.sum(1) / mask.sum(1, keepdims=True)
        return tokens, mask, pooled


TEXTS = ["a person walks", "someone jumps", "a person walks", "a cat"]


def test_second_run_does_not_re_encode(tmp_path):
    enc = CountingEncoder()
    cache = TextFeatureCache(tmp_path, enc, batch_size=2)
    t1, m1, p1 = cache.encode(TEXTS)
    assert enc.calls == 2 and sorted(enc.texts_seen) == sorted(set(TEXTS))  # deduplicated
    assert len(cache) == 3 and "a cat" in cache and "a dog" not in cache
    ref_t, ref_m, ref_p = enc.encode(TEXTS)
    enc.calls = 0
    np.testing.assert_array_equal(m1, ref_m[:, :m1.shape[1]])
    np.testing.assert_allclose(t1, ref_t[:, :t1.shape[1]])
    np.testing.assert_allclose(p1, ref_p)
    assert m1.shape[1] == max(len(t) for t in TEXTS)  # longest stored sequence

    cache.encode(TEXTS)
    assert enc.calls == 0  # same instance
    fresh = CountingEncoder()
    again = TextFeatureCache(tmp_path, fresh)  # "a new run": reads the index from disk
    t2, m2, p2 = again.encode(TEXTS[::-1])
    assert fresh.calls == 0
    np.testing.assert_array_equal(p2, p1[::-1])
    np.testing.assert_array_equal(t2, t1[::-1])
    np.testing.assert_array_equal(m2, m1[::-1])

    assert again.update(TEXTS + ["a dog"]) == 1 and fresh.texts_seen == ["a dog"]
    np.testing.assert_array_equal(again.pooled(["a dog", "a cat"])[1], p1[3])
    assert sorted(p.name for p in again.dir.iterdir() if p.is_dir()) == ["shard-00000",
                                                                          "shard-00001"]


def test_identity_separates_caches(tmp_path):
    TextFeatureCache(tmp_path, CountingEncoder("fake-0001")).encode(TEXTS)
    other = CountingEncoder("fake-0002")
    TextFeatureCache(tmp_path, other).encode(TEXTS)
    assert other.calls == 1  # new weights hash: nothing reused
    assert {p.name for p in tmp_path.iterdir()} == {"fake-0001", "fake-0002"}


def test_fixed_context_and_shards(tmp_path):
    enc = CountingEncoder(context_length=20)
    cache = TextFeatureCache(tmp_path, enc, shard_size=2, batch_size=8)
    tokens, mask, _ = cache.encode(TEXTS)
    assert tokens.shape == (4, 20, 4) and mask.shape == (4, 20)  # the encoder's S
    assert len(cache._index["shards"]) == 2


def test_pooled_only(tmp_path):
    enc = CountingEncoder()
    cache = TextFeatureCache(tmp_path, enc, store_tokens=False)
    np.testing.assert_allclose(cache.pooled(TEXTS), enc.encode(TEXTS)[2])
    with pytest.raises(ValueError, match="store_tokens=False; use .pooled"):
        cache.encode(TEXTS)
    with pytest.raises(ValueError, match="was built with store_tokens=False"):
        TextFeatureCache(tmp_path, CountingEncoder())


def test_errors(tmp_path):
    enc = CountingEncoder()
    cache = TextFeatureCache(tmp_path, enc)
    with pytest.raises(ValueError, match=r"texts\[1\] is an empty caption"):
        cache.encode(["a cat", ""])
    assert enc.calls == 0
    cache.encode(["a cat"])
    cache.index_path.write_text("{not json")
    with pytest.raises(ValueError, match=r"index.json is not valid JSON"):
        TextFeatureCache(tmp_path, CountingEncoder())
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="cache_dir .*file is a file"):
        TextFeatureCache(tmp_path / "file", enc)


def test_killed_run_leaves_valid_cache(tmp_path):
    class Dies(CountingEncoder):
        def encode(self, texts):
            if "boom" in texts:
                raise RuntimeError("killed")
            return super().encode(texts)

    cache = TextFeatureCache(tmp_path, Dies(), shard_size=1)
    with pytest.raises(RuntimeError, match="killed"):
        cache.encode(["a cat", "boom"])
    enc = CountingEncoder()
    resumed = TextFeatureCache(tmp_path, enc)
    assert "a cat" in resumed and enc.calls == 0
    resumed.encode(["a cat"])
    assert enc.calls == 0


def test_with_real_encoder(tmp_path):
    from tcat2m_jax.nn.text.clip import CLIPTextConfig, CLIPTextEncoder

    enc = CLIPTextEncoder.load(random_init=True, max_batch=4,
                               config=CLIPTextConfig(width=16, num_layers=1, num_heads=2,
                                                     embed_dim=8))
    tokens, mask, pooled = TextFeatureCache(tmp_path, enc).encode(["a person walks", "a cat"])
    ref = enc.encode(["a person walks", "a cat"])
    for a, b in zip((tokens, mask, pooled), ref, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)
    assert (tmp_path / enc.identity / "index.json").is_file()
