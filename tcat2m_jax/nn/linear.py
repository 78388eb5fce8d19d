"""`Linear`: `nnx.Linear` whose backward pass uses `ops.linear` (fast weight gradients on CPU).

    Linear(in_features, out_features, *, use_bias=True, kernel_init=..., bias_init=..., rngs)
        (x [..., in]) -> [..., out]

Same parameters (`kernel [in, out]`, `bias [out]`), names and values as `nnx.Linear`, so
checkpoints and importers are unchanged. Layers built with a `dtype`, `precision`,
`preferred_element_type` or custom `dot_general` fall back to `nnx.Linear.__call__`.
"""

from __future__ import annotations

import jax
from flax import nnx

from tcat2m_jax.ops.linear import linear


class Linear(nnx.Linear):
    def _plain(self) -> bool:
        return (self.dtype is None and self.precision is None
                and self.preferred_element_type is None
                and self.dot_general is jax.lax.dot_general)

    def __call__(self, inputs: jax.Array, out_sharding=None) -> jax.Array:
        kernel = self.kernel[...]
        if out_sharding is not None or not self._plain() or inputs.dtype != kernel.dtype:
            return super().__call__(inputs, out_sharding=out_sharding)
        if inputs.ndim < 1 or inputs.shape[-1] != kernel.shape[0]:
            raise ValueError(f"Linear: expected inputs [..., {kernel.shape[0]}], got shape "
                             f"{tuple(inputs.shape)}")
        return linear(inputs, kernel, self.bias[...] if self.bias is not None else None)
