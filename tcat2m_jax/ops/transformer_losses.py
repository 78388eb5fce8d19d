"""Training losses of the masked and residual transformers (docs/design.md section 5). Pure jnp.

    masked_cross_entropy(logits [B, N, K], labels [B, N], weights [B, N] bool, *,
                         label_smoothing=0.0) -> (loss, accuracy)
    condition_drop(key, batch, prob) -> [B] bool     (True = drop the text condition)
    residual_layer(key, batch, num_quantizers) -> q [B] uniform in 1..Q-1

Masked transformer: `weights` = the masked positions of `ops.masking.training_mask`, labels =
its labels (MoMask's `cal_performance(logits, labels, ignore_index=mask_id)`). Residual
transformer: labels = the codes of layer q, weights = the valid (non-padded) positions
(MoMask's `ignore_index=pad_id`). Both average over the selected positions of the whole batch
(as torch's `cross_entropy(..., ignore_index)` mean), and give 0 when none is selected.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

__all__ = ["masked_cross_entropy", "condition_drop", "residual_layer"]


def masked_cross_entropy(logits: Float[ArrayLike, "B N K"], labels: Int[Array, "B N"],
                         weights: Bool[Array, "B N"], *, label_smoothing: float = 0.0
                         ) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Mean cross-entropy and top-1 accuracy over the positions where `weights` holds.

    Labels at unselected positions may be anything (e.g. an ignore id >= K). Label smoothing
    (torch's definition): target (1 - s) one_hot + s / K.
    """
    if logits.ndim != 3 or labels.shape != logits.shape[:2] or weights.shape != labels.shape:
        raise ValueError(f"logits [B, N, K], labels [B, N], weights [B, N]: got shapes "
                         f"{logits.shape}, {labels.shape}, {weights.shape}")
    if not 0.0 <= label_smoothing < 1.0:
        raise ValueError(f"label_smoothing: expected a float in [0, 1), got {label_smoothing!r}")
    k = logits.shape[-1]
    logp = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    safe = jnp.where(weights, labels, 0)
    nll = -jnp.take_along_axis(logp, safe[..., None], axis=-1)[..., 0]
    if label_smoothing:
        nll = (1.0 - label_smoothing) * nll - label_smoothing * logp.sum(-1) / k
    w = weights.astype(jnp.float32)
    count = jnp.maximum(w.sum(), 1.0)
    loss = jnp.sum(nll * w) / count
    correct = (jnp.argmax(logits, axis=-1) == safe).astype(jnp.float32)
    return loss, jnp.sum(correct * w) / count


def condition_drop(key: jax.Array, batch: int, prob: float) -> Bool[Array, " B"]:
    """Bernoulli(prob) per sample: True = train this sample unconditioned (CFG dropout 0.1)."""
    if not 0.0 <= prob < 1.0:
        raise ValueError(f"prob: expected a float in [0, 1), got {prob!r}")
    return jax.random.bernoulli(key, prob, (batch,))


def residual_layer(key: jax.Array, batch: int, num_quantizers: int) -> Int[Array, " B"]:
    """The residual layer trained per sample, uniform in 1..Q-1. (MoMask's `q_schedule` is
    skewed to the low layers instead: q = round((1 - cos(pi u / 2)) (Q - 2)) + 1, u ~ U(0, 1),
    about .32 / .25 / .19 / .17 / .08 for Q = 6; `models/mask_transformer/tools.py` of
    EricGuo5513/momask-codes.)"""
    if num_quantizers < 2:
        raise ValueError(f"num_quantizers: expected >= 2, got {num_quantizers}")
    return jax.random.randint(key, (batch,), 1, num_quantizers)
