"""CLIP text tower and tokenizer against the PyTorch references (run only where torch is).

* Architecture and both loaders: a Hugging Face `CLIPTextModelWithProjection` built from a config
  (random weights, no download; transformers' own init with every parameter perturbed so biases
  and LayerNorms are non-trivial), saved as safetensors and as an OpenAI-layout `.pt`, loaded
  here; outputs compared at 1e-5.
* Tokenizer: ids against open_clip's copy of OpenAI's `SimpleTokenizer` on real captions.
Set up as in `tests/fixtures/README.md` (a separate venv with torch, transformers, open_clip).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tcat2m_jax.nn.text.clip import CLIPTextEncoder
from tcat2m_jax.nn.text.clip_tokenizer import CLIPTokenizer

from .test_clip import hf_to_openai

torch = pytest.importorskip("torch")

TEXTS = ["a diagram", "a person walks forward and then turns around to sit on a chair.",
         "walk " * 90, "A man JUMPS twice; it's 2 fast!!"]


@pytest.mark.parametrize("size", ["tiny", "vit_b_32"])
def test_matches_hugging_face(size, tmp_path):
    transformers = pytest.importorskip("transformers")
    torch.manual_seed(0)
    torch.set_num_threads(2)
    width, layers, heads, proj = (64, 2, 4, 48) if size == "tiny" else (512, 12, 8, 512)
    cfg = transformers.CLIPTextConfig(
        vocab_size=49408, hidden_size=width, intermediate_size=4 * width,
        num_hidden_layers=layers, num_attention_heads=heads, max_position_embeddings=77,
        projection_dim=proj, hidden_act="quick_gelu", layer_norm_eps=1e-5,
        bos_token_id=49406, eos_token_id=49407, pad_token_id=0)
    model = transformers.CLIPTextModelWithProjection(cfg).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.02 * torch.randn_like(p))
    model.save_pretrained(tmp_path / "hf", safe_serialization=True)
    state = {k: v.detach().numpy() for k, v in model.state_dict().items()}
    torch.save({k: torch.from_numpy(np.ascontiguousarray(v))
                for k, v in hf_to_openai(state).items()}, tmp_path / "openai.pt")

    ids, mask = CLIPTokenizer.load()(TEXTS)
    with torch.no_grad():
        ref = model(input_ids=torch.from_numpy(ids).long())
        ref_masked = model(input_ids=torch.from_numpy(ids).long(),
                           attention_mask=torch.from_numpy(mask).long())
    hidden, pooled = ref.last_hidden_state.numpy(), ref.text_embeds.numpy()
    np.testing.assert_allclose(ref_masked.text_embeds.numpy(), pooled, atol=1e-5)

    for weights in (tmp_path / "hf", tmp_path / "openai.pt"):
        # Heads: from config.json for the HF folder; OpenAI files carry none (default W / 64).
        kw = {"num_heads": heads} if weights.suffix == ".pt" and size == "tiny" else {}
        enc = CLIPTextEncoder.load(weights=weights, max_batch=4, **kw)
        assert enc.cfg.num_heads == heads
        tokens, m, p = enc.encode(TEXTS)
        np.testing.assert_array_equal(m, mask)
        err_p = np.abs(p - pooled).max()
        err_t = np.abs(tokens[mask] - hidden[mask]).max()
        print(f"{size} {weights.name}: pooled max err {err_p:.2e}, tokens max err {err_t:.2e}, "
              f"|pooled| max {np.abs(pooled).max():.2f}")
        np.testing.assert_allclose(p, pooled, atol=1e-5)
        np.testing.assert_allclose(tokens[mask], hidden[mask], atol=1e-5)
        short = [0, 1, 3]  # without the 77-token caption: encode runs 32 positions only
        tokens, m, p = enc.encode([TEXTS[i] for i in short])
        np.testing.assert_allclose(p, pooled[short], atol=1e-5)
        np.testing.assert_allclose(tokens[m], hidden[short][m], atol=1e-5)
        assert not tokens[~m].any()


def test_tokenizer_matches_open_clip(shared_data, monkeypatch):
    pytest.importorskip("ftfy")
    pytest.importorskip("regex")
    spec = importlib.util.find_spec("open_clip")
    if spec is None:
        pytest.skip("open_clip not installed (pip install --no-deps open_clip_torch==3.3.0)")
    path = Path(spec.origin).parent / "tokenizer.py"  # loaded alone: no open_clip __init__
    module_spec = importlib.util.spec_from_file_location("_open_clip_tokenizer", path)
    reference = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(reference)
    ref = reference.SimpleTokenizer()

    records = json.loads((shared_data / "captions" / "humanml3d_captions_2427.json").read_text())
    captions = [c for r in records for c in r["captions"]]
    kit = json.loads((shared_data / "captions" / "kitml_annotations.json").read_text())
    captions += [a["text"] for v in kit.values() for a in v["annotations"]]
    captions = [c for c in captions if c.strip()] + TEXTS
    expected = [ref.encode(c) for c in captions]
    ours = CLIPTokenizer.load()
    for with_ftfy in (True, False):
        with monkeypatch.context() as m:
            if not with_ftfy:
                m.setitem(sys.modules, "ftfy", None)  # our fallback cleaning
            mismatches = [c for c, e in zip(captions, expected, strict=True) if ours.encode(c) != e]
        print(f"ftfy={with_ftfy}: {len(captions)} captions, {len(mismatches)} mismatches")
        assert not mismatches, mismatches[:5]
    ids, _ = ours(TEXTS)
    np.testing.assert_array_equal(ids, ref(TEXTS).numpy())
