"""Dense layers whose backward pass uses `kernels.linear` (fast weight gradients on CPU).

    Linear(in_features, out_features, *, use_bias=True, kernel_init=..., bias_init=..., rngs)
        (x [..., in]) -> [..., out]             kernel [in, out] (nnx layout)
    LinearT(in_features, out_features, *, use_bias=True, kernel_init=..., bias_init=..., rngs)
        (x [..., in]) -> [..., out]             weight [out, in] (torch layout)

`Linear` has the parameters (`kernel [in, out]`, `bias [out]`), names and values of
`nnx.Linear`. Layers built with a `dtype`, `precision`, `preferred_element_type` or custom
`dot_general` fall back to `nnx.Linear.__call__`.

`LinearT` is the same map with the weight stored transposed, for layers that narrow
(in > out, e.g. a feed-forward block's second linear). Its weight gradient is then computed
in the orientation XLA:CPU's dot is fast at (`kernels.linear.row_contract`) *and* has the
parameter's own layout, so the optimizer's elementwise updates read it contiguously. A narrowing
`Linear` gets that gradient transposed, and XLA fuses the transpose into every AdamW moment
update, which then reads the gradient with strides and is several times slower. The initial
values equal those of `Linear(in, out)` built from the same key (transposed).

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx
from flax.nnx.nn.linear import default_bias_init, default_kernel_init

from tcat2m_jax.kernels.linear import linear, linear_t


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


class LinearT(nnx.Module):
    """x [..., in] -> x @ weight.T + bias [..., out]; weight [out, in], bias [out] | None.

    The initialisers are `nnx.Linear`'s and are drawn for the kernel [in, out], which is then
    stored transposed (so the values equal those of `Linear` built from the same key).
    """

    def __init__(self, in_features: int, out_features: int, *, use_bias: bool = True,
                 kernel_init=default_kernel_init, bias_init=default_bias_init,
                 rngs: nnx.Rngs):
        self.in_features = in_features
        self.out_features = out_features
        kernel = kernel_init(rngs.params(), (in_features, out_features), jnp.float32)
        self.weight = nnx.Param(kernel.T)  # [out, in]
        self.bias = nnx.Param(bias_init(rngs.params(), (out_features,), jnp.float32)) \
            if use_bias else None

    def __call__(self, inputs: jax.Array) -> jax.Array:
        if inputs.ndim < 1 or inputs.shape[-1] != self.in_features:
            raise ValueError(f"LinearT: expected inputs [..., {self.in_features}], got shape "
                             f"{tuple(inputs.shape)}")
        return linear_t(inputs, self.weight[...], self.bias[...] if self.bias is not None
                        else None)
