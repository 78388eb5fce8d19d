"""Token embedding followed by a Linear: gather then map (plain), or map the table then gather
(CPU). Pure.

    embed_project(table [V, E], ids [...], kernel [E, D], bias [D] | None) -> [..., D]
        == take(table, ids) @ kernel + bias

The plain form gathers the embeddings of `ids` and maps each. The CPU form
(`tcat2m_jax.kernels` "cpu") maps the V table rows and gathers those: the same values and
gradients (up to float rounding), with V instead of the number of ids rows through the Linear
(the masked transformer: V = K + 2 = 514 rows against 49 x 64 = 3136 ids in a training batch,
~6x fewer multiply-adds forward and backward; docs/performance.md: masked step ~1%).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

from tcat2m_jax.kernels import cpu_kernels
from tcat2m_jax.kernels.linear import linear

__all__ = ["embed_project"]


def embed_project(table: Float[ArrayLike, "V E"], ids: Int[ArrayLike, "*N"],
                  kernel: Float[ArrayLike, "E D"], bias: Float[ArrayLike, " D"] | None
                  ) -> Float[Array, "*N D"]:
    """`take(table, ids, axis=0) @ kernel + bias`: ids [...] in [0, V) -> [..., D]."""
    if cpu_kernels():
        return jnp.take(linear(table, kernel, bias), ids, axis=0)
    return linear(jnp.take(table, ids, axis=0), kernel, bias)
