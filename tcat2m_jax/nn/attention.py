"""PyTorch-compatible multi-head attention and transformer encoder/decoder layers (Flax NNX).

API (all inputs batch-first, `[B, T, D]`; T query/target frames, S key/memory frames):

    masked_softmax(scores [..., S], *, allowed=None, bias=None) -> weights [..., S]
    dot_product_attention(q [B, H, T, Dh], k [B, H, S, Dh], v [B, H, S, Dh], *, allowed=None,
                          bias=None, dropout=None) -> (out [B, H, T, Dh], weights [B, H, T, S])
    combine_masks(batch, t, s, *, key_padding_mask=None, attn_mask=None)
        -> (allowed [B, 1, T, S] bool | None, bias [B, 1, T, S] float | None)
    MultiHeadAttention(embed_dim, num_heads, *, dropout=0.0, use_bias=True, rngs)
        (query [B, T, D], key [B, S, D], value [B, S, D], *, key_padding_mask=None,
         attn_mask=None, return_weights=False, rotary=None) -> out [B, T, D] (, weights [B, T, S])
    TransformerEncoderLayer(d_model, num_heads, *, ff_dim=2048, dropout=0.1,
                            activation="relu", layer_norm_eps=1e-5, norm_first=False, rngs)
        (x [B, T, D], *, key_padding_mask=None, attn_mask=None, rotary=None) -> [B, T, D]
    project_memory(projection: Linear C -> D, inputs [B, S, C]) -> memory [B, S, D]
        (an array, or an `AffineMemory` that cross-attention folds: `kernels.attention`)
    TransformerDecoderLayer(same keywords)
        (x [B, T, D], memory [B, S, D], *, tgt_key_padding_mask=None, tgt_mask=None,
         memory_key_padding_mask=None, memory_mask=None) -> [B, T, D]

Semantics follow `torch.nn.MultiheadAttention` / `nn.TransformerEncoderLayer` /
`nn.TransformerDecoderLayer` (PyTorch 2.x documentation), so official weights import 1:1:
- Parameters: `in_proj_kernel [D, 3D]` (torch's `in_proj_weight` transposed: columns q, k, v)
  and `in_proj_bias [3D]`, `out_proj` an `nnx.Linear` (its kernel is torch's
  `out_proj.weight.T`); the feed-forward `linear2` a `LinearT`, whose `weight [D, ff]` is
  torch's. Every weight is stored with no more rows than columns, the orientation in which
  `kernels/linear.py`'s fast weight gradient comes out, so the optimizer never reads a transposed
  gradient (see `nn/linear.py`).
  Layers name their parts as torch does: `self_attn`, `multihead_attn`, `linear1`, `linear2`,
  `norm1`, `norm2`, `norm3` (`tcat2m_jax.official.transformers` maps the keys).
- Masks: `key_padding_mask [B, S]` bool, **True = padded** (ignored as a key).
  `attn_mask [T, S]` or `[B, T, S]`: bool with **True = not allowed** (torch's bool meaning),
  or float, added to the scores (use -inf / large negative to block). A query row whose keys
  are all blocked gets uniform weights over all keys instead of torch's NaN.
- `rotary`: (cos, sin) tables of `nn/rotary.py`, self-attention only: the queries and keys of
  each head are rotated by their positions (ours; None = torch's attention).
- Dropout (torch placement): on the attention weights, after each sub-layer (dropout1/2/3) and
  between the two feed-forward linears. Off under `module.eval()` (nnx `deterministic`).
- Post-norm (`norm_first=False`, torch's default) is `x = norm(x + sublayer(x))`; pre-norm is
  `x = x + sublayer(norm(x))`. `activation` is "relu" or "gelu" (exact erf GELU, as torch).
  LayerNorm uses the two-pass variance (as torch) for float32 parity.
"""

from __future__ import annotations

import math
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.kernels.attention import AffineMemory, attend_narrow_memory, fold_affine
from tcat2m_jax.kernels.attention import project_memory as kernel_project_memory
from tcat2m_jax.kernels.gelu import gelu
from tcat2m_jax.kernels.linear import linear
from tcat2m_jax.nn.dropout import Dropout
from tcat2m_jax.nn.layer_norm import LayerNorm
from tcat2m_jax.nn.linear import Linear, LinearT
from tcat2m_jax.nn.rotary import rotate

Activation = Literal["relu", "gelu"]
_ACTIVATIONS = ("relu", "gelu")


def _activation(name: str):
    if name == "relu":
        return jax.nn.relu
    if name == "gelu":
        return gelu
    raise ValueError(f"activation: expected one of {_ACTIVATIONS}, got {name!r}")


def combine_masks(batch: int, t: int, s: int, *, key_padding_mask: jax.Array | None = None,
                  attn_mask: jax.Array | None = None) -> tuple[jax.Array | None, jax.Array | None]:
    """Turn torch-style masks into `(allowed [B, 1, T, S] bool | None, bias [B, 1, T, S] | None)`.

    `key_padding_mask [B, S]` True = padded; `attn_mask [T, S] | [B, T, S]` bool True = blocked
    or float additive.
    """
    allowed = None
    bias = None
    if key_padding_mask is not None:
        if key_padding_mask.shape != (batch, s):
            raise ValueError(f"key_padding_mask: expected shape {(batch, s)} [B, S], "
                             f"got {tuple(key_padding_mask.shape)}")
        if key_padding_mask.dtype != jnp.bool_:
            raise ValueError(f"key_padding_mask: expected a bool array (True = padded), "
                             f"got dtype {key_padding_mask.dtype}")
        allowed = jnp.broadcast_to(~key_padding_mask[:, None, None, :], (batch, 1, t, s))
    if attn_mask is not None:
        if attn_mask.shape not in ((t, s), (batch, t, s)):
            raise ValueError(f"attn_mask: expected shape {(t, s)} [T, S] or {(batch, t, s)} "
                             f"[B, T, S], got {tuple(attn_mask.shape)}")
        am = jnp.broadcast_to(attn_mask, (batch, t, s))[:, None]
        if am.dtype == jnp.bool_:
            allowed = ~am if allowed is None else allowed & ~am
        else:
            bias = am
    return allowed, bias


def masked_softmax(scores: jax.Array, *, allowed: jax.Array | None = None,
                   bias: jax.Array | None = None) -> jax.Array:
    """softmax over the last (key) axis of `scores + bias`, blocked keys (`allowed` False)
    excluded; `allowed` and `bias` broadcast to `scores`. Rows with no allowed key get uniform
    weights (a finite fill instead of torch's NaN)."""
    if bias is not None:
        scores = scores + bias.astype(scores.dtype)
    if allowed is not None:
        scores = jnp.where(allowed, scores, jnp.finfo(scores.dtype).min)
    return jax.nn.softmax(scores, axis=-1)


def dot_product_attention(q: jax.Array, k: jax.Array, v: jax.Array, *,
                          allowed: jax.Array | None = None, bias: jax.Array | None = None,
                          dropout: Dropout | None = None) -> tuple[jax.Array, jax.Array]:
    """Scaled dot-product attention: softmax(q k^T / sqrt(Dh) + bias) v.

    q [B, H, T, Dh], k and v [B, H, S, Dh]; `allowed` broadcastable to [B, H, T, S] (bool,
    False = blocked), `bias` likewise (added to the scores). Returns (out [B, H, T, Dh],
    weights [B, H, T, S]); rows with no allowed key get uniform weights.
    """
    scores = jnp.einsum("bhtd,bhsd->bhts", q, k) / jnp.sqrt(jnp.asarray(q.shape[-1], q.dtype))
    weights = masked_softmax(scores, allowed=allowed, bias=bias)
    dropped = dropout(weights) if dropout is not None else weights
    return jnp.einsum("bhts,bhsd->bhtd", dropped, v), weights


class MultiHeadAttention(nnx.Module):
    """`torch.nn.MultiheadAttention(embed_dim, num_heads, dropout, bias, batch_first=True)`."""

    def __init__(self, embed_dim: int, num_heads: int, *, dropout: float = 0.0,
                 use_bias: bool = True, rngs: nnx.Rngs):
        if embed_dim % num_heads != 0:
            raise ValueError(f"embed_dim: expected a multiple of num_heads={num_heads}, "
                             f"got {embed_dim}")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.use_bias = use_bias
        # torch init: xavier_uniform on the packed [3D, D] matrix (stored transposed), zero
        # biases.
        bound = math.sqrt(6.0 / (embed_dim + 3 * embed_dim))
        self.in_proj_kernel = nnx.Param(jax.random.uniform(
            rngs.params(), (3 * embed_dim, embed_dim), jnp.float32, -bound, bound).T)
        self.in_proj_bias = nnx.Param(jnp.zeros((3 * embed_dim,), jnp.float32)) if use_bias \
            else None
        self.out_proj = Linear(embed_dim, embed_dim, use_bias=use_bias,
                               bias_init=nnx.initializers.zeros, rngs=rngs)
        self.dropout = Dropout(dropout, rngs=rngs)

    def _weights(self, index: int) -> tuple[jax.Array, jax.Array | None]:
        """(kernel [D, D], bias [D] | None) of the q (0), k (1) or v (2) projection."""
        d = self.embed_dim
        w = self.in_proj_kernel[...][:, index * d:(index + 1) * d]  # [D_in, D_out]
        bias = None if self.in_proj_bias is None else \
            self.in_proj_bias[...][index * d:(index + 1) * d]
        return w, bias

    def _project(self, x: jax.Array | AffineMemory, index: int) -> jax.Array:
        """x [B, N, D] -> the q/k/v heads [B, H, N, Dh]; an `AffineMemory`'s map is folded into
        the projection's weights (`kernels.attention.fold_affine`)."""
        w, bias = self._weights(index)
        if isinstance(x, AffineMemory):
            w, bias = fold_affine(x, w, bias)
            x = x.inputs
        y = linear(x, w, bias)
        b, n, _ = x.shape
        return y.reshape(b, n, self.num_heads, self.embed_dim // self.num_heads
                         ).transpose(0, 2, 1, 3)

    def _project_qkv(self, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Self-attention: x [B, N, D] -> q, k, v heads [B, H, N, Dh] from one [D, 3D] matmul."""
        bias = None if self.in_proj_bias is None else self.in_proj_bias[...]
        y = linear(x, self.in_proj_kernel[...], bias)  # [B, N, 3D]
        b, n, _ = x.shape
        h, d = self.num_heads, self.embed_dim
        y = y.reshape(b, n, 3, h, d // h).transpose(2, 0, 3, 1, 4)
        return y[0], y[1], y[2]

    def __call__(self, query: jax.Array, key: jax.Array | AffineMemory,
                 value: jax.Array | AffineMemory, *, key_padding_mask: jax.Array | None = None,
                 attn_mask: jax.Array | None = None, return_weights: bool = False,
                 rotary: tuple[jax.Array, jax.Array] | None = None):
        """query [B, T, D], key/value [B, S, D] -> [B, T, D] (and head-averaged [B, T, S]).
        `rotary` (self-attention only): cos and sin [T, Dh / 2] rotating queries and keys.

        key/value may be an `AffineMemory` (a projected memory kept as its parts, see
        `project_memory`): its map is then folded into the key/value weights and, when key is
        value and its inputs are narrower than a head, attention runs over those inputs
        (`kernels.attention.attend_narrow_memory`).
        """
        if query.ndim != 3 or key.ndim != 3 or value.ndim != 3:
            raise ValueError(f"query/key/value: expected [B, T, D] arrays, got shapes "
                             f"{query.shape}, {key.shape}, {value.shape}")
        if query.shape[-1] != self.embed_dim or key.shape[-1] != self.embed_dim:
            raise ValueError(f"query/key: expected last dims embed_dim={self.embed_dim}, "
                             f"got {query.shape[-1]} and {key.shape[-1]}")
        b, t, _ = query.shape
        s = key.shape[1]
        allowed, bias = combine_masks(b, t, s, key_padding_mask=key_padding_mask,
                                      attn_mask=attn_mask)
        if rotary is not None and not (query is key and key is value):
            raise ValueError("rotary: only for self-attention (query, key and value the same "
                             "array)")
        if (isinstance(key, AffineMemory) and key is value
                and key.inputs.shape[-1] < self.embed_dim // self.num_heads):
            mask_t = lambda m: None if m is None else m.transpose(0, 2, 1, 3)  # noqa: E731
            out_bias = None if self.out_proj.bias is None else self.out_proj.bias[...]
            out, weights = attend_narrow_memory(
                query, key, self._weights(0), self._weights(1), self._weights(2),
                (self.out_proj.kernel[...], out_bias), num_heads=self.num_heads,
                softmax=lambda sc: masked_softmax(sc, allowed=mask_t(allowed), bias=mask_t(bias)),
                dropout=self.dropout)
            if return_weights:
                return out, weights.mean(axis=2)
            return out
        if query is key and key is value:
            q, k, v = self._project_qkv(query)
            if rotary is not None:
                q, k = rotate(q, rotary), rotate(k, rotary)
        else:
            q = self._project(query, 0)
            k = self._project(key, 1)
            v = self._project(value, 2)
        out, weights = dot_product_attention(q, k, v, allowed=allowed, bias=bias,
                                             dropout=self.dropout)
        out = self.out_proj(out.transpose(0, 2, 1, 3).reshape(b, t, self.embed_dim))
        if return_weights:
            return out, weights.mean(axis=1)
        return out


def project_memory(projection: nnx.Linear, inputs: jax.Array) -> jax.Array | AffineMemory:
    """`projection(inputs)` [B, S, C] -> [B, S, D], the memory of cross-attentions: formed, or,
    under the cpu kernels, kept as an `AffineMemory` that each cross-attention folds into its
    weights (`kernels.attention`)."""
    bias = None if projection.bias is None else projection.bias[...]
    return kernel_project_memory(inputs, projection.kernel[...], bias)


def _layer_norm(d: int, eps: float, rngs: nnx.Rngs) -> LayerNorm:
    return LayerNorm(d, epsilon=eps, use_fast_variance=False, rngs=rngs)


class _FeedForwardMixin:
    """linear1 -> activation -> dropout -> linear2 (torch's `_ff_block`), names as in torch."""

    def _init_ff(self, d_model: int, ff_dim: int, dropout: float, activation: str,
                 rngs: nnx.Rngs) -> None:
        self.linear1 = Linear(d_model, ff_dim, rngs=rngs)
        self.linear2 = LinearT(ff_dim, d_model, rngs=rngs)  # torch layout: see nn/linear.py
        self.dropout = Dropout(dropout, rngs=rngs)
        self.activation = activation

    def _ff(self, x: jax.Array) -> jax.Array:
        return self.linear2(self.dropout(_activation(self.activation)(self.linear1(x))))


class TransformerEncoderLayer(_FeedForwardMixin, nnx.Module):
    """`torch.nn.TransformerEncoderLayer(..., batch_first=True)`: self-attention + feed-forward."""

    def __init__(self, d_model: int, num_heads: int, *, ff_dim: int = 2048,
                 dropout: float = 0.1, activation: Activation = "relu",
                 layer_norm_eps: float = 1e-5, norm_first: bool = False, rngs: nnx.Rngs):
        _activation(activation)
        self.norm_first = norm_first
        self.self_attn = MultiHeadAttention(d_model, num_heads, dropout=dropout, rngs=rngs)
        self._init_ff(d_model, ff_dim, dropout, activation, rngs)
        self.norm1 = _layer_norm(d_model, layer_norm_eps, rngs)
        self.norm2 = _layer_norm(d_model, layer_norm_eps, rngs)
        self.dropout1 = Dropout(dropout, rngs=rngs)
        self.dropout2 = Dropout(dropout, rngs=rngs)

    def _sa(self, x, key_padding_mask, attn_mask, rotary):
        y = self.self_attn(x, x, x, key_padding_mask=key_padding_mask, attn_mask=attn_mask,
                           rotary=rotary)
        return self.dropout1(y)

    def __call__(self, x: jax.Array, *, key_padding_mask: jax.Array | None = None,
                 attn_mask: jax.Array | None = None,
                 rotary: tuple[jax.Array, jax.Array] | None = None) -> jax.Array:
        """x [B, T, D]; key_padding_mask [B, T] True = padded; rotary: cos, sin [T, Dh / 2]
        -> [B, T, D]."""
        if self.norm_first:
            x = x + self._sa(self.norm1(x), key_padding_mask, attn_mask, rotary)
            return x + self.dropout2(self._ff(self.norm2(x)))
        x = self.norm1(x + self._sa(x, key_padding_mask, attn_mask, rotary))
        return self.norm2(x + self.dropout2(self._ff(x)))


class TransformerDecoderLayer(_FeedForwardMixin, nnx.Module):
    """`torch.nn.TransformerDecoderLayer(..., batch_first=True)`: self-attn, cross-attn, FF."""

    def __init__(self, d_model: int, num_heads: int, *, ff_dim: int = 2048,
                 dropout: float = 0.1, activation: Activation = "relu",
                 layer_norm_eps: float = 1e-5, norm_first: bool = False, rngs: nnx.Rngs):
        _activation(activation)
        self.norm_first = norm_first
        self.self_attn = MultiHeadAttention(d_model, num_heads, dropout=dropout, rngs=rngs)
        self.multihead_attn = MultiHeadAttention(d_model, num_heads, dropout=dropout, rngs=rngs)
        self._init_ff(d_model, ff_dim, dropout, activation, rngs)
        self.norm1 = _layer_norm(d_model, layer_norm_eps, rngs)
        self.norm2 = _layer_norm(d_model, layer_norm_eps, rngs)
        self.norm3 = _layer_norm(d_model, layer_norm_eps, rngs)
        self.dropout1 = Dropout(dropout, rngs=rngs)
        self.dropout2 = Dropout(dropout, rngs=rngs)
        self.dropout3 = Dropout(dropout, rngs=rngs)

    def __call__(self, x: jax.Array, memory: jax.Array, *,
                 tgt_key_padding_mask: jax.Array | None = None,
                 tgt_mask: jax.Array | None = None,
                 memory_key_padding_mask: jax.Array | None = None,
                 memory_mask: jax.Array | None = None) -> jax.Array:
        """x [B, T, D], memory [B, S, D] (an array or an `AffineMemory`, see `project_memory`)
        -> [B, T, D]. Padding masks True = padded."""
        if memory.ndim != 3 or memory.shape[0] != x.shape[0]:
            raise ValueError(f"memory: expected [B, S, D] with B={x.shape[0]}, "
                             f"got shape {memory.shape}")

        def sa(h):
            return self.dropout1(self.self_attn(h, h, h, key_padding_mask=tgt_key_padding_mask,
                                                attn_mask=tgt_mask))

        def ca(h):
            return self.dropout2(self.multihead_attn(
                h, memory, memory, key_padding_mask=memory_key_padding_mask,
                attn_mask=memory_mask))

        if self.norm_first:
            x = x + sa(self.norm1(x))
            x = x + ca(self.norm2(x))
            return x + self.dropout3(self._ff(self.norm3(x)))
        x = self.norm1(x + sa(x))
        x = self.norm2(x + ca(x))
        return self.norm3(x + self.dropout3(self._ff(x)))
