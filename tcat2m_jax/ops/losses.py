"""Reconstruction losses of the TCaS-VQ-VAE (pure; docs/design.md section 3).

    L_rec = smooth_l1(m, KCB(m_hat)) + ric_weight * smooth_l1 on the ric slice [4 : 4+3(J-1)]

The official code (MoMask `ReConsLoss`, used by Giat995/TCA-T2M; read for facts) uses
`torch.nn.SmoothL1Loss()` (beta 1, mean over all elements) on the whole feature vector and
on the root-relative joint positions `[..., 4 : 4 + 3 (J - 1)]` ("loss_vel" weight 0.5).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float


def smooth_l1(pred: Float[ArrayLike, "*shape"], target: Float[ArrayLike, "*shape"], *,
              beta: float = 1.0) -> Float[Array, "*shape"]:
    """Elementwise (unreduced) smooth-L1 / Huber-like loss of `torch.nn.SmoothL1Loss(beta)`:
    `0.5 d^2 / beta` for |d| < beta, else `|d| - 0.5 beta`."""
    if pred.shape != target.shape:
        raise ValueError(f"pred/target: expected equal shapes, got {tuple(pred.shape)} and "
                         f"{tuple(target.shape)}")
    if not beta > 0:
        raise ValueError(f"beta: expected > 0, got {beta!r}")
    d = jnp.abs(pred - target)
    return jnp.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta)


def ric_slice(joints_num: int) -> slice:
    """Feature slice of the root-relative joint positions: [4 : 4 + 3 (J - 1)]."""
    return slice(4, 4 + 3 * (joints_num - 1))


def _masked_mean(values: Float[Array, "B T C"], mask: Bool[Array, "B T"] | None
                 ) -> Float[Array, ""]:
    if mask is None:
        return jnp.mean(values)
    if mask.shape != values.shape[:2]:
        raise ValueError(f"mask: expected [B, T] = {tuple(values.shape[:2])}, "
                         f"got {tuple(mask.shape)}")
    w = mask.astype(values.dtype)[..., None]
    denom = jnp.maximum(jnp.sum(w) * values.shape[-1], 1.0)
    return jnp.sum(values * w) / denom


def reconstruction_loss(pred: Float[Array, "B T F"], target: Float[Array, "B T F"], *,
                        joints_num: int, ric_weight: float = 0.5, beta: float = 1.0,
                        mask: Bool[Array, "B T"] | None = None) -> dict[str, Float[Array, ""]]:
    """Smooth-L1 reconstruction terms, each the mean over valid frames and features.

    Returns `{"recon", "ric", "total"}` with `total = recon + ric_weight * ric`. `mask [B, T]`
    (True = valid frame) excludes padding; without it every frame counts (official).
    """
    if pred.ndim != 3 or pred.shape[-1] != 12 * joints_num - 1:
        raise ValueError(f"pred: expected [B, T, {12 * joints_num - 1}] for joints_num="
                         f"{joints_num}, got shape {tuple(pred.shape)}")
    per = smooth_l1(pred, target, beta=beta)
    recon = _masked_mean(per, mask)
    ric = _masked_mean(per[..., ric_slice(joints_num)], mask)
    return {"recon": recon, "ric": ric, "total": recon + ric_weight * ric}
