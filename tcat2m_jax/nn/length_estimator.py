"""Motion-length estimator: text feature -> logits over lengths in units of 4 frames.

    LengthEstimator(text_dim=512, num_classes=50, *, hidden=512, dropout=0.2, rngs)
      (text_emb [B, E]) -> logits [B, num_classes]
    lengths_from_logits(key, logits [B, C], *, unit_length=4, temperature=1.0)
      -> frames [B] (sampled class * unit_length; class 0 counts as 1 token: a zero-length
         motion cannot be decoded)

Architecture of the official `models/vq/model.py::LengthEstimator` (MoMask): Linear(E, 512),
LayerNorm, LeakyReLU(0.2), Dropout(0.2), Linear(512, 256), LayerNorm, LeakyReLU, Dropout,
Linear(256, 128), LayerNorm, LeakyReLU, Linear(128, C); init N(0, 0.02), zero bias.
The text feature size is a constructor argument (512 CLIP, 384 MiniLM).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.nn.dropout import Dropout
from tcat2m_jax.nn.linear import Linear

_normal = nnx.initializers.normal(0.02)


class LengthEstimator(nnx.Module):
    def __init__(self, text_dim: int = 512, num_classes: int = 50, *, hidden: int = 512,
                 dropout: float = 0.2, rngs: nnx.Rngs):
        if text_dim < 1 or num_classes < 1 or hidden < 4:
            raise ValueError(f"text_dim, num_classes, hidden: expected >= 1, >= 1, >= 4, got "
                             f"{text_dim}, {num_classes}, {hidden}")
        self.text_dim = text_dim
        sizes = (text_dim, hidden, hidden // 2, hidden // 4)
        self.linears = nnx.List([Linear(a, b, kernel_init=_normal, rngs=rngs)
                                 for a, b in zip(sizes[:-1], sizes[1:], strict=True)])
        self.norms = nnx.List([nnx.LayerNorm(b, epsilon=1e-5, use_fast_variance=False, rngs=rngs)
                               for b in sizes[1:]])
        self.dropout = Dropout(dropout, rngs=rngs)
        self.head = Linear(sizes[-1], num_classes, kernel_init=_normal, rngs=rngs)

    def __call__(self, text_emb: jax.Array) -> jax.Array:
        """text_emb [B, E] -> logits [B, num_classes]."""
        if text_emb.ndim != 2 or text_emb.shape[-1] != self.text_dim:
            raise ValueError(f"text_emb: expected [B, E={self.text_dim}], got shape "
                             f"{text_emb.shape}")
        x = text_emb
        for i, (lin, norm) in enumerate(zip(self.linears, self.norms, strict=True)):
            if i > 0:
                x = self.dropout(x)
            x = jax.nn.leaky_relu(norm(lin(x)), negative_slope=0.2)
        return self.head(x)


def lengths_from_logits(key: jax.Array, logits: jax.Array, *, unit_length: int = 4,
                        temperature: float = 1.0) -> jax.Array:
    """Sample a length class per row and return frames = max(class, 1) * unit_length [B]."""
    cls = jax.random.categorical(key, logits / jnp.maximum(temperature, 1e-10), axis=-1)
    return jnp.maximum(cls, 1) * unit_length
