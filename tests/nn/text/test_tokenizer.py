"""CLIP BPE tokenizer: known ids, truncation, pre-tokenisation, errors."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.nn.text.clip_tokenizer import CLIPTokenizer, byte_symbols, find_vocab, pre_tokenize


@pytest.fixture(scope="module")
def tok() -> CLIPTokenizer:
    return CLIPTokenizer.load()


def test_known_ids(tok):
    # Expected ids: OpenAI CLIP README example `clip.tokenize(["a diagram", "a dog", "a cat"])`
    # (github.com/openai/CLIP), start 49406 / end 49407.
    ids, mask = tok(["a diagram", "a dog", "a cat"])
    assert ids.shape == (3, 77) and ids.dtype == np.int32 and mask.dtype == bool
    np.testing.assert_array_equal(ids[:, :4], [[49406, 320, 22697, 49407],
                                               [49406, 320, 1929, 49407],
                                               [49406, 320, 2368, 49407]])
    assert not ids[:, 4:].any()
    np.testing.assert_array_equal(mask.sum(1), [4, 4, 4])
    assert tok.vocab_size == 49408


def test_cleaning_and_case(tok):
    # Lower-casing, HTML entities and whitespace collapse give the same ids.
    assert tok.encode("A  Diagram\n") == tok.encode("a diagram")
    assert tok.encode("walk &amp; run") == tok.encode("walk & run")
    assert tok.encode("he\u2019s \u201cfast\u201d") == tok.encode('he\'s "fast"')


def test_truncation_keeps_eot(tok):
    ids, mask = tok(["walk " * 100])
    assert mask.all()
    assert ids[0, 0] == tok.sot_id and ids[0, -1] == tok.eot_id
    assert (ids[0] == tok.eot_id).sum() == 1
    short, _ = tok(["walk " * 100], context_length=8)
    assert short.shape == (1, 8) and short[0, -1] == tok.eot_id


def test_pre_tokenize_matches_clip_pattern():
    # CLIP's pattern: contractions, letter runs, single digits, other non-space runs.
    assert pre_tokenize("it's 2024!! ok") == ["it", "'s", "2", "0", "2", "4", "!!", "ok"]
    assert pre_tokenize("café—x") == ["café", "—", "x"]
    assert pre_tokenize("<|endoftext|>a") == ["<|endoftext|>", "a"]


def test_decode_round_trip(tok):
    text = "a person walks forward, then turns around! it's 2 fast. café"
    assert tok.decode(tok.encode(text)) == text.replace(",", " ,").replace("!", " !") \
        .replace("'s", " 's").replace(".", " .")


def test_byte_symbols_is_a_bijection():
    table = byte_symbols()
    assert sorted(table) == list(range(256)) and len(set(table.values())) == 256


def test_errors(tok, tmp_path):
    with pytest.raises(ValueError, match=r"texts\[1\] is an empty caption"):
        tok(["a dog", "   "])
    with pytest.raises(TypeError, match="wrap one caption in a list"):
        tok("a dog")
    with pytest.raises(ValueError, match="texts is empty"):
        tok([])
    with pytest.raises(FileNotFoundError, match="vocabulary file not found: .*nope.txt.gz"):
        find_vocab(tmp_path / "nope.txt.gz")
