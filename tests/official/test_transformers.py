"""Importer errors and round trips for the transformer state_dicts.

Parity of the imported modules with the official ones is tested in tests/nn/ (mtrans_text,
rtrans_text_*, length_estimator fixtures); here: key/shape errors and the file path.
"""

from __future__ import annotations

import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import TransformerConfig
from tcat2m_jax.nn.length_estimator import LengthEstimator
from tcat2m_jax.nn.mask_transformer import MaskTransformer
from tcat2m_jax.nn.residual_transformer import ResidualTransformer
from tcat2m_jax.official.transformers import (
    import_length_estimator,
    import_mask_transformer,
    import_residual_transformer,
)

TINY = TransformerConfig(latent_dim=64, num_layers=2, num_heads=4, ff_dim=128, dropout=0.0)


def _params(g):
    return {k[6:]: v for k, v in g.items() if k.startswith("param/")}


@pytest.fixture(scope="module")
def mask_model():
    # Abstract (no random init, no compile): the importer fills parameters by set_value.
    return nnx.eval_shape(lambda: MaskTransformer(TINY, num_codes=16, code_dim=32,
                                                  text_dim=512, rngs=nnx.Rngs(0)))


def test_missing_wrong_shape_and_unexpected_keys(golden, mask_model):
    state = _params(golden("mtrans_text"))
    broken = dict(state)
    del broken["seqTransEncoder.layers.1.linear2.bias"]
    with pytest.raises(KeyError, match="missing key 'seqTransEncoder.layers.1.linear2.bias'"):
        import_mask_transformer(mask_model, broken)
    broken = dict(state, **{"cond_emb.weight": np.zeros((64, 384), np.float32)})
    with pytest.raises(ValueError, match="'cond_emb.weight' has shape \\(64, 384\\), expected "
                                         "\\(64, 512\\)"):
        import_mask_transformer(mask_model, broken)
    extra = dict(state, **{"something.else": np.zeros(3)})
    with pytest.raises(ValueError, match="unexpected keys.*something.else"):
        import_mask_transformer(mask_model, extra)
    # Ignored: the positional buffer and CLIP weights; non-strict ignores the rest.
    import_mask_transformer(mask_model, dict(extra, **{"position_enc.pe": np.zeros(1),
                                                       "clip_model.x": np.zeros(1)}),
                            strict=False)


def test_checkpoint_with_more_layers_is_rejected(golden):
    one = nnx.eval_shape(lambda: MaskTransformer(
        TransformerConfig(latent_dim=64, num_layers=1, num_heads=4, ff_dim=128),
        num_codes=16, code_dim=32, text_dim=512, rngs=nnx.Rngs(0)))
    with pytest.raises(ValueError, match="more than 1 encoder layers"):
        import_mask_transformer(one, _params(golden("mtrans_text")))


def test_share_weight_mismatch_is_rejected(golden):
    cfg = TransformerConfig(latent_dim=64, num_layers=2, num_heads=4, ff_dim=128,
                            share_weight=False)
    m = nnx.eval_shape(lambda: ResidualTransformer(cfg, num_codes=16, code_dim=32, text_dim=512,
                                                   num_quantizers=3, rngs=nnx.Rngs(0)))
    with pytest.raises(ValueError, match="share_weight=True parameters but the model was built "
                                         "with share_weight=False"):
        import_residual_transformer(m, _params(golden("rtrans_text_shareweight")))


def test_import_from_npz_file_with_prefix(golden, tmp_path):
    g = golden("length_estimator")
    path = tmp_path / "le.npz"
    np.savez(path, **{f"estimator.{k}": v for k, v in _params(g).items()})
    m = nnx.eval_shape(lambda: LengthEstimator(512, 50, rngs=nnx.Rngs(0)))
    import_length_estimator(m, path, prefix="estimator.")
    np.testing.assert_array_equal(m.head.kernel.get_value(), g["param/output.11.weight"].T)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        import_length_estimator(m, tmp_path / "missing.npz")
