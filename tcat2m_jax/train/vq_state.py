"""The tokenizer's training state and optimizer (docs/design.md section 3).

`VQTrainState` is a plain pytree (a NamedTuple), so it is jitted, donated, sharded and
checkpointed as a whole:

- `params`: the `nnx.Param` state of the `RVQVAE` (the only trained leaves),
- `model_state`: the model's other variables (e.g. the dataset mean/std it de-normalises with),
- `opt_state`: AdamW state (b1 0.9, b2 0.99) behind per-element gradient value clipping,
- `codebooks`: the EMA `CodebookState` of the residual quantizer (not a parameter: it is
  updated by `ops.quantize.ema_update` inside the step, never by the optimizer),
- `step`: int32 scalar, the number of updates applied,
- `key`: the run's base PRNG key as raw `uint32` data (checkpoint-friendly); the key of step s
  is `fold_in(key, s)`.

The model's static structure (`nnx.GraphDef`) and its dropout RNG streams are kept outside the
state (`nn.model_state.ModelDef`): the step reseeds every dropout stream from `fold_in(key, step)`,
so dropout masks, like everything else, are a function of (seed, step) and need not be
checkpointed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from tcat2m_jax.config import Config, VQTrainConfig
from tcat2m_jax.nn.model_state import ModelDef, split_model
from tcat2m_jax.ops.quantize import CodebookState, ema_init
from tcat2m_jax.train.schedules import learning_rate_schedule


class VQTrainState(NamedTuple):
    params: nnx.State
    model_state: nnx.State
    opt_state: optax.OptState
    codebooks: CodebookState
    step: jax.Array  # int32 []
    key: jax.Array  # uint32 raw key data


def make_optimizer(train: VQTrainConfig) -> optax.GradientTransformation:
    """Gradient value clipping (`clip_grad_value_` in the official code), then AdamW."""
    return optax.chain(
        optax.clip(train.grad_clip_value),
        optax.adamw(learning_rate_schedule(train), b1=train.adam_b1, b2=train.adam_b2,
                    weight_decay=train.weight_decay),
    )


def init_state(model: nnx.Module, config: Config) -> tuple[ModelDef, VQTrainState]:
    """A fresh state for `model` (uninitialised codebooks: the first step fills them)."""
    model_def, params, model_state = split_model(model)
    vq = config.vq
    key = jax.random.key_data(jax.random.key(config.vq_train.seed))
    state = VQTrainState(
        params=params,
        model_state=model_state,
        opt_state=make_optimizer(config.vq_train).init(params),
        codebooks=ema_init(vq.num_quantizers, vq.num_codes, vq.code_dim),
        step=jnp.zeros((), jnp.int32),
        key=key,
    )
    return model_def, state
