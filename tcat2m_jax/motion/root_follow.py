"""Move the root with the planted feet: the ground-plane shift that holds them still (numpy).

    root_follow_shift(feet [T, 2, K, 3], planted [T, 2, K], *, blend=4, still=0.005,
                      up_axis=1) -> [T, 3]

`feet` are the positions of each foot's contact joints (K of them, e.g. heel and toe), `planted`
says where each one is on the ground (contact channel and plausibility, `foot_cleanup.py`). Per
frame step t -> t+1:

1. a joint planted in both frames drifts by its horizontal step; a foot's drift is the mean over
   its joints planted in both frames (a foot with none is free in that step);
2. the root's velocity correction is minus the planted feet's drifts averaged with the weights
   `1 / (|drift| + still)^2`: with both feet planted mostly the stiller one's, the one standing
   (where they drift alike, as a figure gliding does, their mean); no foot planted, none;
3. the correction is eased: averaged over the `2 blend + 1` steps around each step (triangular
   weights), so the root slows into a contact instead of stopping dead;
4. the shift is the correction summed over the steps so far: 0 at frame 0, 0 on the up axis.

Adding the shift to every joint moves the whole body with the planted feet: where a figure glides
over the floor on planted feet its travel is removed, where it steps the root's drift between the
steps is. Only the horizontal translation changes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["root_follow_shift"]


def _ease(velocity: np.ndarray, blend: int) -> np.ndarray:
    """`velocity [S, 3]` averaged over `2 blend + 1` steps with triangular weights (the first
    and last step's value extended beyond the ends)."""
    if blend == 0:
        return velocity
    kernel = (blend + 1.0 - np.abs(np.arange(-blend, blend + 1))) / (blend + 1.0) ** 2
    padded = np.pad(velocity, ((blend, blend), (0, 0)), mode="edge")
    return np.stack([np.convolve(padded[:, a], kernel, mode="valid") for a in range(3)], axis=1)


def root_follow_shift(feet, planted, *, blend: int = 4, still: float = 0.005,
                      up_axis: int = 1) -> np.ndarray:
    """Horizontal shift `[T, 3]` of the root that keeps the planted feet still (see module).

    `feet [T, 2, K, 3]` contact joint positions of the two feet, `planted [T, 2, K]` bool,
    `blend` steps of easing, `still` the drift per step (the joints' units) under which a foot
    counts as standing."""
    feet = np.asarray(feet, dtype=np.float64)
    planted = np.asarray(planted)
    if feet.ndim != 4 or feet.shape[1] != 2 or feet.shape[-1] != 3 or len(feet) < 2:
        raise ValueError(f"feet: expected shape [T >= 2, 2, K, 3], got {tuple(feet.shape)}")
    if planted.shape != feet.shape[:3] or planted.dtype != bool:
        raise ValueError(f"planted: expected a bool array of shape {tuple(feet.shape[:3])}, got "
                         f"{planted.dtype} {tuple(planted.shape)}")
    if blend < 0 or not still > 0 or up_axis not in (0, 1, 2):
        raise ValueError(f"blend >= 0, still > 0 and up_axis in (0, 1, 2) expected, got {blend}, "
                         f"{still}, {up_axis}")
    step = np.diff(feet, axis=0)                                    # [S, 2, K, 3]
    step[..., up_axis] = 0.0
    held = planted[1:] & planted[:-1]                               # [S, 2, K]
    count = held.sum(axis=-1)                                       # [S, 2]
    drift = (step * held[..., None]).sum(axis=2) / np.maximum(count, 1)[..., None]  # [S, 2, 3]
    trust = (count > 0) / (np.linalg.norm(drift, axis=-1) + still) ** 2  # [S, 2]
    velocity = -(trust[..., None] * drift).sum(axis=1) / np.maximum(trust.sum(axis=1),
                                                                    1e-30)[:, None]
    velocity = _ease(velocity, blend)                               # [S, 3]
    return np.concatenate([np.zeros((1, 3)), np.cumsum(velocity, axis=0)], axis=0)
