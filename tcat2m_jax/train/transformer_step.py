"""Training stages of the masked transformer, the residual transformer and the length estimator.

All three train with `train/step_builder.py`'s step and `train/state.py`'s state (optimizer: the
`transformer_train` section, `train/optimizer.py`); only the loss differs:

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

    make_transformer_step(model_def, stage, config, text_dim, mesh=None) -> step(state, batch)
    transformer_batch_metrics(state, (batch, key), index, ...) -> validation loss / accuracy
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from tcat2m_jax.config import Config
from tcat2m_jax.nn.build import STAGES
from tcat2m_jax.nn.model_state import ModelDef, merge_model
from tcat2m_jax.ops.masking import lengths_to_mask, training_mask
from tcat2m_jax.ops.transformer_losses import condition_drop, masked_cross_entropy, residual_layer
from tcat2m_jax.train.state import TrainState
from tcat2m_jax.train.step_builder import make_train_step

Stage = str  # "mask" | "res" | "length"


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


def transformer_static(stage: Stage, config: Config) -> dict[str, Any]:
    """What the objective reads: the stage and its loss settings."""
    if stage not in LOSSES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
    tc = config.transformer
    return {"stage": stage,
            "cond_drop_prob": tc.res_cond_drop_prob if stage == "res" else tc.cond_drop_prob,
            "unit_length": config.data.unit_length}


def transformer_model_key(stage: Stage, config: Config, text_dim: int) -> tuple:
    """What the stage module's graph is a function of (the compile caches' key)."""
    vq = config.vq
    return (stage, config.transformer, vq.num_codes, vq.code_dim, vq.num_quantizers,
            int(text_dim))


def transformer_objective(params, state: TrainState, batch: dict[str, jax.Array],
                          key: jax.Array, *, model_def: ModelDef, stage: Stage,
                          cond_drop_prob: float, unit_length: int):
    """The objective of `train/step_builder.py`: the stage's loss, dropout on (module docstring);
    `key` split into the dropout streams' key and the loss's (masking, condition drop)."""
    k_model, k_loss = jax.random.split(key)
    model = merge_model(model_def, params, state.model_state, k_model)
    model.train()
    loss_fn = loss_fn_for(stage, cond_drop_prob=cond_drop_prob, unit_length=unit_length)
    loss, metrics = loss_fn(model, batch, k_loss)
    return loss, (metrics, state.extras)


def make_transformer_step(model_def: ModelDef, stage: Stage, config: Config, text_dim: int, *,
                          mesh=None, donate: bool = True):
    """`step(state, batch) -> (state, metrics)` of `stage`, jitted once (`train/step_builder.py`);
    with `mesh`, the state replicated and every batch array split over the `data` axis."""
    return make_train_step(transformer_objective, model_def=model_def,
                           model_key=transformer_model_key(stage, config, text_dim),
                           train=config.stage_train(stage),
                           static=transformer_static(stage, config), mesh=mesh, donate=donate)


def transformer_batch_metrics(state: TrainState, item, index, *, model_def: ModelDef,
                              stage: Stage, cond_drop_prob: float, unit_length: int
                              ) -> dict[str, jax.Array]:
    """Validation loss/accuracy of one `item = (batch, key)` with dropout off (the masking
    itself still drawn from the item's fixed key). `index` is unused."""
    del index
    batch, key = item
    model = merge_model(model_def, state.params, state.model_state)
    model.eval()
    loss_fn = loss_fn_for(stage, cond_drop_prob=cond_drop_prob, unit_length=unit_length)
    return loss_fn(model, batch, key)[1]
