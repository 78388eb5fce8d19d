"""Exact (erf) GELU: `jax.nn.gelu`, or torch's formula with a cheap backward pass. Pure.

    gelu(x) -> x * Phi(x) = x * (1 + erf(x / sqrt(2))) / 2          (torch's `F.gelu`, "none")

The plain form is `jax.nn.gelu(x, approximate=False)`. The CPU form (`tcat2m_jax.kernels`
"cpu") is torch's formula (`jax.nn.gelu` uses erfc instead, which XLA:CPU evaluates more slowly
than erf) with a custom reverse rule that reuses Phi(x) from the forward and needs one exp for
the density: d/dx = Phi(x) + x exp(-x^2 / 2) / sqrt(2 pi). Values agree with `jax.nn.gelu` to
5e-7 absolute in float32. Reverse-mode only (`jax.custom_vjp`).

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels

__all__ = ["gelu"]

_SQRT_HALF = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _cdf(x):
    return 0.5 * (1.0 + jax.lax.erf(x * jnp.asarray(_SQRT_HALF, x.dtype)))


def gelu(x: Float[ArrayLike, "*S"]) -> Float[Array, "*S"]:
    """x * Phi(x), Phi the standard normal CDF."""
    if cpu_kernels():
        return _cpu_gelu(x)
    return jax.nn.gelu(x, approximate=False)


@jax.custom_vjp
def _cpu_gelu(x):
    return x * _cdf(x)


def _gelu_fwd(x):
    cdf = _cdf(x)
    return x * cdf, (x, cdf)


def _gelu_bwd(res, g):
    x, cdf = res
    density = jnp.exp(-0.5 * x * x) * jnp.asarray(_INV_SQRT_2PI, x.dtype)
    return (g * (cdf + x * density),)


_cpu_gelu.defvjp(_gelu_fwd, _gelu_bwd)
