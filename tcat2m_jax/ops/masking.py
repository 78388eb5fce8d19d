"""Masking schedule and training masks of the masked motion transformer (docs/design.md section 5).

Token ids: codes 0..K-1, mask id K, pad id K+1 (the residual transformer uses K as pad).

    cosine_schedule(t) -> gamma(t) = cos(pi t / 2)   (share of tokens masked at time t)
    lengths_to_mask(lengths [B], n) -> valid [B, N] bool
    lowest_k_mask(scores [B, N], num [B], eligible [B, N]) -> [B, N] bool
    training_mask(key, codes [B, N], lengths [B], *, num_codes, ...) -> TrainingMask

`training_mask` follows MoMask's `MaskTransformer.forward` (EricGuo5513/momask-codes,
models/mask_transformer/transformer.py), with one deliberate change: the round(gamma(t) * len)
masked positions (at least one) are drawn among each sample's valid positions, so the count is
exact; MoMask ranks a permutation over all N positions and then drops the padded ones, which
masks fewer tokens than the schedule asks for in short clips.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

__all__ = ["TrainingMask", "cosine_schedule", "lengths_to_mask", "lowest_k_mask",
           "training_mask", "num_masked"]


def cosine_schedule(t: Float[ArrayLike, "*S"]) -> Float[Array, "*S"]:
    """gamma(t) = cos(pi t / 2): 1 at t=0 (all masked), 0 at t=1."""
    return jnp.cos(jnp.pi * jnp.asarray(t, jnp.float32) / 2)


def num_masked(gamma: Float[Array, "*#S"], lengths: Int[Array, "*S"]) -> Int[Array, "*S"]:
    """round(gamma * length), at least one where length > 0 (torch.round: half to even).

    `gamma` broadcasts against `lengths` (`decode_schedule` passes [S, 1] with [S, B])."""
    n = jnp.round(gamma * lengths.astype(jnp.float32)).astype(jnp.int32)
    return jnp.where(lengths > 0, jnp.maximum(n, 1), 0)


def lengths_to_mask(lengths: Int[Array, " B"], n: int) -> Bool[Array, "B N"]:
    """valid[b, i] = i < lengths[b]."""
    return jnp.arange(n)[None, :] < lengths[:, None]


def lowest_k_mask(scores: Float[Array, "B N"], num: Int[Array, " B"],
                  eligible: Bool[Array, "B N"]) -> Bool[Array, "B N"]:
    """The `num[b]` eligible positions of row b with the lowest scores (ties: lower index first).

    Ineligible positions are never chosen, even when `num[b]` exceeds the eligible count.
    """
    ranked = jnp.where(eligible, scores, jnp.inf)
    # Stable double argsort = the rank of each position within its row.
    ranks = jnp.argsort(jnp.argsort(ranked, axis=1, stable=True), axis=1, stable=True)
    return (ranks < num[:, None]) & eligible


class TrainingMask(NamedTuple):
    """inputs [B, N]: ids fed to the transformer (mask id / random code / kept, pad at padding);
    labels [B, N]: the true code at masked positions, `ignore_id` elsewhere;
    masked [B, N] bool: positions the loss is taken on."""

    inputs: jax.Array
    labels: jax.Array
    masked: jax.Array


def training_mask(key: jax.Array, codes: Int[Array, "B N"], lengths: Int[Array, " B"], *,
                  num_codes: int, random_prob: float = 0.1, mask_prob: float = 0.88,
                  mask_id: int | None = None, pad_id: int | None = None,
                  ignore_id: int | None = None) -> TrainingMask:
    """BERT-style masking with the cosine schedule.

    t ~ U(0, 1) per sample; round(gamma(t) * len) valid positions (at least one) are masked;
    of those, each becomes a random code with probability `random_prob`, else the mask id with
    probability `mask_prob`, else keeps its code. Padded positions (>= length) become `pad_id`.

    Args:
      key: PRNG key.
      codes: [B, N] int codes in [0, num_codes).
      lengths: [B] valid tokens per sample (1..N).
      num_codes: K. `mask_id` defaults to K, `pad_id` to K+1, `ignore_id` (label of unmasked
        positions, as MoMask's `ignore_index`) to `mask_id`.
    """
    if codes.ndim != 2:
        raise ValueError(f"codes: expected [B, N] ids, got shape {codes.shape}")
    if lengths.shape != codes.shape[:1]:
        raise ValueError(f"lengths: expected shape ({codes.shape[0]},) [B], got {lengths.shape}")
    if num_codes < 1:
        raise ValueError(f"num_codes: expected >= 1, got {num_codes}")
    mask_id = num_codes if mask_id is None else mask_id
    pad_id = num_codes + 1 if pad_id is None else pad_id
    ignore_id = mask_id if ignore_id is None else ignore_id
    b, n = codes.shape
    k_t, k_perm, k_rand, k_rid, k_mid = jax.random.split(key, 5)
    valid = lengths_to_mask(lengths, n)
    t = jax.random.uniform(k_t, (b,))
    count = num_masked(cosine_schedule(t), jnp.minimum(lengths, n))
    masked = lowest_k_mask(jax.random.uniform(k_perm, (b, n)), count, valid)

    replace_random = masked & (jax.random.uniform(k_rid, (b, n)) < random_prob)
    replace_mask = masked & ~replace_random & (jax.random.uniform(k_mid, (b, n)) < mask_prob)
    random_codes = jax.random.randint(k_rand, (b, n), 0, num_codes, dtype=codes.dtype)
    inputs = jnp.where(replace_random, random_codes, codes)
    inputs = jnp.where(replace_mask, jnp.asarray(mask_id, codes.dtype), inputs)
    inputs = jnp.where(valid, inputs, jnp.asarray(pad_id, codes.dtype))
    labels = jnp.where(masked, codes, jnp.asarray(ignore_id, codes.dtype))
    return TrainingMask(inputs=inputs, labels=labels, masked=masked)
