"""Masked motion transformer over base-layer tokens (docs/design.md section 5), Flax NNX.

    MaskTransformer(config: TransformerConfig, *, num_codes=512, code_dim=512, text_dim=512, rngs)
      .logits(ids [B, N], cond [B, E] | [B, S, E], padding_mask [B, N] (True = padded), *,
              force_mask=False | [B] bool, cond_mask=None | [B, S] (True = valid token))
          -> logits [B, N, K]                                   (also `__call__`)
      .guided_logits(ids, cond, padding_mask, *, cond_scale) -> [B, N, K]
      .decode_fn(cond, cond_mask=None) -> callback for `ops.sampling.masked_decode`

Ids: codes 0..K-1, mask id K, pad id K+1 (`mask_id`, `pad_id` attributes).
Architecture, following the official MoMask-based `MaskTransformer.trans_forward` (golden README,
"Mask / residual transformers"): token embedding (K+2 rows, `code_dim`) -> Linear to latent ->
+ sinusoidal positions -> dropout; the text condition is projected by `cond_emb` and prepended
(pooled: one token; `text_condition="sequence"`: one token per text token, padded ones masked);
the condition tokens get no position and are never padded; post-norm encoder layers (GELU);
the condition positions are dropped and OutputProcess (Linear, GELU, LayerNorm eps 1e-12,
Linear) gives K logits per position (batch-first, class axis last: the official returns
[B, K, N]). `force_mask` zeroes the raw condition (the `cond_emb` bias still applies), which is
what classifier-free guidance's unconditioned branch and training's condition dropout use.
Initialisation as the official `_init_weights`: Linear/Embedding N(0, 0.02), zero biases.
`config.rotary` (ours, off by default) also rotates every self-attention's queries and keys by
their positions (`nn/rotary.py`): the condition tokens at angle 0, motion token i at angle i.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.config import TransformerConfig
from tcat2m_jax.kernels.embed import embed_project
from tcat2m_jax.kernels.gelu import gelu
from tcat2m_jax.nn.attention import TransformerEncoderLayer
from tcat2m_jax.nn.dropout import Dropout
from tcat2m_jax.nn.layer_norm import LayerNorm
from tcat2m_jax.nn.linear import Linear
from tcat2m_jax.nn.rotary import rotary_tables
from tcat2m_jax.ops.sampling import classifier_free_guidance

_normal = nnx.initializers.normal(0.02)


def sinusoidal_positions(n: int, d: int) -> np.ndarray:
    """[N, D] float32: sin on even, cos on odd channels, div = exp(arange(0, d, 2) * -ln(1e4)/d).

    Computed in float32 as the official `PositionalEncoding` buffer (torch, float32).
    """
    position = np.arange(n, dtype=np.float32)[:, None]
    div = np.exp(np.arange(0, d, 2, dtype=np.float32) * np.float32(-math.log(10000.0) / d))
    pe = np.zeros((n, d), np.float32)
    pe[:, 0::2] = np.sin(position * div)
    pe[:, 1::2] = np.cos(position * div[: d // 2])
    return pe


def linear(d_in: int, d_out: int, rngs: nnx.Rngs, *, use_bias: bool = True) -> Linear:
    return Linear(d_in, d_out, use_bias=use_bias, kernel_init=_normal, rngs=rngs)


class InputProcess(nnx.Module):
    """`poseEmbedding`: Linear(code_dim -> latent)."""

    def __init__(self, d_in: int, latent_dim: int, rngs: nnx.Rngs):
        self.poseEmbedding = linear(d_in, latent_dim, rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.poseEmbedding(x)


class OutputProcess(nnx.Module):
    """dense -> exact GELU -> LayerNorm(eps 1e-12) -> poseFinal (the official OutputProcess)."""

    def __init__(self, latent_dim: int, d_out: int, rngs: nnx.Rngs):
        self.dense = linear(latent_dim, latent_dim, rngs)
        self.LayerNorm = LayerNorm(latent_dim, epsilon=1e-12, use_fast_variance=False, rngs=rngs)
        self.poseFinal = linear(latent_dim, d_out, rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.poseFinal(self.LayerNorm(gelu(self.dense(x))))


def drop_condition(cond: jax.Array, force_mask) -> jax.Array:
    """Zero the condition of the samples where `force_mask` ([B] bool, or a Python bool) holds."""
    if isinstance(force_mask, bool):
        return jnp.zeros_like(cond) if force_mask else cond
    force_mask = jnp.asarray(force_mask)
    if force_mask.shape != cond.shape[:1]:
        raise ValueError(f"force_mask: expected a bool or a [B] = ({cond.shape[0]},) bool array, "
                         f"got shape {force_mask.shape}")
    keep = ~force_mask.reshape(force_mask.shape + (1,) * (cond.ndim - 1))
    return jnp.where(keep, cond, jnp.zeros_like(cond))


class ConditionedEncoder(nnx.Module):
    """Shared trunk: [condition tokens, extra tokens, motion tokens + positions] -> encoder.

    Used by both transformers; returns the hidden states of the motion tokens only.
    """

    def __init__(self, config: TransformerConfig, *, text_dim: int, rngs: nnx.Rngs):
        c = config
        self.config = config
        self.text_dim = text_dim
        self.cond_emb = linear(text_dim, c.latent_dim, rngs)
        self.position_dropout = Dropout(c.dropout, rngs=rngs)
        self.layers = nnx.List([
            TransformerEncoderLayer(c.latent_dim, c.num_heads, ff_dim=c.ff_dim,
                                    dropout=c.dropout, activation=c.activation,
                                    layer_norm_eps=c.layer_norm_eps, norm_first=c.norm_first,
                                    rngs=rngs)
            for _ in range(c.num_layers)])

    def __call__(self, x: jax.Array, cond: jax.Array, padding_mask: jax.Array, *,
                 force_mask=False, cond_mask: jax.Array | None = None,
                 extra: jax.Array | None = None) -> jax.Array:
        """x [B, N, latent] (embedded motion tokens), cond [B, E] or [B, S, E],
        padding_mask [B, N] True = padded, extra [B, X, latent] tokens between cond and motion.
        -> [B, N, latent]."""
        b, n, _ = x.shape
        if padding_mask.shape != (b, n) or padding_mask.dtype != jnp.bool_:
            raise ValueError(f"padding_mask: expected a bool [B, N] = {(b, n)} array "
                             f"(True = padded), got {padding_mask.dtype} {padding_mask.shape}")
        sequence = self.config.text_condition == "sequence"
        expected_ndim = 3 if sequence else 2
        if cond.ndim != expected_ndim or cond.shape[0] != b or cond.shape[-1] != self.text_dim:
            want = f"[B, S, E] = ({b}, S, {self.text_dim})" if sequence else \
                f"[B, E] = ({b}, {self.text_dim})"
            raise ValueError(f"cond: expected {want} for text_condition="
                             f"{self.config.text_condition!r}, got shape {cond.shape}")
        cond = self.cond_emb(drop_condition(cond, force_mask))
        if sequence:
            s = cond.shape[1]
            if cond_mask is None:
                cond_pad = jnp.zeros((b, s), bool)
            else:
                if cond_mask.shape != (b, s):
                    raise ValueError(f"cond_mask: expected [B, S] = {(b, s)} (True = valid "
                                     f"token), got shape {cond_mask.shape}")
                cond_pad = ~cond_mask.astype(bool)
        else:
            cond = cond[:, None, :]
            cond_pad = jnp.zeros((b, 1), bool)
        pe = jnp.asarray(sinusoidal_positions(n, x.shape[-1]))
        x = self.position_dropout(x + pe[None])
        prefix = [cond] if extra is None else [cond, extra]
        prefix_pad = [cond_pad] if extra is None else [cond_pad, jnp.zeros(extra.shape[:2], bool)]
        h = jnp.concatenate(prefix + [x], axis=1)
        pad = jnp.concatenate(prefix_pad + [padding_mask], axis=1)
        rotary = None
        if self.config.rotary:  # the prefix at angle 0, the motion tokens at 0 .. N - 1
            positions = np.concatenate([np.zeros(h.shape[1] - n), np.arange(n)])
            rotary = rotary_tables(positions, h.shape[-1] // self.config.num_heads)
        for layer in self.layers:
            h = layer(h, key_padding_mask=pad, rotary=rotary)
        return h[:, h.shape[1] - n:]


class MaskTransformer(nnx.Module):
    """Masked (MaskGIT / BERT-style) transformer over base-layer motion tokens."""

    def __init__(self, config: TransformerConfig, *, num_codes: int = 512, code_dim: int = 512,
                 text_dim: int = 512, rngs: nnx.Rngs):
        if num_codes < 1 or code_dim < 1 or text_dim < 1:
            raise ValueError(f"num_codes, code_dim, text_dim: expected >= 1, got "
                             f"{num_codes}, {code_dim}, {text_dim}")
        self.config = config
        self.num_codes = num_codes
        self.mask_id = num_codes
        self.pad_id = num_codes + 1
        self.token_emb = nnx.Embed(num_codes + 2, code_dim, embedding_init=_normal, rngs=rngs)
        self.input_process = InputProcess(code_dim, config.latent_dim, rngs)
        self.encoder = ConditionedEncoder(config, text_dim=text_dim, rngs=rngs)
        self.output_process = OutputProcess(config.latent_dim, num_codes, rngs)

    def logits(self, ids: jax.Array, cond: jax.Array, padding_mask: jax.Array, *,
               force_mask=False, cond_mask: jax.Array | None = None) -> jax.Array:
        """ids [B, N] in [0, K+1], cond [B, E] (or [B, S, E]), padding_mask [B, N] True = padded
        -> logits [B, N, K]. Padded positions get logits too; they are not attended to."""
        if ids.ndim != 2:
            raise ValueError(f"ids: expected [B, N] token ids, got shape {ids.shape}")
        pose = self.input_process.poseEmbedding  # x = input_process(token_emb(ids)):
        x = embed_project(self.token_emb.embedding[...], ids, pose.kernel[...],
                          None if pose.bias is None else pose.bias[...])  # kernels/embed.py
        h = self.encoder(x, cond, padding_mask, force_mask=force_mask, cond_mask=cond_mask)
        return self.output_process(h)

    __call__ = logits

    def guided_logits(self, ids: jax.Array, cond: jax.Array, padding_mask: jax.Array, *,
                      cond_scale: float, cond_mask: jax.Array | None = None) -> jax.Array:
        """uncond + cond_scale * (cond - uncond) (`ops.sampling.classifier_free_guidance`), both
        halves in one batched pass."""
        b = ids.shape[0]
        two = lambda a: None if a is None else jnp.concatenate([a, a], axis=0)  # noqa: E731
        drop = jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((b,), bool)])
        out = self.logits(two(ids), two(cond), two(padding_mask), force_mask=drop,
                          cond_mask=two(cond_mask))
        return classifier_free_guidance(out[:b], out[b:], cond_scale)

    def decode_fn(self, cond: jax.Array, cond_mask: jax.Array | None = None):
        """The `(ids [R, N], drop_cond [R]) -> logits` callback of `masked_decode`: row r is
        sample r mod B (R is B, B + 1 or 2B: the sampler's [cond; uncond] rows); padding is
        `ids == pad_id`."""

        def fn(ids, drop_cond):
            rows = ids.shape[0]
            c = repeat_rows(cond, rows)
            m = None if cond_mask is None else repeat_rows(cond_mask, rows)
            return self.logits(ids, c, ids == self.pad_id, force_mask=drop_cond, cond_mask=m)

        return fn


def repeat_rows(x: jax.Array, rows: int) -> jax.Array:
    """x [B, ...] -> [rows, ...] with row r = x[r mod B]."""
    reps = -(-rows // x.shape[0])
    return jnp.concatenate([x] * reps, axis=0)[:rows]
