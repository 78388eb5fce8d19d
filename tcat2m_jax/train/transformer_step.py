"""Training steps of the masked transformer, the residual transformer and the length estimator.

All three share one state layout and one step builder; only the loss differs:

- `mask_loss`: MaskGIT/BERT masking of the base-layer codes (`ops.masking.training_mask`:
  cosine schedule, at least one masked token, 10% random / 88% mask id / rest kept), condition
  dropped with probability `cond_drop_prob` (classifier-free guidance), cross-entropy and accuracy
  on the masked positions only (MoMask's `cal_performance(..., ignore_index=mask_id)`).
- `res_loss`: a residual layer q ~ U{1..Q-1} per sample, the transformer sees the codes of the
  layers below q and predicts layer q; cross-entropy on the valid positions (MoMask's
  `ResidualTransformer.forward`, ignore index = pad).
- `length_loss`: cross-entropy of the length class frames // 4 from the text feature.

Batches (`token_cache.TokenSet.batch`): `codes [B, N, Q]` (-1 past the length), `lengths [B]`
tokens, `cond [B, E]`, `frames [B]`. The step's keys are `fold_in(key, step)`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from tcat2m_jax.config import TransformerTrainConfig
from tcat2m_jax.nn.model_state import ModelDef, merge_model, split_model
from tcat2m_jax.nn.models import STAGES
from tcat2m_jax.ops.masking import lengths_to_mask, training_mask
from tcat2m_jax.ops.transformer_losses import condition_drop, masked_cross_entropy, residual_layer
from tcat2m_jax.train.schedules import learning_rate_schedule

Stage = str  # "mask" | "res" | "length"


class TransformerTrainState(NamedTuple):
    params: nnx.State
    model_state: nnx.State
    opt_state: optax.OptState
    step: jax.Array  # int32 []
    key: jax.Array  # uint32 raw key data


def make_optimizer(train: TransformerTrainConfig) -> optax.GradientTransformation:
    """AdamW (b1 0.9, b2 0.99) with warm-up and step decay, as the official transformer recipe."""
    return optax.adamw(learning_rate_schedule(train), b1=0.9, b2=0.99,
                       weight_decay=train.weight_decay)


def init_state(model: nnx.Module, train: TransformerTrainConfig
               ) -> tuple[ModelDef, TransformerTrainState]:
    model_def, params, model_state = split_model(model)
    state = TransformerTrainState(
        params=params, model_state=model_state,
        opt_state=make_optimizer(train).init(params),
        step=jnp.zeros((), jnp.int32),
        key=jax.random.key_data(jax.random.key(train.seed)))
    return model_def, state


def mask_loss(model, batch: dict[str, jax.Array], key: jax.Array, *, cond_drop_prob: float
              ) -> tuple[jax.Array, dict[str, jax.Array]]:
    k_mask, k_drop = jax.random.split(key)
    base = batch["codes"][..., 0]
    lengths = batch["lengths"]
    valid = lengths_to_mask(lengths, base.shape[1])
    base = jnp.where(valid, base, 0)
    m = training_mask(k_mask, base, lengths, num_codes=model.num_codes)
    drop = condition_drop(k_drop, base.shape[0], cond_drop_prob)
    logits = model.logits(m.inputs, batch["cond"], ~valid, force_mask=drop)
    loss, acc = masked_cross_entropy(logits, m.labels, m.masked)
    return loss, {"loss": loss, "acc": acc}


def res_loss(model, batch: dict[str, jax.Array], key: jax.Array, *, cond_drop_prob: float
             ) -> tuple[jax.Array, dict[str, jax.Array]]:
    k_q, k_drop = jax.random.split(key)
    codes, lengths = batch["codes"], batch["lengths"]
    b, n, q_total = codes.shape
    valid = lengths_to_mask(lengths, n)
    codes = jnp.where(valid[..., None], codes, model.pad_id)
    q = residual_layer(k_q, b, q_total)
    labels = jnp.take_along_axis(codes, q[:, None, None], axis=-1)[..., 0]  # [B, N]
    drop = condition_drop(k_drop, b, cond_drop_prob)
    logits = model.logits(codes, q, batch["cond"], ~valid, force_mask=drop)
    loss, acc = masked_cross_entropy(logits, labels, valid)
    return loss, {"loss": loss, "acc": acc}


def length_loss(model, batch: dict[str, jax.Array], key: jax.Array, *, unit_length: int = 4
                ) -> tuple[jax.Array, dict[str, jax.Array]]:
    del key
    logits = model(batch["cond"])
    labels = jnp.clip(batch["frames"] // unit_length, 0, logits.shape[-1] - 1)
    valid = jnp.ones(labels.shape, bool)
    loss, acc = masked_cross_entropy(logits[:, None], labels[:, None], valid[:, None])
    return loss, {"loss": loss, "acc": acc}


LOSSES: dict[str, Callable[..., Any]] = {"mask": mask_loss, "res": res_loss,
                                         "length": length_loss}


def loss_fn_for(stage: Stage, *, cond_drop_prob: float, unit_length: int):
    if stage not in LOSSES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
    if stage == "length":
        return functools.partial(length_loss, unit_length=unit_length)
    return functools.partial(LOSSES[stage], cond_drop_prob=cond_drop_prob)


def train_step(state: TransformerTrainState, batch: dict[str, jax.Array], *,
               model_def: ModelDef, loss_fn, train: TransformerTrainConfig
               ) -> tuple[TransformerTrainState, dict[str, jax.Array]]:
    key = jax.random.fold_in(jax.random.wrap_key_data(state.key), state.step)
    k_model, k_loss = jax.random.split(key)

    def objective(params):
        model = merge_model(model_def, params, state.model_state, k_model)
        model.train()
        return loss_fn(model, batch, k_loss)

    (_, metrics), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
    updates, opt_state = make_optimizer(train).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = {**metrics, "grad_norm": optax.tree.norm(grads),
               "lr": learning_rate_schedule(train)(state.step)}
    return state._replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def eval_metrics(state: TransformerTrainState, batch: dict[str, jax.Array], key: jax.Array, *,
                 model_def: ModelDef, loss_fn) -> dict[str, jax.Array]:
    """Validation loss/accuracy with dropout off (the masking itself still drawn from `key`)."""
    model = merge_model(model_def, state.params, state.model_state)
    model.eval()
    return loss_fn(model, batch, key)[1]


def make_train_step(model_def: ModelDef, loss_fn, train: TransformerTrainConfig, *,
                    donate: bool = True):
    """`step(state, batch) -> (state, metrics)`, jitted once with the state donated."""
    step = functools.partial(train_step, model_def=model_def, loss_fn=loss_fn, train=train)
    return jax.jit(step, donate_argnums=(0,) if donate else ())
