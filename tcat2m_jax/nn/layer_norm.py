"""`LayerNorm`: `nnx.LayerNorm` whose backward pass is `kernels.layer_norm`'s closed form.

Same parameters (`scale [D]`, `bias [D]`), names and values as `nnx.LayerNorm`, so checkpoints
and importers are unchanged. Only the plain case takes the fast path: normalisation and features
on the last axis, scale and bias present, two-pass variance, no dtype/axis_name/mask; anything
else falls back to `nnx.LayerNorm.__call__`.
"""

from __future__ import annotations

import jax
from flax import nnx

from tcat2m_jax.kernels.layer_norm import layer_norm


class LayerNorm(nnx.LayerNorm):
    def _plain(self, x: jax.Array) -> bool:
        last = (-1, x.ndim - 1)
        return (self.dtype is None and not self.use_fast_variance and self.axis_name is None
                and self.scale is not None and self.bias is not None
                and self.reduction_axes in last + ((-1,), (x.ndim - 1,))
                and self.feature_axes in last + ((-1,), (x.ndim - 1,))
                and x.dtype == self.scale[...].dtype)

    def __call__(self, x: jax.Array, *, mask: jax.Array | None = None) -> jax.Array:
        if mask is not None or x.ndim < 1 or not self._plain(x):
            return super().__call__(x, mask=mask)
        return layer_norm(x, self.scale[...], self.bias[...], eps=self.epsilon)
