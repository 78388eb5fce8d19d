"""Tests of `tcat2m_jax.official.tokenizer` (official RVQVAE state_dict -> RVQVAE + codebooks).

Fixture rvqvae_nofrb / rvqvae_frb: official state_dict keys (`param/*`) and outputs of the
official RVQVAE (Giat995/TCA-T2M @ 2afa644, torch 2.13.0 CPU). Full-model parity through this
importer is in tests/nn/test_rvq_vae.py; here: the file path, key handling and error messages.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import DataConfig, VQConfig
from tcat2m_jax.nn.rvq_vae import RVQVAE
from tcat2m_jax.official.tokenizer import import_rvqvae, load_rvqvae
from tests.conftest import GOLDEN

BASE = dict(width=32, code_dim=32, num_codes=16, num_quantizers=3)


def _params(g):
    return {k[len("param/"):]: v for k, v in g.items() if k.startswith("param/")}


@pytest.fixture(scope="module")
def model():
    return RVQVAE(VQConfig(**BASE, use_kcb=False), DataConfig(), rngs=nnx.Rngs(0))


def test_import_from_npz_file_matches_encoder(golden, model):
    # Fixture: rvqvae_nofrb (read from its .npz path, as a user checkpoint would be).
    g = golden("rvqvae_nofrb")
    state = import_rvqvae(GOLDEN / "rvqvae_nofrb.npz", model, prefix="param/")
    for q in range(3):
        np.testing.assert_array_equal(state.codebook[q], g[f"param/quantizer.layers.{q}.codebook"])
    assert not bool(state.initialized.any())  # official checkpoints carry no EMA statistics
    z_e = nnx.jit(lambda m, x: m.encode(x))(model, jnp.asarray(g["in/x"]))
    np.testing.assert_allclose(z_e, g["out/x_encoder"].transpose(0, 2, 1), atol=1e-5, rtol=1e-5)


def test_missing_and_misshaped_keys_are_named(golden, model):
    params = _params(golden("rvqvae_nofrb"))
    missing = {k: v for k, v in params.items() if k != "quantizer.layers.2.codebook"}
    with pytest.raises(KeyError, match="ckpt: missing key 'quantizer.layers.2.codebook'"):
        load_rvqvae(model, missing, source="ckpt")
    bad = dict(params, **{"decoder.model.6.weight": np.zeros((263, 32, 5), np.float32)})
    with pytest.raises(ValueError, match=r"'decoder.model.6.weight' has shape \(263, 32, 5\), "
                                         r"expected \(263, 32, 3\)"):
        load_rvqvae(model, bad, source="ckpt")
    extra = dict(params, **{"quantizer.layers.3.codebook": np.zeros((16, 32), np.float32)})
    with pytest.raises(ValueError, match=r"1 unexpected keys .*quantizer.layers.3.codebook"):
        load_rvqvae(model, extra, source="ckpt")
    load_rvqvae(model, extra, source="ckpt", strict=False)


def test_kcb_keys_checked_when_kcb_enabled(golden):
    params = _params(golden("rvqvae_frb"))
    vq = VQConfig(**BASE, kcb_layers=1, kcb_heads=8, kcb_ff_dim=16)
    model = RVQVAE(vq, DataConfig(), rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match=r"'refine_seqTransDecoder.layers.0.linear1.weight' has "
                                         r"shape \(2048, 32\), expected \(16, 32\)"):
        load_rvqvae(model, params, source="ckpt")
    nofrb = {k: v for k, v in params.items() if not k.startswith("refine_")}
    with pytest.raises(KeyError, match="missing key 'refine_input_projection.weight'"):
        load_rvqvae(model, nofrb, source="ckpt")


def test_missing_file_is_named(tmp_path, model):
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        import_rvqvae(tmp_path / "nope.tar", model)


def test_abstract_model_is_filled_completely(golden, tmp_path):
    # Fixture: rvqvae_nofrb, saved as an official-style wrapped .tar (key "vq_model") and as an
    # .npz with the same entry name: `key=` selects it in both formats.
    import jax

    from tcat2m_jax.formats.torch_zip import write_torch_file

    g = golden("rvqvae_nofrb")
    params = _params(g)
    write_torch_file(tmp_path / "net_best_fid.tar", {"vq_model": params, "ep": 3})
    np.savez(tmp_path / "ckpt.npz", **{f"vq_model.{k}": v for k, v in params.items()})
    mean = np.linspace(-1, 1, 263).astype(np.float32)
    std = np.linspace(0.5, 2, 263).astype(np.float32)
    for path in (tmp_path / "net_best_fid.tar", tmp_path / "ckpt.npz"):
        model = nnx.eval_shape(lambda: RVQVAE(VQConfig(**BASE, use_kcb=False), DataConfig(),
                                              rngs=nnx.Rngs(0)))
        books = import_rvqvae(path, model, key="vq_model", mean=mean, std=std, seed=1)
        leaves = jax.tree.leaves(nnx.state(model))
        assert not any(isinstance(x, jax.ShapeDtypeStruct) for x in leaves)
        np.testing.assert_array_equal(model.mean[...], mean)
        np.testing.assert_array_equal(model.std[...], std)
        z_e = nnx.jit(lambda m, x: m.encode(x))(model, jnp.asarray(g["in/x"]))
        np.testing.assert_allclose(z_e, g["out/x_encoder"].transpose(0, 2, 1), atol=1e-5,
                                   rtol=1e-5)
        np.testing.assert_array_equal(books.codebook[0], params["quantizer.layers.0.codebook"])
    with pytest.raises(ValueError, match=r"mean: expected shape \(263,\)"):
        import_rvqvae(tmp_path / "ckpt.npz", model, key="vq_model", mean=mean[:10])
