"""CLIP text tower: loaders (Hugging Face and OpenAI layouts), causality, EOT pooling, errors.

Parity with the Hugging Face PyTorch model is in `test_clip_hf.py` (needs torch).
"""

from __future__ import annotations

import numpy as np
import pytest
from safetensors.numpy import save_file

from tcat2m_jax.nn.text import get_text_encoder
from tcat2m_jax.nn.text.clip import (
    CLIPTextConfig,
    CLIPTextEncoder,
    random_hf_state,
    read_clip_weights,
)

TINY = CLIPTextConfig(width=32, num_layers=2, num_heads=4, embed_dim=24)
TEXTS = ["a person walks", "someone jumps twice then sits down", "a cat"]


def hf_to_openai(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The inverse renaming (OpenAI `model.py` names), written independently of the loader."""
    p = "text_model."
    out = {"token_embedding.weight": state[p + "embeddings.token_embedding.weight"],
           "positional_embedding": state[p + "embeddings.position_embedding.weight"],
           "ln_final.weight": state[p + "final_layer_norm.weight"],
           "ln_final.bias": state[p + "final_layer_norm.bias"],
           "text_projection": state["text_projection.weight"].T.copy(),
           "logit_scale": np.float32(4.6), "visual.proj": np.zeros((4, 4), np.float32)}
    i = 0
    while f"{p}encoder.layers.{i}.layer_norm1.weight" in state:
        s, d = f"{p}encoder.layers.{i}.", f"transformer.resblocks.{i}."
        for a, b in [("layer_norm1", "ln_1"), ("layer_norm2", "ln_2"), ("mlp.fc1", "mlp.c_fc"),
                     ("mlp.fc2", "mlp.c_proj"), ("self_attn.out_proj", "attn.out_proj")]:
            for t in ("weight", "bias"):
                out[f"{d}{b}.{t}"] = state[f"{s}{a}.{t}"]
        for t in ("weight", "bias"):
            out[f"{d}attn.in_proj_{t}"] = np.concatenate(
                [state[f"{s}self_attn.{x}_proj.{t}"] for x in "qkv"])
        i += 1
    return out


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clip")
    state = random_hf_state(TINY)
    save_file(state, str(folder / "model.safetensors"))
    np.savez(folder / "openai.npz", **hf_to_openai(state))
    return folder


@pytest.fixture(scope="module")
def encoder(weights):
    return get_text_encoder("clip", weights=str(weights), num_heads=4, max_batch=4)


def test_config_read_from_weights(weights, encoder):
    cfg = encoder.cfg
    assert (cfg.width, cfg.num_layers, cfg.embed_dim, cfg.context_length) == (32, 2, 24, 77)
    assert cfg.num_heads == 4
    assert CLIPTextEncoder.load(weights=weights).cfg.num_heads == 1  # default: width // 64, >= 1
    assert encoder.identity.startswith("clip-") and encoder.dim == 24


def test_openai_and_hf_layouts_agree(weights, encoder):
    hf = encoder  # read from weights / "model.safetensors"
    oa = CLIPTextEncoder.load(weights=weights / "openai.npz", num_heads=4, max_batch=4)
    t1, m1, p1 = hf.encode(TEXTS)
    t2, m2, p2 = oa.encode(TEXTS)
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_allclose(t1, t2, atol=1e-6)
    np.testing.assert_allclose(p1, p2, atol=1e-6)
    assert hf.identity != oa.identity  # identity follows the file


def test_shapes_eot_pooling_and_causality():
    enc = CLIPTextEncoder.load(random_init=True, config=TINY, seed=1, max_batch=4)
    tokens, mask, pooled = enc.encode(TEXTS)
    assert tokens.shape == (3, 77, 32) and mask.shape == (3, 77) and pooled.shape == (3, 24)
    assert not tokens[~mask].any()
    ids, _ = enc.tokenizer(TEXTS)
    hidden, pool = enc.forward(enc.params, ids, mask)  # all 77 positions
    hidden = np.asarray(hidden)
    # encode ran only the first 16 positions (causal: the same features).
    assert enc.forward._cache_size() == 2
    np.testing.assert_allclose(tokens, hidden, atol=1e-5)
    np.testing.assert_allclose(pooled, np.asarray(pool), atol=1e-5)
    eot = (ids == 49407).argmax(1)
    proj = np.asarray(enc.params["text_projection"][...])
    np.testing.assert_allclose(np.asarray(pool), hidden[np.arange(3), eot] @ proj, atol=1e-5)
    # Causal: "a person walks" is a prefix of "a person walks fast": equal hidden states up to
    # "walks"; different after.
    hidden, _ = enc.forward(enc.params, *enc.tokenizer(["a person walks",
                                                         "a person walks fast"]))
    h1, h2 = np.asarray(hidden)
    np.testing.assert_allclose(h1[:4], h2[:4], atol=1e-5)
    assert np.abs(np.asarray(h1)[4] - np.asarray(h2)[4]).max() > 1e-3


def test_batch_invariant_and_no_recompile(encoder):
    t1, _, p1 = encoder.encode(TEXTS)
    n = encoder.forward._cache_size()
    t2, _, p2 = encoder.encode(TEXTS[::-1])
    assert encoder.forward._cache_size() == n
    np.testing.assert_allclose(p2[::-1], p1, atol=1e-5)
    np.testing.assert_allclose(t2[::-1], t1, atol=1e-5)
    _, _, p5 = encoder.encode(TEXTS + TEXTS[:2])  # 5 > max_batch 4: two chunks
    np.testing.assert_allclose(p5[3:], p1[:2], atol=1e-5)


def test_errors(tmp_path, encoder):
    with pytest.raises(FileNotFoundError, match=rf"weights file not found: {tmp_path}/x.pt"):
        CLIPTextEncoder.load(weights=tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError, match=rf"{tmp_path} holds no model.safetensors"):
        CLIPTextEncoder.load(weights=tmp_path)
    save_file({"foo.weight": np.zeros(3, np.float32)}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(ValueError, match=r"bad.safetensors: not a CLIP text state_dict"):
        read_clip_weights(tmp_path / "bad.safetensors")
    state = random_hf_state(TINY)
    state["text_model.encoder.layers.1.mlp.fc1.weight"] = np.zeros((3, 3), np.float32)
    save_file(state, str(tmp_path / "shape.safetensors"))
    with pytest.raises(ValueError, match=r"layers.1.mlp.fc1.weight has shape \(3, 3\), "
                                         r"expected \(32, 128\)"):
        CLIPTextEncoder.load(weights=tmp_path / "shape.safetensors")
    with pytest.raises(ValueError, match=r"texts\[0\] is an empty caption"):
        encoder.encode([" "])
