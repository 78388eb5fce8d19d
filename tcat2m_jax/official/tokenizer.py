"""Import an official TCA-T2M / MoMask RVQVAE state_dict into `tcat2m_jax.nn.rvq_vae.RVQVAE`.

Key layout (golden README "RVQVAE"; `param/*` keys of rvqvae_frb.npz):
    encoder.model.0                      -> encoder.conv_in
    encoder.model.{2+i}.0                -> encoder.down[i].conv
    encoder.model.{2+i}.1.model.{j}.convK -> encoder.down[i].res.blocks[j].convK
    encoder.model.{2+down_t}             -> encoder.conv_out
    decoder.model.0                      -> decoder.conv_in
    decoder.model.{2+i}.0.model.{j}.convK -> decoder.up[i].res.blocks[j].convK
    decoder.model.{2+i}.2                -> decoder.up[i].conv
    decoder.model.{2+down_t} / {4+down_t} -> decoder.conv_mid / decoder.conv_out
    quantizer.layers.{q}.codebook        -> codebooks [Q, K, D] (returned, not an nnx param)
    refine_input_projection / refine_cond_projection / refine_final_layer
                                         -> kcb.input_projection / cond_projection / final_layer
    refine_seqTransDecoder.layers.{l}.{self_attn,multihead_attn,linear1,linear2,norm1..3}
                                         -> kcb.layers[l].<same names>
Conv weights (out, in, k) become kernels (k, in, out); Linear weights are transposed, except a
feed-forward `linear2.weight` (kept in torch layout by `LinearT`); attention `in_proj_weight
[3D, D]` becomes `in_proj_kernel [D, 3D]` (`nn/attention.py`); LayerNorm weight -> scale.

Official checkpoints store only the codebook buffer (no EMA sums/counts): `import_rvqvae`
returns `ops.quantize.ema_from_codebooks(codebooks)` for training resumption and the plain array
for inference. MoMask-style `.tar` checkpoints wrap the state_dict under `"vq_model"`.
`import_rvqvae` fills an abstract model (`nnx.eval_shape`) completely: parameters, mean/std
buffers, RNG streams.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from tcat2m_jax.formats.state_dict import load_state_dict
from tcat2m_jax.nn.conv import Decoder, Encoder, Resnet1D
from tcat2m_jax.nn.kcb import KinematicConstraintBlock
from tcat2m_jax.nn.rvq_vae import RVQVAE
from tcat2m_jax.official.fill import StateDictReader, fill_abstract


class _Loader(StateDictReader):
    """`StateDictReader` plus the official `Resnet1D` layout."""

    def resnet(self, res: Resnet1D, name: str) -> None:
        for j, block in enumerate(res.blocks):
            self.conv(block.conv1, f"{name}.model.{j}.conv1")
            self.conv(block.conv2, f"{name}.model.{j}.conv2")


def load_encoder(encoder: Encoder, state: dict[str, np.ndarray], *, prefix: str = "",
                 source: str = "state_dict") -> None:
    """Copy official `Encoder` weights (`{prefix}model.*`) into `encoder` in place."""
    _load_encoder(_Loader(state, source), encoder, prefix)


def _load_encoder(ld: _Loader, encoder: Encoder, prefix: str) -> None:
    ld.conv(encoder.conv_in, f"{prefix}model.0")
    for i, block in enumerate(encoder.down):
        ld.conv(block.conv, f"{prefix}model.{2 + i}.0")
        ld.resnet(block.res, f"{prefix}model.{2 + i}.1")
    ld.conv(encoder.conv_out, f"{prefix}model.{2 + len(encoder.down)}")


def load_decoder(decoder: Decoder, state: dict[str, np.ndarray], *, prefix: str = "",
                 source: str = "state_dict") -> None:
    """Copy official `Decoder` weights (`{prefix}model.*`) into `decoder` in place."""
    _load_decoder(_Loader(state, source), decoder, prefix)


def _load_decoder(ld: _Loader, decoder: Decoder, prefix: str) -> None:
    ld.conv(decoder.conv_in, f"{prefix}model.0")
    for i, block in enumerate(decoder.up):
        ld.resnet(block.res, f"{prefix}model.{2 + i}.0")
        ld.conv(block.conv, f"{prefix}model.{2 + i}.2")
    n = len(decoder.up)
    ld.conv(decoder.conv_mid, f"{prefix}model.{2 + n}")
    ld.conv(decoder.conv_out, f"{prefix}model.{4 + n}")


def _load_kcb(ld: _Loader, kcb: KinematicConstraintBlock, prefix: str) -> None:
    ld.linear(kcb.input_projection, f"{prefix}refine_input_projection")
    ld.linear(kcb.cond_projection, f"{prefix}refine_cond_projection")
    ld.linear(kcb.final_layer, f"{prefix}refine_final_layer")
    for i, layer in enumerate(kcb.layers):
        name = f"{prefix}refine_seqTransDecoder.layers.{i}"
        ld.attention(layer.self_attn, f"{name}.self_attn")
        ld.attention(layer.multihead_attn, f"{name}.multihead_attn")
        ld.linear(layer.linear1, f"{name}.linear1")
        ld.linear(layer.linear2, f"{name}.linear2")
        for k in (1, 2, 3):
            ld.layer_norm(getattr(layer, f"norm{k}"), f"{name}.norm{k}")


def load_rvqvae(model: RVQVAE, state: dict[str, np.ndarray], *, prefix: str = "",
                source: str = "state_dict", strict: bool = True) -> jnp.ndarray:
    """Copy an official RVQVAE state_dict into `model` in place; returns codebooks [Q, K, D].

    `strict`: raise when keys under `prefix` are left unused (the `refine_*` keys are allowed
    when the model has no KCB: the official model constructs them regardless of `frb_flag`).
    Missing keys and wrong shapes raise with the key named.
    """
    ld = _Loader(state, source)
    _load_encoder(ld, model.encoder, f"{prefix}encoder.")
    _load_decoder(ld, model.decoder, f"{prefix}decoder.")
    c = model.config
    books = jnp.stack([ld.get(f"{prefix}quantizer.layers.{q}.codebook", (c.num_codes, c.code_dim))
                       for q in range(c.num_quantizers)])
    if model.kcb is not None:
        _load_kcb(ld, model.kcb, prefix)
    if strict:
        left = sorted(k for k in state if k.startswith(prefix) and k not in ld.used
                      and not (model.kcb is None and k[len(prefix):].startswith("refine_")))
        if left:
            raise ValueError(f"{source}: {len(left)} unexpected keys (config mismatch?), e.g. "
                             f"{left[:5]}")
    return books


def import_rvqvae(path: str | Path, model: RVQVAE, *, prefix: str = "", key: str | None = None,
                  strict: bool = True, mean=None, std=None, seed: int = 0):
    """Load `path` (.npz or a torch checkpoint, read without torch) into `model`.

    `model` may be abstract (`nnx.eval_shape(lambda: RVQVAE(...))`): every parameter comes
    from the checkpoint, `mean`/`std` [F] (the release's `meta/mean.npy`, `std.npy`; default
    0 / 1) fill the normalisation buffers, and the dropout RNG streams get keys from `seed`.
    Returns the codebooks as an uninitialised-flagged `CodebookState` (see
    `ops.quantize.ema_from_codebooks`); use `.codebook` for inference. `key="vq_model"` for
    MoMask/TCA-T2M `.tar` checkpoints; `prefix="param/"` for the golden fixtures.
    """
    from tcat2m_jax.ops.quantize import ema_from_codebooks

    state = load_state_dict(path, key=key, prefix=prefix)
    books = load_rvqvae(model, state, source=str(path), strict=strict)
    f = model.feature_dim
    for name, value, fill in (("mean", mean, 0.0), ("std", std, 1.0)):
        value = np.full((f,), fill, np.float32) if value is None else np.asarray(value,
                                                                                  np.float32)
        if value.shape != (f,):
            raise ValueError(f"{name}: expected shape ({f},) [F], got {value.shape}")
        getattr(model, name).set_value(jnp.asarray(value))
    fill_abstract(model, seed)
    return ema_from_codebooks(books)
