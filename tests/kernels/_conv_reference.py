"""Reference convolution and random operands shared by the conv and up-sampling tests."""

from __future__ import annotations

import jax

_DIMS = ("NWC", "WIO", "NWC")


def reference_conv(x, kernel, bias, *, stride=1, padding=(0, 0), dilation=1):
    """lax.conv_general_dilated on [B, T, I] x [K, I, O] (+ bias [O]): what conv1d must equal."""
    y = jax.lax.conv_general_dilated(x, kernel, (stride,), [padding], rhs_dilation=(dilation,),
                                     dimension_numbers=_DIMS)
    return y if bias is None else y + bias[None, None]


def conv_operands(key, batch, t, k, dtype):
    """x [batch, t, 5], kernel [k, 5, 4], bias [4], standard normal."""
    kx, kw, kb = jax.random.split(key, 3)
    return (jax.random.normal(kx, (batch, t, 5), dtype), jax.random.normal(kw, (k, 5, 4), dtype),
            jax.random.normal(kb, (4,), dtype))
