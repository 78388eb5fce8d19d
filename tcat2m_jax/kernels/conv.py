"""1D convolution: XLA's, or computed the way XLA:CPU runs fastest. Pure.

    conv1d(x [B, T, I], kernel [K, I, O], bias [O] | None, *, stride=1, padding=(lo, hi),
           dilation=1) -> [B, T', O]       T' = (T + lo + hi - (K - 1) dilation - 1) // stride + 1

The plain form is `lax.conv_general_dilated(x, kernel, (stride,), [padding],
rhs_dilation=(dilation,))` (+ bias) on channels-last arrays. The CPU form (`tcat2m_jax.kernels`
"cpu") has the same values and gradients up to float rounding, with no kernel flip in the
gradients and no multiply-adds on the padding of dilated convolutions; reverse-mode only
(`jax.custom_vjp`).

Why the CPU form (float32 on XLA:CPU):
- The input gradient of a convolution is a convolution with the kernel's taps reversed and its
  in/out axes swapped. XLA emits that as one fused reverse + transpose of the kernel, a copy
  its CPU emitter runs much slower than a plain transpose, once per conv per step. Here the
  taps are not reversed: the output gradient is reversed in time instead (contiguous rows,
  fused into neighbouring ops), convolved with the only-transposed kernel, and the result
  reversed back.
- A stride-s convolution with K = 2 s taps (the encoder's down-sampling, K 4, stride 2) is a
  stride-1, 2-tap convolution over blocks of s frames (channels s I): pad, reshape, convolve.
  Its input gradient is then a stride-1 convolution too, instead of XLA's convolution over the
  zero-dilated output gradient. The kernel gradient keeps XLA's strided form, which is faster
  than the blocked one.
- A 1-tap, stride-1, unpadded convolution (the residual blocks' 1x1 convs) is a dense map of
  the channels: `kernels.linear.linear`. Its kernel gradient is then one dot over the B T rows,
  without the [I, T, B] transpose of the activations that XLA's kernel gradient reads (a
  full-reversal copy, slow in XLA:CPU's emitter), and its input gradient reads the kernel
  transposed in the dot.
- A dilated stride-1 convolution (the residual blocks' dilation-3 and -9 convs) is a sum of
  one dense map per tap (`kernels.linear.linear`), each over only the frames where that tap reads
  x rather than the zero padding. XLA's convolution multiplies the padding too: 12.5% of its
  multiply-adds at 16 frames with dilation 3, 37.5% at 16 frames with dilation 9 (19% at 32).
  Without dilation the padding is a few percent of the work and the two forms took the same
  time, so those keep XLA's convolution.

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels
from tcat2m_jax.kernels.linear import linear

__all__ = ["conv1d"]

_DIMS = ("NWC", "WIO", "NWC")


def _xla_conv(x, kernel, stride, padding, dilation):
    return jax.lax.conv_general_dilated(x, kernel, (stride,), [padding], rhs_dilation=(dilation,),
                                        dimension_numbers=_DIMS)


def _kernel_grad(x, g, kernel, stride, padding):
    """XLA's kernel gradient of the undilated `_xla_conv` (activations transposed, no flip)."""
    return jax.vjp(lambda k: _xla_conv(x, k, stride, padding, 1), kernel)[1](g)[0]


def _conv_taps(x, kernel, padding, dilation):
    """Stride-1 conv as one dense map per tap, over the output frames where the tap reads x.

    Output frame u reads x[u + k d - lo] through tap k; the frames where that index falls in
    the padding get nothing from tap k (zeros), so they are left out of its map.
    """
    b, t, _ = x.shape
    lo, hi = padding
    t_out = t + lo + hi - (kernel.shape[0] - 1) * dilation
    y = jnp.zeros((b, t_out, kernel.shape[2]), x.dtype)  # frames no tap reaches stay zero
    for k in range(kernel.shape[0]):
        shift = k * dilation - lo
        first, stop = max(0, -shift), min(t_out, t - shift)  # output frames [first, stop)
        if stop > first:
            part = linear(x[:, first + shift:stop + shift], kernel[k], None)
            y = y + jnp.pad(part, ((0, 0), (first, t_out - stop), (0, 0)))
    return y


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _conv_unit_stride(x, kernel, padding):
    """Stride-1, undilated conv (dilated ones go through `_conv_taps`)."""
    return _xla_conv(x, kernel, 1, padding, 1)


def _unit_fwd(x, kernel, padding):
    return _xla_conv(x, kernel, 1, padding, 1), (x, kernel)


def _unit_bwd(padding, res, g):
    """dx[t] = sum_k g[t + lo - k] W_k^T, computed in reversed time with unreversed taps.

    With r(a)[u] = a[len - 1 - u] and span = K - 1: r(dx) = conv(r(g), W^T) padded
    (span - hi, span - lo), so the kernel is only transposed, never flipped.
    """
    x, kernel = res
    span = kernel.shape[0] - 1
    flipped_pad = (span - padding[1], span - padding[0])
    dx = _xla_conv(g[:, ::-1], jnp.swapaxes(kernel, 1, 2), 1, flipped_pad, 1)[:, ::-1]
    return dx, _kernel_grad(x, g, kernel, 1, padding)


_conv_unit_stride.defvjp(_unit_fwd, _unit_bwd)


def _blocked(x, kernel, stride, padding):
    """Stride-s, K = m s conv (padding p both sides): a stride-1, m-tap conv over s-frame blocks."""
    b, t, c = x.shape
    k, _, o = kernel.shape
    total = t + 2 * padding
    extra = -total % stride  # right zeros so that the blocks tile; no valid output reads them
    xb = jnp.pad(x, ((0, 0), (padding, padding + extra), (0, 0)))
    xb = xb.reshape(b, (total + extra) // stride, stride * c)  # block u = frames s u .. s u + s - 1
    y = _conv_unit_stride(xb, kernel.reshape(k // stride, stride * c, o), (0, 0))
    return y[:, :(total - k) // stride + 1]


@partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv_blocked(x, kernel, stride, padding):
    return _blocked(x, kernel, stride, padding)


def _blocked_fwd(x, kernel, stride, padding):
    return _blocked(x, kernel, stride, padding), (x, kernel)


def _blocked_bwd(stride, padding, res, g):
    x, kernel = res
    dx = jax.vjp(lambda v: _blocked(v, kernel, stride, padding), x)[1](g)[0]
    return dx, _kernel_grad(x, g, kernel, stride, (padding, padding))


_conv_blocked.defvjp(_blocked_fwd, _blocked_bwd)


def conv1d(x: Float[ArrayLike, "B T I"], kernel: Float[ArrayLike, "K I O"],
           bias: Float[ArrayLike, " O"] | None = None, *, stride: int = 1,
           padding: tuple[int, int] = (0, 0), dilation: int = 1) -> Float[Array, "B To O"]:
    """`torch.nn.Conv1d` semantics on [B, T, C] (cross-correlation, zero padding)."""
    if x.ndim != 3 or kernel.ndim != 3 or x.shape[-1] != kernel.shape[1]:
        raise ValueError(f"conv1d: expected x [B, T, I] and kernel [K, I, O], got shapes "
                         f"{tuple(x.shape)} and {tuple(kernel.shape)}")
    lo, hi = (int(p) for p in padding)
    if stride < 1 or dilation < 1 or lo < 0 or hi < 0:
        raise ValueError(f"conv1d: expected stride >= 1, dilation >= 1 and padding >= 0, got "
                         f"stride {stride}, dilation {dilation}, padding {padding}")
    if x.shape[1] + lo + hi < (kernel.shape[0] - 1) * dilation + 1:
        raise ValueError(f"conv1d: {x.shape[1]} frames (+ padding {padding}) are fewer than "
                         f"the kernel's span {(kernel.shape[0] - 1) * dilation + 1}")
    if not cpu_kernels():
        y = _xla_conv(x, kernel, stride, (lo, hi), dilation)
    elif kernel.shape[0] == 1 and stride == 1 and (lo, hi) == (0, 0):
        return linear(x, kernel[0], bias)  # a 1x1 conv maps channels (dilation is moot)
    else:
        y = _cpu_conv(x, kernel, stride, (lo, hi), dilation)
    return y if bias is None else y + bias[None, None]


def _cpu_conv(x, kernel, stride, padding, dilation):
    lo, hi = padding
    if stride == 1 and dilation > 1:
        return _conv_taps(x, kernel, padding, dilation)
    if stride == 1:
        return _conv_unit_stride(x, kernel, padding)
    if dilation == 1 and lo == hi and kernel.shape[0] % stride == 0:
        return _conv_blocked(x, kernel, stride, lo)
    return _xla_conv(x, kernel, stride, padding, dilation)
