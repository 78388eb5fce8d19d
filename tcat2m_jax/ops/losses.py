"""Reconstruction losses of the TCaS-VQ-VAE (pure; docs/design.md section 3).

    L_rec = smooth_l1(m, KCB(m_hat)) + ric_weight * smooth_l1 on the ric slice [4 : 4+3(J-1)]
          + root_weight * root_drift(m, KCB(m_hat))                         (ours; 0 = official)

`root_drift` is the smooth-L1 between the running sums over time of the root's velocity channels
`[0:3]` (rotation velocity, linear velocity x/z): the recovered trajectory integrates them, so a
small per-frame error in them turns into heading and position drift that grows with the clip
(docs/quality.md, "The tokenizer on whole clips"). Not in the official code.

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


ROOT_VELOCITY = slice(0, 3)  # root rotation velocity, root linear velocity x/z


def root_drift(pred: Float[ArrayLike, "B T F"], target: Float[ArrayLike, "B T F"], *,
               beta: float = 1.0, mask: Bool[ArrayLike, "B T"] | None = None
               ) -> Float[Array, ""]:
    """Smooth-L1 between `cumsum_t` of the root velocity channels `[0:3]` of `pred` and
    `target` (normalised features), the mean over valid frames and the 3 channels. `mask [B, T]`
    (True = valid frame): frames past it add nothing to the running sums."""
    pred, target = jnp.asarray(pred), jnp.asarray(target)
    d = pred[..., ROOT_VELOCITY] - target[..., ROOT_VELOCITY]              # [B, T, 3]
    if mask is not None:
        mask = jnp.asarray(mask)
        if mask.shape != d.shape[:2]:
            raise ValueError(f"mask: expected [B, T] = {tuple(d.shape[:2])}, "
                             f"got {tuple(mask.shape)}")
        d = d * mask.astype(d.dtype)[..., None]
    drift = jnp.cumsum(d, axis=1)
    return _masked_mean(smooth_l1(drift, jnp.zeros_like(drift), beta=beta), mask)


def reconstruction_loss(pred: Float[Array, "B T F"], target: Float[Array, "B T F"], *,
                        joints_num: int, ric_weight: float = 0.5, root_weight: float = 0.0,
                        beta: float = 1.0, mask: Bool[Array, "B T"] | None = None
                        ) -> dict[str, Float[Array, ""]]:
    """Smooth-L1 reconstruction terms, each the mean over valid frames and features.

    Returns `{"recon", "ric", "root", "total"}` with `total = recon + ric_weight * ric +
    root_weight * root` (`root`: `root_drift`). `mask [B, T]` (True = valid frame) excludes
    padding; without it every frame counts (official).
    """
    if pred.ndim != 3 or pred.shape[-1] != 12 * joints_num - 1:
        raise ValueError(f"pred: expected [B, T, {12 * joints_num - 1}] for joints_num="
                         f"{joints_num}, got shape {tuple(pred.shape)}")
    per = smooth_l1(pred, target, beta=beta)
    recon = _masked_mean(per, mask)
    ric = _masked_mean(per[..., ric_slice(joints_num)], mask)
    root = root_drift(pred, target, beta=beta, mask=mask)
    return {"recon": recon, "ric": ric, "root": root,
            "total": recon + ric_weight * ric + root_weight * root}
