"""Per-step TCC loss terms from cycle-back logits (docs/design.md section 4).

Given the logits of a cycle's last hop (its soft neighbour compared with the start sequence's
steps) and the start steps, these functions return one loss value per start step. Reduction
(a mean over valid steps and cycles) is the caller's: `tcat2m_jax.ops.tcc`.

Semantics follow the official TCA-T2M PyTorch code (`models/vq/tcc/losses.py`, as described in
`tests/fixtures/golden/README.md`, section "TCC"), itself a port of google-research TCC:
label smoothing as `F.cross_entropy(label_smoothing=...)` (target = onehot * (1 - s) + s / N),
variance terms written on `log(var + 1e-8)` (1e-8: `variance_eps`'s default), Huber as
`F.huber_loss(delta)`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from tcat2m_jax.config.tcc import LossType

# Added to the variance before its log / reciprocal, as in the official code (the default of
# `variance_eps`).
VAR_EPS = 1e-8


def huber(x: Float[Array, "*s"], delta: float) -> Float[Array, "*s"]:
    """Huber of a residual, as `torch.nn.functional.huber_loss` (0.5 x^2 inside |x| < delta)."""
    ax = jnp.abs(x)
    return jnp.where(ax < delta, 0.5 * x * x, delta * (ax - 0.5 * delta))


def step_terms(
    logits: Float[ArrayLike, "R N"],
    starts: Int[Array, " R"],
    mask: Bool[Array, " N"] | None,
    *,
    loss_type: LossType,
    label_smoothing: float,
    variance_lambda: float,
    huber_delta: float,
    normalize_indices: bool,
    variance_eps: float = VAR_EPS,
    label_dtype: DTypeLike | None = None,
) -> Float[Array, " R"]:
    """Loss of each start step `starts[r]` from its cycle-back logits over the start sequence.

    `logits[r, k]` scores step k of the start sequence as the end of the cycle begun at step
    `starts[r]`; `mask` [N] marks the start sequence's valid steps (masked steps get probability
    0 and are never the label; None: all valid, nothing masked). Regression indices are
    divided by the number of valid steps when `normalize_indices` (the official
    `steps / seq_lens`). Targets and indices are formed in
    `label_dtype` (default: the logits' dtype) and then promoted: the official code forms them
    in float32 even for float64 inputs, so `label_dtype=jnp.float32` reproduces its float64
    numbers (golden README, "float64 behaviour"). The "_var" losses divide by the soft
    neighbour's variance plus `variance_eps` (the official 1e-8: a neighbour peaked on the
    wrong step costs up to 1e8 x its squared residual).
    """
    n = logits.shape[-1]
    dtype = logits.dtype if label_dtype is None else label_dtype
    if mask is not None:
        logits = jnp.where(mask[None, :], logits, -jnp.inf)
    if loss_type == "classification":
        n_valid = n if mask is None else jnp.sum(mask).astype(dtype)
        onehot = jax.nn.one_hot(starts, n, dtype=dtype)
        target = (jnp.asarray(1.0 - label_smoothing, dtype) * onehot
                  + jnp.asarray(label_smoothing, dtype) / n_valid).astype(logits.dtype)
        logp = jax.nn.log_softmax(logits, axis=-1)
        if mask is not None:
            logp = jnp.where(mask[None, :], logp, 0.0)
        return -jnp.sum(target * logp, axis=-1)
    beta = jax.nn.softmax(logits, axis=-1)
    steps = jnp.arange(n, dtype=logits.dtype)
    if normalize_indices:
        steps = steps / (n if mask is None else jnp.sum(mask).astype(logits.dtype))
    # Rounded through label_dtype (from the wider dtype: XLA's f32 division is not always
    # correctly rounded, f64 -> f32 rounding of an f64 quotient is).
    steps = steps.astype(dtype).astype(logits.dtype)
    true = steps[starts]
    pred = jnp.sum(beta * steps[None, :], axis=-1)
    resid = true - pred
    if loss_type == "regression_mse":
        return resid * resid
    if loss_type == "regression_huber":
        return huber(resid, huber_delta)
    var = jnp.sum(beta * jnp.square(steps[None, :] - pred[:, None]), axis=-1)
    log_var = jnp.log(var + variance_eps)
    base = resid * resid if loss_type == "regression_mse_var" else huber(resid, huber_delta)
    return jnp.exp(-log_var) * base + variance_lambda * log_var
