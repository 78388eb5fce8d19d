"""Import official TCA-T2M / MoMask transformer state_dicts into our NNX modules (in place).

    import_mask_transformer(model, state | path, *, key=None, prefix="", strict=True) -> model
    import_residual_transformer(model, state | path, ...) -> model
    import_length_estimator(model, state | path, ...) -> model
    `source` names the weights in error messages (default: the path, or "state_dict").
    `model` may be abstract (`nnx.eval_shape(lambda: MaskTransformer(...))`): every parameter
    comes from the checkpoint, so the random init is skipped; the remaining RNG state (dropout
    streams) is then filled with distinct keys from `seed` (default 0).
    load_encoder_layer(layer, state, name) / load_decoder_layer(layer, state, name)

Key layout (golden README "Mask / residual transformers"; `param/*` keys of mtrans_text.npz,
rtrans_text_*.npz, length_estimator.npz):
    token_emb.weight                         -> token_emb.embedding
    input_process.poseEmbedding              -> input_process.poseEmbedding
    cond_emb                                 -> encoder.cond_emb
    quant_emb (residual)                     -> quant_emb
    seqTransEncoder.layers.{i}.{self_attn,linear1,linear2,norm1,norm2}
                                             -> encoder.layers[i].<same names>
    output_process.{dense,LayerNorm,poseFinal} -> output_process.<same names>
    embed_proj_shared_weight / token_embed_weight_ / output_proj_weight_   (share_weight=True)
    token_embed_weight / output_proj_weight / output_proj_bias             (share_weight=False;
        output_proj_weight is stored doubled: the official output is 2 (W h) + b, see
        nn/residual_transformer.py)
    LengthEstimator output.{0,4,8} / output.{1,5,9} / output.11 -> linears[i] / norms[i] / head
Linear weights are transposed into kernels (a feed-forward `linear2.weight` is kept as is, by
`LinearT`); attention `in_proj_weight [3D, D]` becomes `in_proj_kernel [D, 3D]`;
LayerNorm weight -> scale. Ignored: `position_enc.pe` (recomputed) and `clip_model.*` (the text
encoder is separate). With `strict`, any other unused key is an error naming the keys.
MoMask `.tar` checkpoints wrap the state_dicts under "t2m_transformer" / "res_transformer" /
"estimator" (pass `key=`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from flax import nnx

from tcat2m_jax.formats.state_dict import load_state_dict
from tcat2m_jax.nn.attention import (
    TransformerDecoderLayer,
    TransformerEncoderLayer,
)
from tcat2m_jax.nn.length_estimator import LengthEstimator
from tcat2m_jax.nn.mask_transformer import ConditionedEncoder, MaskTransformer, OutputProcess
from tcat2m_jax.nn.residual_transformer import ResidualTransformer
from tcat2m_jax.official.fill import StateDictReader, fill_abstract

_IGNORED_PREFIXES = ("position_enc.", "clip_model.")


class _Loader(StateDictReader):
    """`StateDictReader` plus the strict check and the filling of abstract leaves."""

    def finish(self, strict: bool, model: nnx.Module | None = None, seed: int = 0) -> None:
        if model is not None:
            fill_abstract(model, seed)
        left = sorted(k for k in self.state if k not in self.used
                      and not k.startswith(_IGNORED_PREFIXES))
        if strict and left:
            raise ValueError(f"{self.source}: unexpected keys not used by the model: "
                             f"{left[:10]}{' ...' if len(left) > 10 else ''}")


def _as_loader(state, *, key: str | None, prefix: str, source: str | None = None) -> _Loader:
    if isinstance(state, (str, Path)):
        source = source or str(state)
        state = load_state_dict(state, key=key)
    else:
        source = source or "state_dict"
    if prefix:
        state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    return _Loader(dict(state), source)


def _encoder_layer(ld: _Loader, layer: TransformerEncoderLayer, name: str) -> None:
    ld.attention(layer.self_attn, f"{name}.self_attn")
    ld.linear(layer.linear1, f"{name}.linear1")
    ld.linear(layer.linear2, f"{name}.linear2")
    ld.layer_norm(layer.norm1, f"{name}.norm1")
    ld.layer_norm(layer.norm2, f"{name}.norm2")


def load_encoder_layer(layer: TransformerEncoderLayer, state: dict[str, np.ndarray], name: str,
                       *, source: str = "state_dict") -> None:
    """Copy `nn.TransformerEncoderLayer` weights under `{name}.*` into `layer` in place."""
    _encoder_layer(_Loader(state, source), layer, name)


def load_decoder_layer(layer: TransformerDecoderLayer, state: dict[str, np.ndarray], name: str,
                       *, source: str = "state_dict") -> None:
    """Copy `nn.TransformerDecoderLayer` weights under `{name}.*` into `layer` in place."""
    ld = _Loader(state, source)
    ld.attention(layer.self_attn, f"{name}.self_attn")
    ld.attention(layer.multihead_attn, f"{name}.multihead_attn")
    ld.linear(layer.linear1, f"{name}.linear1")
    ld.linear(layer.linear2, f"{name}.linear2")
    for k in (1, 2, 3):
        ld.layer_norm(getattr(layer, f"norm{k}"), f"{name}.norm{k}")


def _trunk(ld: _Loader, encoder: ConditionedEncoder, output: OutputProcess) -> None:
    ld.linear(encoder.cond_emb, "cond_emb")
    for i, layer in enumerate(encoder.layers):
        _encoder_layer(ld, layer, f"seqTransEncoder.layers.{i}")
    n = len(encoder.layers)
    if f"seqTransEncoder.layers.{n}.norm1.weight" in ld.state:
        raise ValueError(f"{ld.source}: the checkpoint has more than {n} encoder layers; "
                         f"build the model with num_layers matching the checkpoint")
    ld.linear(output.dense, "output_process.dense")
    ld.layer_norm(output.LayerNorm, "output_process.LayerNorm")
    ld.linear(output.poseFinal, "output_process.poseFinal")


def import_mask_transformer(model: MaskTransformer, state, *, key: str | None = None,
                            prefix: str = "", strict: bool = True, seed: int = 0,
                            source: str | None = None) -> MaskTransformer:
    """Load an official `MaskTransformer` state_dict (dict or file) into `model` in place."""
    ld = _as_loader(state, key=key, prefix=prefix, source=source)
    ld.param(model.token_emb.embedding, "token_emb.weight")
    ld.linear(model.input_process.poseEmbedding, "input_process.poseEmbedding")
    _trunk(ld, model.encoder, model.output_process)
    ld.finish(strict, model, seed)
    return model


def import_residual_transformer(model: ResidualTransformer, state, *, key: str | None = None,
                                prefix: str = "", strict: bool = True, seed: int = 0,
                                source: str | None = None) -> ResidualTransformer:
    """Load an official `ResidualTransformer` state_dict (dict or file) into `model` in place.

    The checkpoint's weight layout must match `model.share_weight`.
    """
    ld = _as_loader(state, key=key, prefix=prefix, source=source)
    ckpt_shares = "embed_proj_shared_weight" in ld.state
    if "token_embed_weight" in ld.state or ckpt_shares:
        if ckpt_shares != model.share_weight:
            raise ValueError(
                f"{ld.source}: checkpoint has share_weight={ckpt_shares} parameters but the "
                f"model was built with share_weight={model.share_weight} "
                f"(TransformerConfig.share_weight)")
    if model.share_weight:
        ld.param(model.embed_proj_shared_weight, "embed_proj_shared_weight")
        ld.param(model.token_embed_weight_, "token_embed_weight_")
        ld.param(model.output_proj_weight_, "output_proj_weight_")
    else:
        ld.param(model.token_embed_weight_param, "token_embed_weight")
        # The official output is 2 (W h) + b: store 2 W (exact in floating point).
        ld.param(model.output_proj_weight_param, "output_proj_weight", scale=2.0)
        ld.param(model.output_proj_bias, "output_proj_bias")
    ld.linear(model.input_process.poseEmbedding, "input_process.poseEmbedding")
    ld.linear(model.quant_emb, "quant_emb")
    _trunk(ld, model.encoder, model.output_process)
    ld.finish(strict, model, seed)
    return model


def import_length_estimator(model: LengthEstimator, state, *, key: str | None = None,
                            prefix: str = "", strict: bool = True, seed: int = 0,
                            source: str | None = None) -> LengthEstimator:
    """Load an official `LengthEstimator` state_dict (`output.{0..11}.*`) into `model`."""
    ld = _as_loader(state, key=key, prefix=prefix, source=source)
    for i, (lin, norm) in enumerate(zip(model.linears, model.norms, strict=True)):
        ld.linear(lin, f"output.{4 * i}")
        ld.layer_norm(norm, f"output.{4 * i + 1}")
    ld.linear(model.head, f"output.{4 * len(model.linears) - 1}")
    ld.finish(strict, model, seed)
    return model
