"""Nearest upsampling followed by a 'same' convolution, with or without forming the upsampled
array. Pure.

    upsample_conv(x [B, T, I], kernel [K, I, O], bias [O] | None, *, factor s, padding p)
        -> [B, s T, O]  ==  conv(repeat(x, s, axis=1), kernel, padding p) + bias

The plain form is that expression; the CPU form (`tcat2m_jax.kernels` "cpu") never forms the
repeated array. The decoder's up blocks upsample by repeating every frame s times and then convolve
(K = 3, p = 1). Output frame u = s t + r reads upsampled frames u - p + j, j < K, which are input
frames t + floor((r - p + j) / s): for each phase r the K taps fall on only a few distinct input
frames. Summing the taps that share an input frame gives, per phase, a short convolution over x
itself: for s = 2, K = 3, p = 1 the even outputs are `w0 x[t-1] + (w1 + w2) x[t]` and the odd ones
`(w0 + w1) x[t] + w2 x[t+1]`. That is 2 K' = 4 taps at T frames instead of K = 3 taps at 2 T
frames, a third fewer multiply-adds, and no repeated array in the forward or the backward pass.
Zero padding of the upsampled array is zero padding of x (upsampled frame v < 0 iff floor(v / s) <
0), so the result equals the plain expression up to float rounding of the summed taps. Parameters
keep their layout: gradients reach the K taps through the sums. The short convolutions are
`kernels.conv.conv1d`, so this is reverse-mode only (`jax.custom_vjp`).

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels
from tcat2m_jax.kernels.conv import conv1d

__all__ = ["upsample_conv"]


def _phase_kernel(kernel: ArrayLike, phase: int, factor: int, padding: int
                  ) -> tuple[jax.Array, tuple[int, int]]:
    """The kernel over input-frame offsets for output phase `phase`, and its (left, right) pad."""
    offsets = [(phase - padding + j) // factor for j in range(kernel.shape[0])]
    lo, hi = offsets[0], offsets[-1]
    taps = []
    for off in range(lo, hi + 1):  # every offset in [lo, hi] has a tap: offsets step by 0 or 1
        shared = [kernel[j] for j, o in enumerate(offsets) if o == off]
        taps.append(sum(shared[1:], shared[0]))
    return jnp.stack(taps), (-lo, hi)


def upsample_conv(x: Float[ArrayLike, "B T I"], kernel: Float[ArrayLike, "K I O"],
                  bias: Float[ArrayLike, " O"] | None, *, factor: int, padding: int
                  ) -> Float[Array, "B sT O"]:
    """`conv(repeat(x, factor, axis=1), kernel, padding) + bias` for a length-preserving conv."""
    if x.ndim != 3 or kernel.ndim != 3 or x.shape[-1] != kernel.shape[1]:
        raise ValueError(f"upsample_conv: expected x [B, T, I] and kernel [K, I, O], got shapes "
                         f"{tuple(x.shape)} and {tuple(kernel.shape)}")
    if factor < 1 or kernel.shape[0] != 2 * padding + 1:
        raise ValueError(f"upsample_conv: expected factor >= 1 and kernel size 2 * padding + 1 "
                         f"(a length-preserving conv), got factor {factor}, kernel size "
                         f"{kernel.shape[0]}, padding {padding}")
    if not cpu_kernels():
        return conv1d(jnp.repeat(x, factor, axis=1), kernel, bias, padding=(padding, padding))
    phases = []
    for r in range(factor):
        k, pad = _phase_kernel(kernel, r, factor, padding)
        phases.append(conv1d(x, k, padding=pad))
    b, t = x.shape[:2]
    y = jnp.stack(phases, axis=2).reshape(b, factor * t, kernel.shape[2])  # [B, T, s, O] -> frames
    return y if bias is None else y + bias[None, None]
