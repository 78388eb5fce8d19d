"""1D-convolutional encoder and decoder of the TCaS-VQ-VAE (Flax NNX, channels-last).

docs/design.md section 3; layer order from the golden README section "RVQVAE" (the MoMask
`models/vq/encdec.py` / `resnet.py` structure used by Giat995/TCA-T2M):

    Encoder: conv3(F -> W), ReLU, down_t x [conv(k=2s, stride s, pad s//2), Resnet1D],
             conv3(W -> D)                                              [B, T, F] -> [B, T/4, D]
    Decoder: conv3(D -> W), ReLU, down_t x [Resnet1D, nearest x2 upsample, conv3],
             conv3, ReLU, conv3(W -> F)                                 [B, T/4, D] -> [B, T, F]
    Resnet1D: depth pre-activation blocks (ReLU, dilated conv3, ReLU, conv1, dropout, + skip),
              dilations growth**i in reverse order (9, 3, 1 for depth 3, growth 3).

Arrays are [B, T, C] (torch uses (B, C, T)); conv kernels are [k, C_in, C_out] (torch
(C_out, C_in, k)). Initialisation follows torch's Conv1d default (uniform +-1/sqrt(fan_in)).
Dropout follows NNX: active unless the module is in eval mode (`model.eval()` / `nnx.view`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.kernels.conv import conv1d as conv1d_op
from tcat2m_jax.kernels.upsample import upsample_conv
from tcat2m_jax.nn.dropout import Dropout


def _torch_uniform(fan_in: int):
    bound = 1.0 / math.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class Conv1d(nnx.Conv):
    """`nnx.Conv` (same parameters and names) computed by `kernels.conv.conv1d` on [B, T, C].

    Only how it is computed differs (no kernel flip in the backward pass, blocked strided convs,
    dilated convs per tap; see kernels/conv.py).
    Inputs or settings outside that op (other ranks, string padding, groups, masks, input
    dilation) fall back to `nnx.Conv`.
    """

    def __call__(self, inputs: jax.Array, out_sharding=None) -> jax.Array:
        stride, dilation = _single(self.strides), _single(self.kernel_dilation)
        padding = _explicit_pair(self.padding)
        if (inputs.ndim != 3 or out_sharding is not None or stride is None or dilation is None
                or padding is None or _single(self.input_dilation) != 1 or self.mask is not None
                or self.feature_group_count != 1 or self.kernel.ndim != 3):
            return super().__call__(inputs, out_sharding=out_sharding)
        bias = None if self.bias is None else self.bias[...]
        return conv1d_op(inputs, self.kernel[...], bias, stride=stride, padding=padding,
                         dilation=dilation)


def _single(value) -> int | None:
    """An int from an int or a 1-sequence (None -> 1, as nnx.Conv); None when not 1-D."""
    if value is None:
        return 1
    if isinstance(value, int):
        return value
    return int(value[0]) if len(value) == 1 else None


def _explicit_pair(padding) -> tuple[int, int] | None:
    """(lo, hi) from nnx.Conv's `[(lo, hi)]` padding; None for any other form (str, int, ...)."""
    if not isinstance(padding, (list, tuple)) or len(padding) != 1:
        return None
    pair = padding[0]
    if not isinstance(pair, (list, tuple)) or len(pair) != 2:
        return None
    return int(pair[0]), int(pair[1])


def conv1d(in_ch: int, out_ch: int, kernel: int, *, stride: int = 1, padding: int = 0,
           dilation: int = 1, rngs: nnx.Rngs) -> Conv1d:
    """`torch.nn.Conv1d(in_ch, out_ch, kernel, stride, padding, dilation)` on [B, T, C]."""
    init = _torch_uniform(in_ch * kernel)
    return Conv1d(in_ch, out_ch, kernel, strides=stride, padding=[(padding, padding)],
                  kernel_dilation=dilation, kernel_init=init, bias_init=init, rngs=rngs)


class ResBlock(nnx.Module):
    """Pre-activation residual block: x + dropout(conv1(relu(conv3_dilated(relu(x)))))."""

    def __init__(self, width: int, dilation: int, *, dropout: float, rngs: nnx.Rngs):
        self.conv1 = conv1d(width, width, 3, padding=dilation, dilation=dilation, rngs=rngs)
        self.conv2 = conv1d(width, width, 1, rngs=rngs)
        self.dropout = Dropout(dropout, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, T, W] -> [B, T, W]."""
        h = self.conv2(jax.nn.relu(self.conv1(jax.nn.relu(x))))
        return x + self.dropout(h)


class Resnet1D(nnx.Module):
    """`depth` ResBlocks with dilations growth**i, applied in reverse order (official default)."""

    def __init__(self, width: int, depth: int, growth: int, *, dropout: float, rngs: nnx.Rngs):
        dilations = [growth ** i for i in range(depth)][::-1]
        self.dilations = tuple(dilations)
        self.blocks = nnx.List([ResBlock(width, d, dropout=dropout, rngs=rngs)
                                for d in dilations])

    def __call__(self, x: jax.Array) -> jax.Array:
        for block in self.blocks:
            x = block(x)
        return x


class DownBlock(nnx.Module):
    def __init__(self, width: int, stride: int, depth: int, growth: int, *, dropout: float,
                 rngs: nnx.Rngs):
        self.conv = conv1d(width, width, 2 * stride, stride=stride, padding=stride // 2,
                           rngs=rngs)
        self.res = Resnet1D(width, depth, growth, dropout=dropout, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.res(self.conv(x))


class UpBlock(nnx.Module):
    def __init__(self, width: int, stride: int, depth: int, growth: int, *, dropout: float,
                 rngs: nnx.Rngs):
        self.stride = stride
        self.res = Resnet1D(width, depth, growth, dropout=dropout, rngs=rngs)
        self.conv = conv1d(width, width, 3, padding=1, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        # nearest upsampling in time, then conv3: computed on the frames before repeating
        bias = self.conv.bias[...] if self.conv.bias is not None else None
        return upsample_conv(self.res(x), self.conv.kernel[...], bias, factor=self.stride,
                             padding=self.conv.padding[0][0])


def _check_input(x: jax.Array, channels: int, name: str) -> None:
    if x.ndim != 3 or x.shape[-1] != channels:
        raise ValueError(f"{name}: expected [B, T, {channels}] (channels last), "
                         f"got shape {tuple(x.shape)}")


class Encoder(nnx.Module):
    """[B, T, F] -> [B, T / stride**down_t, D]."""

    def __init__(self, in_dim: int, out_dim: int, *, width: int = 512, down_t: int = 2,
                 stride_t: int = 2, depth: int = 3, dilation_growth_rate: int = 3,
                 dropout: float = 0.2, rngs: nnx.Rngs):
        self.in_dim = in_dim
        self.conv_in = conv1d(in_dim, width, 3, padding=1, rngs=rngs)
        self.down = nnx.List([DownBlock(width, stride_t, depth, dilation_growth_rate,
                                        dropout=dropout, rngs=rngs) for _ in range(down_t)])
        self.conv_out = conv1d(width, out_dim, 3, padding=1, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        _check_input(x, self.in_dim, "x")
        h = jax.nn.relu(self.conv_in(x))
        for block in self.down:
            h = block(h)
        return self.conv_out(h)


class Decoder(nnx.Module):
    """[B, N, D] -> [B, N * stride**down_t, F]."""

    def __init__(self, out_dim: int, in_dim: int, *, width: int = 512, down_t: int = 2,
                 stride_t: int = 2, depth: int = 3, dilation_growth_rate: int = 3,
                 dropout: float = 0.2, rngs: nnx.Rngs):
        self.in_dim = in_dim
        self.conv_in = conv1d(in_dim, width, 3, padding=1, rngs=rngs)
        self.up = nnx.List([UpBlock(width, stride_t, depth, dilation_growth_rate,
                                    dropout=dropout, rngs=rngs) for _ in range(down_t)])
        self.conv_mid = conv1d(width, width, 3, padding=1, rngs=rngs)
        self.conv_out = conv1d(width, out_dim, 3, padding=1, rngs=rngs)

    def __call__(self, z: jax.Array) -> jax.Array:
        _check_input(z, self.in_dim, "z")
        h = jax.nn.relu(self.conv_in(z))
        for block in self.up:
            h = block(h)
        return self.conv_out(jax.nn.relu(self.conv_mid(h)))
