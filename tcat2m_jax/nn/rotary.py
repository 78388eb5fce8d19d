"""Rotary position embedding (RoFormer, Su et al. 2021, arXiv:2104.09864) for self-attention.

    rotary_tables(positions [N] int, head_dim) -> (cos [N, head_dim / 2], sin [N, head_dim / 2])
    rotate(x [B, H, N, Dh], tables) -> [B, H, N, Dh]

Each head's query and key vectors are split into two halves (x1, x2) and the pair (x1_i, x2_i)
is rotated by the angle `position * base ** (-2 i / Dh)`, so that the score q_m . k_n depends on
the positions only through m - n. This is ours, not the official transformers' (theirs add
sinusoidal positions to the inputs only; `transformer.rotary`, off by default): a relative
position is what a periodic motion's tokens repeat over (a stride is 3-6 tokens), and with
absolute positions alone every offset has to be read off two sinusoid vectors.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

ROTARY_BASE = 10000.0


def rotary_tables(positions: np.ndarray, head_dim: int, *, base: float = ROTARY_BASE
                  ) -> tuple[jax.Array, jax.Array]:
    """cos and sin [N, head_dim // 2] of the rotation angles of `positions` [N]."""
    if head_dim % 2:
        raise ValueError(f"rotary positions: the head dimension must be even, got {head_dim}")
    inv_freq = base ** (-np.arange(0, head_dim, 2, dtype=np.float64) / head_dim)
    angles = np.asarray(positions, np.float64)[:, None] * inv_freq[None, :]
    return jnp.asarray(np.cos(angles), jnp.float32), jnp.asarray(np.sin(angles), jnp.float32)


def rotate(x: jax.Array, tables: tuple[jax.Array, jax.Array]) -> jax.Array:
    """x [B, H, N, Dh] with each (x[..., i], x[..., Dh/2 + i]) pair rotated by its angle."""
    cos, sin = tables
    half = x.shape[-1] // 2
    if cos.shape != (x.shape[-2], half):
        raise ValueError(f"rotary tables: expected [N, Dh / 2] = {(x.shape[-2], half)}, got "
                         f"{cos.shape}")
    cos, sin = cos[None, None], sin[None, None]  # [1, 1, N, Dh / 2]
    x1, x2 = x[..., :half], x[..., half:]
    return jnp.concatenate([x1 * cos - x2 * sin, x1 * sin + x2 * cos], axis=-1)
