"""`argmax_last`: jnp.argmax over the last axis as two plain reductions. Pure.

    argmax_last(x [..., K]) -> int32 [...]    the first index of the maximum (NaN counts as
                                              the maximum, as in jnp.argmax)

Why: XLA:CPU lowers `jnp.argmax` to a variadic (value, index) reduction and fuses the
elementwise producer of its input into that reduction's scalar loop. For Gumbel-max sampling
the producer is the noise (a hash, two logs): `argmax(logits + gumbel)` over [32, 49, 512]
took 15.4 ms on the 2-core project machine, although the noisy logits alone take 2.4 ms and
the argmax of a materialised array 0.9 ms. As a max, a compare and a min of the iota the same
draw takes 4.3 ms; a tokenizer code draw over [512, 512] 5.0 -> 1.3-1.5 ms.
Ties give the first index; a row with a NaN gives its first NaN (max propagates NaN and
`x != x` marks it), exactly as jnp.argmax.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

__all__ = ["argmax_last"]


def argmax_last(x: Float[Array, "*B K"]) -> Int[Array, "*B"]:
    """Index of the first maximum of `x` along its last axis (int32)."""
    if x.ndim < 1 or x.shape[-1] < 1:
        raise ValueError(f"argmax_last: expected [..., K] with K >= 1, got shape {x.shape}")
    k = x.shape[-1]
    top = jnp.max(x, axis=-1, keepdims=True)
    hit = (x == top) | (x != x)
    iota = jax.lax.broadcasted_iota(jnp.int32, x.shape, x.ndim - 1)
    return jnp.min(jnp.where(hit, iota, jnp.int32(k)), axis=-1)
