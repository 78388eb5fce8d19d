"""A projected attention memory, formed (plain) or folded into the attention's weights (CPU). Pure.

    project_memory(inputs [B, S, C], kernel [C, D], bias [D] | None) -> [B, S, D] | AffineMemory
    fold_affine(memory: AffineMemory, w [D, E], b [E] | None) -> (w [C, E], b [E] | None)
    attend_narrow_memory(query [B, T, D], memory: AffineMemory, q, k, v, out, *, num_heads,
                         softmax, dropout) -> (out [B, T, D], weights [B, T, H, S])

The KCB's memory is its 48-dim contact features projected to the model width, `inputs @ kernel
+ bias`. The plain form (`tcat2m_jax.kernels` "plain") forms it and every cross-attention
projects it to keys and values as usual. The CPU form keeps it as its parts (`AffineMemory`),
and the cross-attention (`nn.attention.MultiHeadAttention`) folds the map into its weights:
same values to float rounding, fewer multiply-adds (docs/performance.md: KCB step 6.95 -> 5.80 s).

- `fold_affine`: (x W_pre + b_pre) W + b = x (W_pre W) + (b_pre W + b), C x E instead of D x E
  multiply-adds per row (~10x fewer for the KCB's keys and values).
- `attend_narrow_memory`, for a memory narrower than a head (C < Dh): every head's keys and
  values are affine in the same C-dim m_s: k_hs = K_h m_s + c_h, v_hs = V_h m_s + e_h. So
    q_ht . k_hs = (K_h^T q_ht) . m_s + (terms constant in s: cancel in the softmax),
    sum_s w_hts v_hs = V_h (sum_s w_hts m_s) + e_h sum_s w_hts,
  and the query map folds into [D, H C] (K_h^T W_q,h, scaled by 1/sqrt(Dh)), the value and
  output maps into [H C, D] (V_h^T W_o,h). Attention then runs with C-dim heads over the shared
  memory, and no per-frame keys or values are formed. For the KCB (D 512, H 8, C 48) a
  cross-attention costs 2 x 512 x 384 instead of 2 x 512 x 512 + 2 x 48 x 512 multiply-adds per
  frame, and its score dots are [T H, C] x [C, S] per sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels
from tcat2m_jax.kernels.linear import linear

__all__ = ["AffineMemory", "attend_narrow_memory", "fold_affine", "project_memory"]

# (kernel [in, out], bias [out] | None); numpy arrays too (an imported official checkpoint's
# weights), and a folded bias is 0.0 when neither map has one.
Weights = tuple[ArrayLike, ArrayLike | None]


class AffineMemory(NamedTuple):
    """The memory `inputs @ kernel + bias` [B, S, D], kept as its parts."""

    inputs: jax.Array  # [B, S, C]
    kernel: jax.Array  # [C, D]
    bias: jax.Array | None  # [D]

    @property
    def shape(self) -> tuple[int, ...]:
        return (*self.inputs.shape[:-1], self.kernel.shape[1])

    @property
    def ndim(self) -> int:
        return self.inputs.ndim


def project_memory(inputs: Float[ArrayLike, "B S C"], kernel: Float[ArrayLike, "C D"],
                   bias: Float[ArrayLike, " D"] | None) -> Float[Array, "B S D"] | AffineMemory:
    """The memory inputs [B, S, C] @ kernel [C, D] + bias [D]: formed as [B, S, D] (plain
    kernels) or kept as an `AffineMemory` of the three (cpu)."""
    if cpu_kernels():
        return AffineMemory(inputs, kernel, bias)
    return linear(inputs, kernel, bias)


def fold_affine(memory: AffineMemory, w: Float[ArrayLike, "D E"],
                b: Float[ArrayLike, " E"] | None) -> Weights:
    """The map x -> (x W_pre + b_pre) W + b of the memory's inputs x [.., C] as one (kernel
    [C, E], bias [E]), for w [D, E] and b [E]."""
    pre_bias = memory.bias @ w if memory.bias is not None else 0.0
    folded = memory.kernel @ w  # [C, E]
    return folded, (pre_bias if b is None else b + pre_bias)


def attend_narrow_memory(query: Float[ArrayLike, "B T D"], memory: AffineMemory, q: Weights,
                         k: Weights, v: Weights, out: Weights, *, num_heads: int,
                         softmax: Callable[[jax.Array], jax.Array],
                         dropout: Callable[[jax.Array], jax.Array]
                         ) -> tuple[Float[Array, "B T D"], Float[Array, "B T H S"]]:
    """Multi-head attention of query [B, T, D] to a memory with C < D / H input dims.

    `q`, `k`, `v`, `out`: the (kernel [D, D], bias [D] | None) of the query, key, value and
    output maps; `softmax(scores [B, T, H, S]) -> weights` applies the masks; `dropout` acts on
    the weights. Returns (out [B, T, D], weights [B, T, H, S]) (see the module docstring).
    """
    b, t, d = query.shape
    h = num_heads
    dh = d // h
    c = memory.inputs.shape[-1]
    wq, bq = q
    wk, _ = fold_affine(memory, *k)  # key bias: constant in s, cancels
    wv, bv = fold_affine(memory, *v)
    scale = 1.0 / math.sqrt(dh)
    wk_h = wk.reshape(c, h, dh)  # kernel columns grouped by head
    q_map = jnp.einsum("dhe,che->dhc", wq.reshape(d, h, dh), wk_h).reshape(d, h * c)
    q_bias = None if bq is None else jnp.einsum("he,che->hc", bq.reshape(h, dh),
                                                wk_h).reshape(h * c) * scale
    qt = linear(query, q_map * scale, q_bias).reshape(b, t, h, c)
    scores = jnp.einsum("bthc,bsc->bths", qt, memory.inputs)
    weights = softmax(scores)
    dropped = dropout(weights)
    u = jnp.einsum("bths,bsc->bthc", dropped, memory.inputs).reshape(b, t, h * c)
    wo, bo = out
    wo = wo.reshape(h, dh, d)  # [in, out] rows grouped by head
    y = linear(u, jnp.einsum("che,hef->hcf", wv.reshape(c, h, dh), wo).reshape(h * c, d), bo)
    if bv is not None:
        y = y + linear(dropped.sum(axis=-1), jnp.einsum("he,hef->hf", bv.reshape(h, dh), wo),
                       None)
    return y, weights
