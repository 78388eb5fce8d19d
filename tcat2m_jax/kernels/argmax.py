"""`argmax_last`: jnp.argmax over the last axis, or as two plain reductions. Pure.

    argmax_last(x [..., K]) -> int32 [...]    the first index of the maximum (NaN counts as
                                              the maximum, as in jnp.argmax)

The plain form is `jnp.argmax(x, axis=-1)`; the CPU form (`tcat2m_jax.kernels` "cpu") gives the
same indices. Why the CPU form: XLA:CPU lowers `jnp.argmax` to a variadic (value, index) reduction
and fuses the elementwise producer of its input into that reduction's scalar loop. For Gumbel-max
sampling the producer is the noise (a hash, two logs), and the fused scalar loop takes several
times longer than computing the noisy logits and taking the argmax of the materialised array apart.
As a max, a compare and a min of the iota (two plain reductions), the noise is no longer computed
inside a variadic reduction's scalar loop. Ties give the first index; a row with a NaN gives its
first NaN (max propagates NaN and `x != x` marks it), exactly as jnp.argmax.

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int, Real

from tcat2m_jax.kernels import cpu_kernels

__all__ = ["argmax_last"]


def argmax_last(x: Real[Array, "*B K"]) -> Int[Array, "*B"]:
    """Index of the first maximum of `x` along its last axis (int32)."""
    if x.ndim < 1 or x.shape[-1] < 1:
        raise ValueError(f"argmax_last: expected [..., K] with K >= 1, got shape {x.shape}")
    if not cpu_kernels():
        return jnp.argmax(x, axis=-1).astype(jnp.int32)
    k = x.shape[-1]
    top = jnp.max(x, axis=-1, keepdims=True)
    hit = (x == top) | (x != x)
    iota = jax.lax.broadcasted_iota(jnp.int32, x.shape, x.ndim - 1)
    return jnp.min(jnp.where(hit, iota, jnp.int32(k)), axis=-1)
