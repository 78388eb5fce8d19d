"""Kinematic constraint block (KCB): refine decoded motion from foot-contact features.

docs/design.md section 3 / 6.5. Per frame, `contact_features` computes 48 numbers from the four foot
joints (l_ankle, r_ankle, l_toe, r_toe; `Skeleton.kcb_feet`) of `recover_from_ric(motion)`:
12 binary contact labels, 12 soft contact scores, 12 positions, 12 velocities (each label and
score repeated x3, once per coordinate, as in the official `get_rcond`). The block projects them
to `code_dim` as the memory of a stack of transformer decoder layers whose target is the decoded
motion projected to `code_dim`; a final linear maps back to F.

Facts of the official `RVQVAE.get_rcond` (Giat995/TCA-T2M `models/vq/model.py`, read for facts;
golden README "RVQVAE"): contact label ankle `y <= floor + 0.012`, toe `y <= floor + 0.05`;
score `sigmoid((th - y) / th * 5) * sigmoid((v_th - |v_xz|) / v_th * 5)` with
`th = floor + 0.015` (ankle) / `floor + 0.08` (toe), `v_th = 0.3 / 30`; velocity
`v[t] = p[t+1] - p[t]`, 0 at the last frame; `floor = -1.2` on *normalised* features.

Two switches (VQConfig):
- `official_kcb_normalized`: FK of the normalised decoder output with `floor = -1.2` (official).
  Default (paper): de-normalise with the model's mean/std first and use thresholds above the
  data floor `y = 0` (HumanML3D puts the feet on the floor), see `physical_thresholds`.
- `official_kcb_batch_attention`: the official `nn.TransformerDecoder` is sequence-first but is
  fed (B, T, C), so attention runs over the batch axis (each frame attends to the same frame of
  the other clips). We reproduce it by transposing to [T, B, D] around the layers.

Ours (`vq.kcb_windowed`, on by default): a clip longer than `data.window_size` frames is
refined in overlapping windows of that length (`window_starts`: half a window apart), each with
its own contact features, and the windows' outputs blended with triangular weights. The block
trains on such windows: their forward kinematics start at the window's first frame, so the foot
positions it reads stay within a window's travel, and its attention spans one window. On a whole
clip both are inputs it never saw (a run's feet end metres away; measured on the quality config's
tokenizer, docs/quality.md "The tokenizer on whole clips"). A clip no longer than the window is
refined whole, so training is unchanged.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.motion import get_skeleton, recover_from_ric
from tcat2m_jax.nn.attention import TransformerDecoderLayer, project_memory
from tcat2m_jax.nn.linear import Linear

CONTACT_FEATURES = 48


class ContactThresholds(NamedTuple):
    """Absolute foot-height thresholds (y) and the per-frame horizontal speed threshold."""

    ankle_label: float
    toe_label: float
    ankle_score: float
    toe_score: float
    speed: float


# Official get_rcond, on normalised features: floor -1.2, speed 0.3 / 30 per frame.
OFFICIAL_THRESHOLDS = ContactThresholds(
    ankle_label=-1.2 + 0.012, toe_label=-1.2 + 0.05, ankle_score=-1.2 + 0.015,
    toe_score=-1.2 + 0.08, speed=0.3 / 30)
# Length unit of the processed joints relative to metres (KIT-ML joints are in millimetres).
LENGTH_SCALE = {"humanml3d": 1.0, "kit": 1000.0}


def physical_thresholds(dataset: str = "humanml3d", fps: float = 20.0) -> ContactThresholds:
    """Thresholds in the de-normalised data, whose floor is y = 0.

    Decision (measured on the 7 real HumanML3D clips in ../shared/data: the lowest ankle
    height of a clip is 0.027-0.069 m and the median 0.04-0.13 m; toes reach 0.000-0.018 m):
    the official ankle offsets (0.012 / 0.015) would never fire on physical heights, so ankles
    use 0.08 m (label) / 0.10 m (score); toes keep the official 0.05 / 0.08 m; speed 0.3 m/s as
    in the official code, converted per frame with the dataset's fps.
    """
    s = LENGTH_SCALE.get(dataset, 1.0)
    return ContactThresholds(ankle_label=0.08 * s, toe_label=0.05 * s, ankle_score=0.10 * s,
                             toe_score=0.08 * s, speed=0.3 * s / fps)


def contact_features(motion: jax.Array, joints_num: int, *,
                     thresholds: ContactThresholds = OFFICIAL_THRESHOLDS) -> jax.Array:
    """[B, T, F] motion features -> [B, T, 48] contact features (official `get_rcond` order).

    Labels `y <= label threshold`; scores `sigmoid((th - y) / th * 5) *
    sigmoid((v_th - |v_xz|) / v_th * 5)` (the official form, including its sign flip when
    th < 0 as on normalised features); positions and velocities `v[t] = p[t+1] - p[t]`.
    """
    if motion.ndim != 3:
        raise ValueError(f"motion: expected [B, T, F], got shape {tuple(motion.shape)}")
    skeleton = get_skeleton("humanml3d" if joints_num == 22 else "kit")
    joints = recover_from_ric(motion, joints_num)  # [B, T, J, 3]
    feet = joints[:, :, jnp.asarray(skeleton.kcb_feet)]  # [B, T, 4, 3]
    b, t = feet.shape[:2]
    vel = jnp.concatenate([feet[:, 1:] - feet[:, :-1], jnp.zeros_like(feet[:, :1])], axis=1)
    y = feet[..., 1]  # [B, T, 4]
    th_l = thresholds
    label_th = jnp.asarray([th_l.ankle_label, th_l.ankle_label, th_l.toe_label, th_l.toe_label],
                           motion.dtype)[None, None]
    th = jnp.asarray([th_l.ankle_score, th_l.ankle_score, th_l.toe_score, th_l.toe_score],
                     motion.dtype)[None, None]
    labels = (y <= label_th).astype(motion.dtype)
    v_th = th_l.speed
    speed_sq = vel[..., 0] ** 2 + vel[..., 2] ** 2
    moving = speed_sq > 0  # sqrt only where positive: d sqrt at 0 is NaN in forward mode
    speed = jnp.where(moving, jnp.sqrt(jnp.where(moving, speed_sq, 1.0)), 0.0)
    scores = jax.nn.sigmoid((th - y) / th * 5) * jax.nn.sigmoid((v_th - speed) / v_th * 5)

    def per_coord(a):  # [B, T, 4] -> [B, T, 12], each joint repeated x3
        return jnp.repeat(a, 3, axis=-1)

    return jnp.concatenate([per_coord(labels), per_coord(scores), feet.reshape(b, t, 12),
                            vel.reshape(b, t, 12)], axis=-1)


def torch_linear(in_dim: int, out_dim: int, *, rngs: nnx.Rngs) -> Linear:
    """`Linear` with torch's default init (uniform +-1/sqrt(fan_in))."""
    bound = 1.0 / math.sqrt(in_dim)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return Linear(in_dim, out_dim, kernel_init=init, bias_init=init, rngs=rngs)


def window_starts(frames: int, window: int) -> tuple[int, ...]:
    """First frames of the overlapping windows that cover `frames` (> `window`) frames: every
    `window // 2` frames, the last window ending at the clip's end."""
    if not 1 <= window < frames:
        raise ValueError(f"window: expected in [1, {frames}) frames, got {window}")
    hop = max(window // 2, 1)
    starts = list(range(0, frames - window + 1, hop))
    if starts[-1] != frames - window:
        starts.append(frames - window)
    return tuple(starts)


def blend_weights(window: int) -> np.ndarray:
    """`[window]` triangular weights (1 at both ends, largest in the middle): each frame's
    output comes mostly from the windows it is central in."""
    i = np.arange(window)
    return np.minimum(i + 1, window - i).astype(np.float32)


class KinematicConstraintBlock(nnx.Module):
    """Refines decoded motion [B, T, F] -> [B, T, F] from its foot-contact features."""

    def __init__(self, feature_dim: int, joints_num: int, code_dim: int, *, num_layers: int = 6,
                 num_heads: int = 8, ff_dim: int = 2048, dropout: float = 0.1,
                 official_normalized: bool = False, official_batch_attention: bool = False,
                 window: int | None = None, dataset: str = "humanml3d",
                 fps: float = 20.0, rngs: nnx.Rngs):
        if feature_dim != 12 * joints_num - 1:
            raise ValueError(f"feature_dim: expected 12*joints_num-1 = {12 * joints_num - 1}, "
                             f"got {feature_dim}")
        self.feature_dim = feature_dim
        self.joints_num = joints_num
        self.official_normalized = official_normalized
        self.official_batch_attention = official_batch_attention
        # Longer clips are refined in overlapping windows of this many frames; None: whole.
        self.window = None if official_batch_attention else window
        self.thresholds = (OFFICIAL_THRESHOLDS if official_normalized
                           else physical_thresholds(dataset, fps))
        self.input_projection = torch_linear(feature_dim, code_dim, rngs=rngs)
        self.cond_projection = torch_linear(CONTACT_FEATURES, code_dim, rngs=rngs)
        self.layers = nnx.List([
            TransformerDecoderLayer(code_dim, num_heads, ff_dim=ff_dim, dropout=dropout,
                                    activation="relu", rngs=rngs)
            for _ in range(num_layers)])
        self.final_layer = torch_linear(code_dim, feature_dim, rngs=rngs)

    def conditions(self, motion: jax.Array, mean: jax.Array | None = None,
                   std: jax.Array | None = None) -> jax.Array:
        """[B, T, F] normalised decoded motion -> [B, T, 48] contact features."""
        if not self.official_normalized and mean is not None:
            motion = motion * std[None, None] + mean[None, None]
        return contact_features(motion, self.joints_num, thresholds=self.thresholds)

    def __call__(self, motion: jax.Array, *, mean: jax.Array | None = None,
                 std: jax.Array | None = None) -> jax.Array:
        """motion [B, T, F] (normalised), mean/std [F] -> refined motion [B, T, F]."""
        if motion.ndim != 3 or motion.shape[-1] != self.feature_dim:
            raise ValueError(f"motion: expected [B, T, {self.feature_dim}], "
                             f"got shape {tuple(motion.shape)}")
        b, t, f = motion.shape
        if self.window is None or t <= self.window:
            return self.refine_whole(motion, mean, std)
        w = self.window
        starts = window_starts(t, w)
        windows = jnp.concatenate([motion[:, s:s + w] for s in starts], axis=0)  # [n B, W, F]
        refined = self.refine_whole(windows, mean, std).reshape(len(starts), b, w, f)
        weight = blend_weights(w)
        total = jnp.zeros_like(motion)
        norm = np.zeros(t, np.float32)
        for k, s in enumerate(starts):
            total = total.at[:, s:s + w].add(refined[k] * weight[None, :, None])
            norm[s:s + w] += weight
        return total / jnp.asarray(norm)[None, :, None]

    def refine_whole(self, motion: jax.Array, mean: jax.Array | None,
                     std: jax.Array | None) -> jax.Array:
        """The block on `motion [B, T, F]` whole, however long (`__call__` windows a clip
        longer than `window`)."""
        # Gradients flow through the contact features (the official code has no no_grad).
        contacts = self.conditions(motion, mean, std)  # [B, T, 48]
        h = self.input_projection(motion)
        if self.official_batch_attention:  # attend over the batch axis: [T, B, D]
            h, contacts = h.transpose(1, 0, 2), contacts.transpose(1, 0, 2)
        memory = project_memory(self.cond_projection, contacts)  # cond_projection(contacts)
        for layer in self.layers:
            h = layer(h, memory)
        if self.official_batch_attention:
            h = h.transpose(1, 0, 2)
        return self.final_layer(h)
