"""LayerNorm over the last axis: the plain expression, or with a hand-written backward pass. Pure.

    layer_norm(x [..., D], scale [D], bias [D], *, eps) -> [..., D]
        (x - mean) / sqrt(var + eps) * scale + bias      (two-pass variance, as torch)

The plain form is that expression, differentiated by autodiff. The CPU form (`tcat2m_jax.kernels`
"cpu") has its values; its backward pass is the closed form
`dx = r (g - mean(g) - x_hat mean(g x_hat))` with `g = dy * scale`, `r = 1 / sqrt(var + eps)`,
computed from the forward's saved `x_hat` and `r`: two row means instead of the chain that
autodiff builds through the mean, the centring and the variance. A custom reverse-mode rule
(`jax.custom_vjp`): `grad`/`vjp`/`vmap` work, forward mode does not.

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels

__all__ = ["layer_norm"]


def _row(v, x):  # [D] -> [1, ..., 1, D] (explicit: rank promotion raises in the tests)
    return v.reshape((1,) * (x.ndim - 1) + (-1,))


def _affine(x_hat, scale, bias):
    return x_hat * _row(scale, x_hat) + _row(bias, x_hat)


def _normalise(x, eps):
    xc = x - jnp.mean(x, axis=-1, keepdims=True)
    r = jax.lax.rsqrt(jnp.mean(xc * xc, axis=-1, keepdims=True) + eps)
    return xc * r, r


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _layer_norm(x, scale, bias, eps):
    return _affine(_normalise(x, eps)[0], scale, bias)


def _fwd(x, scale, bias, eps):
    x_hat, r = _normalise(x, eps)
    return _affine(x_hat, scale, bias), (x_hat, r, scale)


def _bwd(eps, res, dy):
    x_hat, r, scale = res
    g = dy * _row(scale, dy)
    dx = r * (g - jnp.mean(g, axis=-1, keepdims=True)
              - x_hat * jnp.mean(g * x_hat, axis=-1, keepdims=True))
    rows = tuple(range(dy.ndim - 1))
    return dx, jnp.sum(dy * x_hat, axis=rows), jnp.sum(dy, axis=rows)


_layer_norm.defvjp(_fwd, _bwd)


def layer_norm(x: Float[ArrayLike, "*B D"], scale: Float[ArrayLike, " D"],
               bias: Float[ArrayLike, " D"], *,
               eps: float) -> Float[Array, "*B D"]:
    """LayerNorm of `x` over its last axis with an affine `scale` and `bias` of shape [D]."""
    if x.ndim < 1 or scale.shape != (x.shape[-1],) or bias.shape != (x.shape[-1],):
        raise ValueError(f"layer_norm: expected x [..., D] with scale and bias [D], got shapes "
                         f"{tuple(x.shape)}, {tuple(scale.shape)}, {tuple(bias.shape)}")
    if cpu_kernels():
        return _layer_norm(x, scale, bias, float(eps))
    return _affine(_normalise(x, float(eps))[0], scale, bias)
