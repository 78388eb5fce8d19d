"""MaskGIT-style decoding of motion tokens (docs/design.md section 5). Pure: no Flax, no networks.

    top_k_filter(logits [..., K], ratio) -> logits with all but the top floor((1-ratio) K) at -inf
    sample_logits(key, logits [..., K], *, temperature, gumbel) -> ids [...]
    classifier_free_guidance(cond, uncond, scale) -> uncond + scale * (cond - uncond)
    masked_decode(key, logits_fn, lengths [B], *, seq_len, steps, cond_scale, temperature,
                  topk_ratio, equal_lengths=False, ...) -> codes [B, N]
    masked_inpaint(key, logits_fn, codes [B, N], fixed [B, N], lengths [B], ...) -> codes [B, N]
    residual_decode(key, logits_fn, base_codes [B, N], lengths [B], *, num_quantizers, ...)
        -> codes [B, N, Q]

Logits callbacks see the conditioned and the unconditioned batch in ONE call (rows 0..B-1 keep
the condition, rows B..2B-1 drop it), so a transformer runs once per step. Row r belongs to
sample r mod B; the first step of `masked_decode(..., equal_lengths=True)` passes B + 1 rows
(one unconditioned row shared by all samples):

    MaskLogitsFn:     (ids [R, N] int, drop_cond [R] bool) -> logits [R, N, K], R in {B, B+1, 2B}
    ResidualLogitsFn: (codes [2B, N, Q] int, q int32 scalar, drop_cond [2B] bool)
                      -> logits [2B, N, K'] (K' >= K; only the first K classes are sampled)

Padded positions hold `pad_id` in `ids` (a callback builds its padding mask as `ids == pad_id`).
When `cond_scale == 1` (a Python number) the callback gets only the B conditioned rows.

The decoding loop follows MoMask's `MaskTransformer.generate` (EricGuo5513/momask-codes,
models/mask_transformer/transformer.py): schedule t = linspace(0, 1, steps), round(gamma(t) *
len) tokens (at least one) re-masked by lowest confidence, confidence = softmax probability of
the chosen code under the guided logits without temperature or top-k, tokens kept at a step are
never re-masked (their confidence becomes +inf). It is one `lax.fori_loop`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, Real

from tcat2m_jax.kernels.argmax import argmax_last
from tcat2m_jax.kernels.random import gumbel as gumbel_noise
from tcat2m_jax.ops.masking import cosine_schedule, lengths_to_mask, lowest_k_mask, num_masked

# Guidance scale and temperature: a Python number, or a scalar array (traced when a jitted
# caller passes them as arguments; `_unguided` and the checks below tell the two apart).
Scale = float | Real[ArrayLike, ""]

__all__ = ["top_k_filter", "sample_logits", "classifier_free_guidance", "masked_decode",
           "masked_inpaint", "residual_decode", "decode_schedule"]

# Which predicted tokens a decoding step keeps (`masked_inpaint`'s `order`).
DECODE_ORDERS = ("confidence", "left_to_right")

MaskLogitsFn = Callable[[jax.Array, jax.Array], jax.Array]
ResidualLogitsFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def top_k_filter(logits: Float[Array, "*B K"], ratio: float) -> Float[Array, "*B K"]:
    """Keep the top floor((1 - ratio) * K) logits (at least one), set the rest to -inf.

    ratio 0.9 keeps the top 10% (MoMask's `top_k(logits, thres=0.9)`); ratio 0 keeps all.
    """
    if not 0.0 <= ratio < 1.0:
        raise ValueError(f"topk_ratio: expected a float in [0, 1), got {ratio!r}")
    num = logits.shape[-1]
    k = max(1, math.floor((1.0 - ratio) * num))
    if k >= num:
        return logits
    values, index = jax.lax.top_k(logits, k)
    filtered = jnp.full_like(logits, -jnp.inf)
    return jnp.put_along_axis(filtered, index, values, axis=-1, inplace=False)


def sample_logits(key: jax.Array, logits: Float[Array, "*B K"], *, temperature: Scale = 1.0,
                  gumbel: bool = True) -> Int[Array, "*B"]:
    """Draw ids from softmax(logits / temperature); temperature 0 gives the argmax.

    `gumbel=True`: argmax(logits / temperature + Gumbel noise) (MoMask's `gumbel_sample`), the
    noise from `kernels.random.gumbel` (a counter hash under the cpu kernels, cheaper than
    threefry on CPU) and the argmax from `kernels.argmax.argmax_last` (keeps XLA:CPU from
    fusing the noise into the argmax's scalar loop; both measured in docs/performance.md, Per
    kernel);
    `gumbel=False`: `jax.random.categorical` on logits / temperature (MoMask's multinomial
    path; threefry). Both draw from the same distribution.
    """
    scaled = logits / jnp.maximum(jnp.asarray(temperature, logits.dtype), 1e-10)
    if gumbel:
        return argmax_last(scaled + gumbel_noise(key, logits.shape, logits.dtype))
    return jax.random.categorical(key, scaled, axis=-1)


def classifier_free_guidance(cond: Float[Array, "*S"], uncond: Float[Array, "*#S"],
                             scale: Scale) -> Float[Array, "*S"]:
    """uncond + scale * (cond - uncond); scale 1 gives cond. `uncond` broadcasts (one shared
    unconditioned row for a batch of equal lengths)."""
    return uncond + scale * (cond - uncond)


def decode_schedule(lengths: Int[Array, " B"], steps: int) -> Int[Array, "S B"]:
    """Tokens masked at each step: round(gamma(s / (steps - 1)) * len), at least one."""
    t = jnp.linspace(0.0, 1.0, steps) if steps > 1 else jnp.zeros((1,))
    return num_masked(cosine_schedule(t)[:, None], jnp.broadcast_to(lengths, (steps,) +
                                                                    lengths.shape))


def _unguided(cond_scale) -> bool:
    return isinstance(cond_scale, (int, float)) and cond_scale == 1


def _guided(logits_fn, x, cond_scale, *, shared_uncond=False):
    """`logits_fn(x, drop_cond)` once on the [cond; uncond] rows of x [B, ...], combined.

    `shared_uncond`: every row's unconditioned input is the same (x[0]), so the unconditioned
    half is one row, broadcast: B + 1 rows instead of 2B.
    """
    b = x.shape[0]
    if _unguided(cond_scale):
        return logits_fn(x, jnp.zeros((b,), bool))
    u = 1 if shared_uncond else b
    drop = jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((u,), bool)])
    logits = logits_fn(jnp.concatenate([x, x[:u]], axis=0), drop)
    if logits.shape[0] != b + u:
        rows = "B+1" if shared_uncond else "2B"
        raise ValueError(f"logits_fn: expected logits with leading dim {rows}={b + u} "
                         f"([cond; uncond] rows), got shape {logits.shape}")
    return classifier_free_guidance(logits[:b], logits[b:], cond_scale)


def _check_common(steps, temperature, topk_ratio):
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    if isinstance(temperature, (int, float)) and temperature < 0:
        raise ValueError(f"temperature: expected >= 0, got {temperature!r}")
    if not 0.0 <= topk_ratio < 1.0:
        raise ValueError(f"topk_ratio: expected a float in [0, 1), got {topk_ratio!r}")


def masked_inpaint(key: jax.Array, logits_fn: MaskLogitsFn, codes: Int[Array, "B N"],
                   fixed: Bool[Array, "B N"], lengths: Int[Array, " B"], *, steps: int = 10,
                   cond_scale: Scale = 4.0, temperature: Scale = 1.0, topk_ratio: float = 0.9,
                   gumbel: bool = False, choice_temperature: float = 0.0,
                   order: str = "confidence",
                   num_codes: int | None = None, mask_id: int | None = None,
                   pad_id: int | None = None,
                   identical_first_step: bool = False) -> Int[Array, "B N"]:
    """Regenerate the valid, non-`fixed` tokens of `codes`; fixed tokens never change.

    Each sample's free positions F_b (valid and not fixed) start masked; at step s the
    round(gamma(s/(steps-1)) * |F_b|) least confident of them (at least one) are re-masked and
    re-predicted. Positions >= lengths[b] are `pad_id` in the result. `num_codes` (K) defaults
    to the callback's logits size; `mask_id` to K, `pad_id` to K+1.

    `choice_temperature` (static, >= 0): 0 ranks the tokens to re-mask by their confidence
    alone (MoMask); tau > 0 ranks them by log(confidence) + tau (1 - (s + 1) / steps) g, g
    standard Gumbel noise drawn per position (MaskGIT's randomized re-masking, annealed to 0
    at the last step; its paper's default tau is 4.5).

    `order` (static): which predicted tokens a step keeps. "confidence" (MoMask, MaskGIT): the
    most confident (as ranked above). "left_to_right": the earliest positions, so the
    sequence is committed in blocks from its start (the schedule's sizes), each block
    predicted in parallel given everything before it; `choice_temperature` is then unused.

    `identical_first_step` (static): the first step's input ids are the same in every row
    (`masked_decode` with equal lengths), so its unconditioned pass runs on one row (B + 1
    rows instead of 2B; ~5% of the base layer's cost at B = 32, same result).
    """
    _check_common(steps, temperature, topk_ratio)
    if (isinstance(choice_temperature, bool) or not isinstance(choice_temperature, (int, float))
            or not choice_temperature >= 0):
        raise ValueError(f"choice_temperature: expected a number >= 0, got "
                         f"{choice_temperature!r}")
    if order not in DECODE_ORDERS:
        raise ValueError(f"order: expected one of {', '.join(DECODE_ORDERS)}, got {order!r}")
    if codes.ndim != 2:
        raise ValueError(f"codes: expected [B, N] ids, got shape {codes.shape}")
    b, n = codes.shape
    if fixed.shape != (b, n) or fixed.dtype != jnp.bool_:
        raise ValueError(f"fixed: expected a bool [B, N] = {(b, n)} array, got "
                         f"{fixed.dtype} {fixed.shape}")
    if lengths.shape != (b,):
        raise ValueError(f"lengths: expected shape ({b},) [B], got {lengths.shape}")
    if num_codes is None:
        probe = jax.eval_shape(logits_fn, jax.ShapeDtypeStruct((b, n), jnp.int32),
                               jax.ShapeDtypeStruct((b,), jnp.bool_))
        num_codes = probe.shape[-1]
    mask_id = num_codes if mask_id is None else mask_id
    pad_id = num_codes + 1 if pad_id is None else pad_id

    valid = lengths_to_mask(lengths, n)
    free = valid & ~fixed
    codes = codes.astype(jnp.int32)
    ids = jnp.where(valid, jnp.where(free, mask_id, codes), pad_id)
    # +inf confidence: never re-masked (fixed, padded); 0: free and still to be predicted.
    scores = jnp.where(free, 0.0, jnp.inf)
    counts = decode_schedule(free.sum(axis=1).astype(jnp.int32), steps)  # [S, B]

    def body(step, carry, *, shared_uncond=False):
        ids, scores = carry
        is_mask = lowest_k_mask(scores, counts[step], free)
        ids = jnp.where(is_mask, mask_id, ids)
        logits = _guided(logits_fn, ids, cond_scale, shared_uncond=shared_uncond)
        logits = logits[..., :num_codes].astype(jnp.float32)
        pred = sample_logits(jax.random.fold_in(key, step), top_k_filter(logits, topk_ratio),
                             temperature=temperature, gumbel=gumbel).astype(jnp.int32)
        ids = jnp.where(is_mask, pred, ids)
        if order == "left_to_right":  # the earliest positions rank highest, kept first
            conf = jnp.broadcast_to(-jnp.arange(n, dtype=jnp.float32), pred.shape)
        else:
            probs = jax.nn.softmax(logits, axis=-1)
            conf = jnp.take_along_axis(probs, pred[..., None], axis=-1)[..., 0]
            if choice_temperature > 0:
                anneal = choice_temperature * (1.0 - (step + 1) / steps)
                noise = gumbel_noise(jax.random.fold_in(key, steps + step), conf.shape,
                                     conf.dtype)
                conf = jnp.log(jnp.maximum(conf, 1e-20)) + anneal * noise
        scores = jnp.where(is_mask, conf, jnp.inf)
        return ids, scores

    first = 0
    carry = (ids, scores)
    if identical_first_step and b > 1 and not _unguided(cond_scale):
        carry = body(0, carry, shared_uncond=True)
        first = 1
    ids, _ = jax.lax.fori_loop(first, steps, body, carry)
    return ids


def masked_decode(key: jax.Array, logits_fn: MaskLogitsFn, lengths: Int[Array, " B"], *,
                  seq_len: int, steps: int = 10, cond_scale: Scale = 4.0,
                  temperature: Scale = 1.0, topk_ratio: float = 0.9, gumbel: bool = False,
                  choice_temperature: float = 0.0, order: str = "confidence",
                  num_codes: int | None = None,
                  mask_id: int | None = None, pad_id: int | None = None,
                  equal_lengths: bool = False) -> Int[Array, "B N"]:
    """Generate base-layer codes [B, N=seq_len] from all-masked sequences of `lengths` tokens.

    See the module docstring for the callback and the schedule; padded positions are `pad_id`
    (default K+1) in the result. `equal_lengths` (static): every row has the same length, so
    the first step's unconditioned pass is computed once (see `masked_inpaint`); a concrete
    `lengths` that breaks the promise raises.
    """
    if lengths.ndim != 1:
        raise ValueError(f"lengths: expected a [B] int array, got shape {lengths.shape}")
    if equal_lengths:
        try:
            concrete = np.asarray(lengths)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            concrete = None  # traced: the caller's promise
        if concrete is not None and np.any(concrete != concrete[:1]):
            raise ValueError(f"lengths: equal_lengths=True but the lengths differ: {concrete}")
    b = lengths.shape[0]
    return masked_inpaint(key, logits_fn, jnp.zeros((b, seq_len), jnp.int32),
                          jnp.zeros((b, seq_len), bool), lengths, steps=steps,
                          cond_scale=cond_scale, temperature=temperature,
                          topk_ratio=topk_ratio, gumbel=gumbel,
                          choice_temperature=choice_temperature, order=order,
                          num_codes=num_codes,
                          mask_id=mask_id, pad_id=pad_id, identical_first_step=equal_lengths)


def residual_decode(key: jax.Array, logits_fn: ResidualLogitsFn, base_codes: Int[Array, "B N"],
                    lengths: Int[Array, " B"], *, num_quantizers: int, num_codes: int,
                    cond_scale: Scale = 5.0, temperature: Scale = 1.0,
                    topk_ratio: float = 0.9, pad_id: int | None = None) -> Int[Array, "B N Q"]:
    """Residual layers 1..Q-1, one guided pass each (top-k filter, Gumbel-max sampling).

    MoMask's `ResidualTransformer.generate`: layer q sees the codes of layers < q (layers >= q
    hold `pad_id`, default K, the residual transformer's pad). Only the first `num_codes`
    classes are sampled (the official code also samples its pad class; a pad code at a valid
    position would break the VQ decoder). Padded positions are `pad_id` in every layer.
    """
    if base_codes.ndim != 2:
        raise ValueError(f"base_codes: expected [B, N] ids, got shape {base_codes.shape}")
    b, n = base_codes.shape
    if lengths.shape != (b,):
        raise ValueError(f"lengths: expected shape ({b},) [B], got {lengths.shape}")
    if num_quantizers < 1:
        raise ValueError(f"num_quantizers: expected >= 1, got {num_quantizers}")
    if not 0.0 <= topk_ratio < 1.0:
        raise ValueError(f"topk_ratio: expected a float in [0, 1), got {topk_ratio!r}")
    pad_id = num_codes if pad_id is None else pad_id
    valid = lengths_to_mask(lengths, n)
    codes = jnp.full((b, n, num_quantizers), pad_id, jnp.int32)
    codes = codes.at[:, :, 0].set(jnp.where(valid, base_codes.astype(jnp.int32), pad_id))

    def body(q, codes):
        logits = _guided(lambda c, d: logits_fn(c, q, d), codes, cond_scale)
        logits = logits[..., :num_codes].astype(jnp.float32)
        pred = sample_logits(jax.random.fold_in(key, q), top_k_filter(logits, topk_ratio),
                             temperature=temperature, gumbel=True).astype(jnp.int32)
        layer = jnp.where(valid, pred, pad_id)
        return jax.lax.dynamic_update_slice_in_dim(codes, layer[..., None], q, axis=2)

    return jax.lax.fori_loop(1, num_quantizers, body, codes)
