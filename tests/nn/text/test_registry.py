"""Text-encoder registry and the shared input checks."""

from __future__ import annotations

import pytest

from tcat2m_jax.config import TextConfig
from tcat2m_jax.nn import text as te


def test_registry_names_and_unknown():
    assert {"minilm", "clip"} <= set(te.available_text_encoders())
    with pytest.raises(ValueError, match=r"text encoder 'bert9' is not registered.*'clip'"):
        te.get_text_encoder("bert9")


def test_register_custom():
    class Fake:
        name, identity, dim = "fake", "fake-0", 3

        def encode(self, texts):
            raise NotImplementedError

    te.register_text_encoder("fake_for_test", lambda **kw: Fake())
    try:
        enc = te.get_text_encoder("fake_for_test")
        assert isinstance(enc, te.TextEncoder)
    finally:
        te._REGISTRY.pop("fake_for_test")


def test_clip_without_weights_says_how_to_get_them():
    with pytest.raises(FileNotFoundError, match="no weights given.*ViT-B-32.pt.*random_init"):
        te.get_text_encoder("clip")
    with pytest.raises(FileNotFoundError, match="weights file not found: /nope/ViT-B-32.pt"):
        te.text_encoder_from_config(TextConfig(encoder="clip", weights="/nope/ViT-B-32.pt"))


def test_text_config_validation():
    with pytest.raises(ValueError, match="config text.encoder: expected a registered"):
        TextConfig(encoder="")
    with pytest.raises(ValueError, match="config text.weights"):
        TextConfig(weights="")


def test_check_texts():
    assert te.check_texts(("a", "b"), who="X") == ["a", "b"]
    with pytest.raises(ValueError, match=r"X.encode\(texts\): texts\[0\] is an empty caption"):
        te.check_texts([""], who="X")
    with pytest.raises(TypeError, match=r"texts\[1\] is int, expected str"):
        te.check_texts(["a", 3], who="X")


@pytest.mark.parametrize("n,expected", [(1, 16), (16, 16), (17, 32), (300, 256)])
def test_bucket(n, expected):
    assert te.bucket(n, minimum=16, maximum=256) == expected
