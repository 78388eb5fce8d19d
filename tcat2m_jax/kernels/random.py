"""Dropout masks and Gumbel noise: `jax.random`, or counter-based hash bits (cheap on CPU). Pure.

    bernoulli(key, p, shape) -> bool [*shape]        True with probability p
    gumbel(key, shape, dtype=float32) -> [*shape]     standard Gumbel noise

The plain forms are `jax.random.bernoulli` and `jax.random.gumbel`; the CPU forms
(`tcat2m_jax.kernels` "cpu") are `hash_bernoulli` and `hash_gumbel`: the same distributions,
other streams (the bits of a key differ between the two settings).

    hash_bits(key, shape) -> uint32 [*shape]
    hash_bernoulli(key, p, shape) -> bool [*shape]   (True with probability p, to 2^-32)
    hash_uniform(key, shape, dtype=float32) -> [*shape] in the open interval (0, 1)
    hash_gumbel(key, shape, dtype=float32) -> [*shape] standard Gumbel noise

Why: on XLA:CPU, bits from the default threefry2x32 key (and from `rbg` keys) are expensive
per element, so `jax.random.bernoulli` made the dropout masks a visible part of the tokenizer's
training step, and `jax.random.gumbel` a visible part of every sampling step. Dropout and
Gumbel-max sampling do not need a cryptographic generator, only uniform, independent-looking
bits that are a pure function of (key, position). Here each element's flat index `c` goes
through two rounds of the 32-bit "lowbias32" integer hash (Chris Wellons, "Hash Prospector",
2018: multipliers 0x7feb352d and 0x846ca68b, shifts 16/15/16), keyed by two words drawn from
`key` with `jax.random.bits`:

    h = mix(mix(c + k0) ^ k1)

That is one fused elementwise loop of shifts, xors and multiplies. The same bits give the Gumbel
noise of token sampling (`ops.sampling`) and of the quantizer's code draws (`ops.quantize`), and
the dropout masks of `nn.dropout`. Two keys that share k0 but not k1 give unrelated streams;
streams are never shifted copies of each other unless both words collide. Deterministic in the key,
so training resumes bit for bit.

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, UInt32

from tcat2m_jax.kernels import cpu_kernels

__all__ = ["bernoulli", "gumbel", "hash_bits", "hash_bernoulli", "hash_uniform", "hash_gumbel"]

_M1 = 0x7FEB352D
_M2 = 0x846CA68B


def _mix(h: jax.Array) -> jax.Array:
    """lowbias32: a bijection of uint32 with strong avalanche."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(_M1)
    h = h ^ (h >> 15)
    h = h * jnp.uint32(_M2)
    return h ^ (h >> 16)


def hash_bits(key: jax.Array, shape: tuple[int, ...]) -> UInt32[Array, "*S"]:
    """Uniform uint32 bits of `shape`, a pure function of `key` (a typed or raw JAX key)."""
    size = math.prod(shape)
    if size >= 2**32:
        raise ValueError(f"shape: expected fewer than 2^32 elements, got {shape} ({size})")
    words = jax.random.bits(key, (2,), jnp.uint32)
    counter = jax.lax.iota(jnp.uint32, size).reshape(shape)
    return _mix(_mix(counter + words[0]) ^ words[1])


def hash_bernoulli(key: jax.Array, p: float, shape: tuple[int, ...]) -> Bool[Array, "*S"]:
    """Bool array of `shape`, True with probability `p` (a Python float in [0, 1])."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p: expected a probability in [0, 1], got {p!r}")
    if p >= 1.0:
        return jnp.ones(shape, jnp.bool_)
    threshold = jnp.uint32(min(2**32 - 1, round(p * 2**32)))
    return hash_bits(key, shape) < threshold


def hash_uniform(key: jax.Array, shape: tuple[int, ...],
                 dtype=jnp.float32) -> Float[Array, "*S"]:
    """Uniform floats in the open interval (0, 1): the top 24 bits, centred in their bin
    ((m + 0.5) / 2^24), so neither 0 nor 1 occurs and log(u), log(1 - u) stay finite."""
    m = (hash_bits(key, shape) >> 8).astype(dtype)
    return (m + 0.5) * jnp.asarray(2.0**-24, dtype)


def hash_gumbel(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> Float[Array, "*S"]:
    """Standard Gumbel noise -log(-log(u)), u from `hash_uniform` (|values| < 17.4)."""
    return -jnp.log(-jnp.log(hash_uniform(key, shape, dtype)))


def bernoulli(key: jax.Array, p: float, shape: tuple[int, ...]) -> Bool[Array, "*S"]:
    """Bool array of `shape`, True with probability `p` (a Python float in [0, 1])."""
    if cpu_kernels():
        return hash_bernoulli(key, p, shape)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p: expected a probability in [0, 1], got {p!r}")
    return jax.random.bernoulli(key, p, shape)


def gumbel(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> Float[Array, "*S"]:
    """Standard Gumbel noise of `shape`."""
    if cpu_kernels():
        return hash_gumbel(key, shape, dtype)
    return jax.random.gumbel(key, shape, dtype)
