"""The training state of every stage: one pytree, jitted, donated, sharded and checkpointed whole.

    TrainState(params, model_state, opt_state, step, key, extras)
    init_state(model, train_config, *, extras=()) -> (model_def, state)

- `params`: the module's `nnx.Param` state (the only leaves the optimizer updates),
- `model_state`: its other variables (e.g. the dataset mean/std the tokenizer de-normalises with),
- `opt_state`: the state of `train.optimizer.make_optimizer(train_config)`,
- `step`: int32 scalar, the number of updates applied,
- `key`: the run's base PRNG key as raw `uint32` data (checkpoint-friendly); the key of step s is
  `fold_in(key, s)`,
- `extras`: what a stage updates itself, outside the optimizer (the tokenizer:
  `{"codebooks": CodebookState}`, the EMA codebooks of the residual quantizer); `()` when none.

The module's static structure and RNG-stream template (`nn.model_state.ModelDef`) stay outside
the state: every step reseeds the dropout streams from its key, so they need no checkpoint.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from tcat2m_jax.nn.model_state import ModelDef, split_model
from tcat2m_jax.train.optimizer import make_optimizer


class TrainState(NamedTuple):
    params: nnx.State
    model_state: nnx.State
    opt_state: optax.OptState
    step: jax.Array  # int32 []
    key: jax.Array  # uint32 raw key data
    extras: Any = ()


def init_state(model: nnx.Module, train_config: Any, *, extras: Any = ()
               ) -> tuple[ModelDef, TrainState]:
    """A fresh state for `model`: the optimizer of `train_config` (any stage's training section:
    `VQTrainConfig`, `TransformerTrainConfig`, `EvaluatorConfig`), the key of its `seed`."""
    model_def, params, model_state = split_model(model)
    state = TrainState(
        params=params,
        model_state=model_state,
        opt_state=make_optimizer(train_config).init(params),
        step=jnp.zeros((), jnp.int32),
        key=jax.random.key_data(jax.random.key(train_config.seed)),
        extras=extras,
    )
    return model_def, state
