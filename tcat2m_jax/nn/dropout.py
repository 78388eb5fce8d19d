"""`Dropout`: `flax.nnx.Dropout` with masks from `kernels.random.bernoulli`.

Same constructor, state (its forked `dropout` RngStream), `train()`/`eval()` behaviour and
scaling (kept values divided by 1 - rate) as `nnx.Dropout`, so modules and checkpoints are
unchanged; under the cpu kernels the masks come from a counter hash instead of threefry (11x
cheaper on CPU, see `kernels/random.py`), under the plain kernels from `jax.random.bernoulli`
as in `nnx.Dropout`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.kernels.random import bernoulli


class Dropout(nnx.Dropout):
    """Zero each element with probability `rate` in training; identity under `eval()`."""

    def __call__(self, inputs: jax.Array, *, deterministic: bool | None = None,
                 rngs: nnx.Rngs | nnx.RngStream | jax.Array | None = None) -> jax.Array:
        deterministic = self.deterministic if deterministic is None else deterministic
        if deterministic is None:
            raise ValueError("Dropout: no `deterministic` flag; call model.train() or "
                             "model.eval(), or pass deterministic=")
        if self.rate == 0.0 or deterministic:
            return inputs
        if self.rate == 1.0:
            return jnp.zeros_like(inputs)
        rngs = self.rngs if rngs is None else rngs
        if isinstance(rngs, nnx.Rngs):
            key = rngs[self.rng_collection]()
        elif isinstance(rngs, nnx.RngStream):
            key = rngs()
        elif isinstance(rngs, jax.Array):
            key = rngs
        else:
            raise ValueError("Dropout: training mode needs rngs (an nnx.Rngs, RngStream or "
                             f"key), got {type(rngs).__name__}")
        keep_prob = 1.0 - self.rate
        shape = list(inputs.shape)
        for dim in self.broadcast_dims:
            shape[dim] = 1
        keep = jnp.broadcast_to(bernoulli(key, keep_prob, tuple(shape)), inputs.shape)
        return jax.lax.select(keep, inputs / keep_prob, jnp.zeros_like(inputs))
