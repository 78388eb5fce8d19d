"""The tokenizer's training step: loss of docs/design.md section 3, AdamW, EMA codebooks.

    loss = recon_weight  * smooth_l1(m, KCB(m_hat))                       (after KCB)
         + ric_weight    * smooth_l1 on the ric slice [4 : 4 + 3 (J - 1)]
         + commit_weight * commitment (mean over active RVQ layers)
         + tcc_weight    * TCC alignment loss of the encoder latents over the batch's cycles

Cycles come from the sampler with the batch (`batch["cycles"] [P, L]`, indices into the global
batch): same-category cycles (`tcc.layout == "category"`, the paper) or every ordered pair
(`"all_pairs"`, the official code). Per step, from `fold_in(key, step)`: the quantization-dropout
draw (`num_active`, traced, so no recompilation), the Gumbel code draws and the dropout masks.
The EMA codebook update is the forward's returned `codebook_state`, stored in the new state.

`make_train_step(model_def, config)` jits the pure `train_step` once with the config static and
the state donated; with a mesh, the batch is split over the `data` axis and the state replicated.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax

from tcat2m_jax.config import Config
from tcat2m_jax.nn.model_state import ModelDef, merge_model
from tcat2m_jax.ops import losses
from tcat2m_jax.ops.quantize import sample_num_active
from tcat2m_jax.ops.tcc import alignment_loss
from tcat2m_jax.train.schedules import learning_rate_schedule
from tcat2m_jax.train.sharding import batch_sharded, replicated
from tcat2m_jax.train.vq_state import VQTrainState, make_optimizer


def step_keys(state: VQTrainState) -> dict[str, jax.Array]:
    """The keys of this step: `fold_in(key, step)` split into dropout / quantizer / model."""
    key = jax.random.fold_in(jax.random.wrap_key_data(state.key), state.step)
    k_drop, k_quant, k_model = jax.random.split(key, 3)
    return {"quantize_dropout": k_drop, "quantize": k_quant, "model": k_model}


def vq_loss(params, model_state, codebooks, motion, cycles, keys, num_active, *,
            model_def: ModelDef, config: Config) -> tuple[jax.Array, dict[str, Any]]:
    """Total loss and its terms. `motion [B, T, F]` normalised; `cycles [P, L]` int."""
    tr, tcc = config.vq_train, config.tcc
    model = merge_model(model_def, params, model_state, keys["model"])
    out = model(motion, codebooks, key=keys["quantize"], train=True, num_active=num_active)
    rec = losses.reconstruction_loss(out["recon"], motion, joints_num=config.data.joints_num,
                                     ric_weight=tr.ric_weight)
    terms = {"recon": rec["recon"], "ric": rec["ric"], "commit": out["commit_loss"]}
    if tr.tcc_weight > 0:
        terms["tcc"] = alignment_loss(
            out["tcc_embs"], cycles, loss_type=tcc.loss_type, similarity=tcc.similarity,
            temperature=tcc.temperature, label_smoothing=tcc.label_smoothing,
            variance_lambda=tcc.variance_lambda, huber_delta=tcc.huber_delta,
            normalize_indices=tcc.normalize_indices,
            normalize_embeddings=tcc.normalize_embeddings)
    else:
        terms["tcc"] = jnp.zeros((), jnp.float32)
    total = (tr.recon_weight * terms["recon"] + tr.ric_weight * terms["ric"]
             + tr.commit_weight * terms["commit"] + tr.tcc_weight * terms["tcc"])
    aux = {"terms": terms, "codebook_state": out["codebook_state"],
           "perplexity": out["perplexity"], "code_counts": out["code_counts"]}
    return total, aux


def train_step(state: VQTrainState, batch: dict[str, jax.Array], *, model_def: ModelDef,
               config: Config) -> tuple[VQTrainState, dict[str, jax.Array]]:
    """One update. `batch`: `motion [B, T, F]` float32, `cycles [P, L]` int32."""
    vq, tr = config.vq, config.vq_train
    keys = step_keys(state)
    num_active = sample_num_active(keys["quantize_dropout"], vq.num_quantizers,
                                   vq.quantize_dropout_prob)
    loss_fn = functools.partial(vq_loss, model_def=model_def, config=config)
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, state.model_state, state.codebooks, batch["motion"], batch["cycles"],
        keys, num_active)
    updates, opt_state = make_optimizer(tr).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    codebooks = aux["codebook_state"]
    active = jnp.arange(vq.num_quantizers) < num_active
    n_active = jnp.maximum(num_active, 1).astype(jnp.float32)
    used = jnp.mean((aux["code_counts"] > 0).astype(jnp.float32), axis=-1)  # [Q]
    alive = jnp.mean((codebooks.code_count >= 1.0).astype(jnp.float32), axis=-1)  # [Q]
    metrics = {
        "loss": loss,
        **aux["terms"],
        "perplexity": aux["perplexity"],
        "code_usage": jnp.sum(jnp.where(active, used, 0.0)) / n_active,
        "codes_alive": jnp.mean(alive),
        "num_active": num_active.astype(jnp.float32),
        "grad_norm": optax.tree.norm(grads),
        "lr": learning_rate_schedule(tr)(state.step),
    }
    new_state = state._replace(params=params, opt_state=opt_state, codebooks=codebooks,
                               step=state.step + 1)
    return new_state, metrics


_STEP_CACHE: dict[tuple, Any] = {}
# Fields the loop reads but the step does not: equal steps for configs differing only there.
_LOOP_ONLY = ("num_steps", "log_every", "checkpoint_every", "eval_every", "eval_windows",
              "keep_checkpoints")


def step_config(config: Config) -> Config:
    """The part of `config` the step reads (the jit cache key): `data`, `tcc`, `vq` and
    `vq_train` without its loop-only fields; the other sections at their defaults."""
    defaults = type(config.vq_train)()
    vq_train = dataclasses.replace(config.vq_train,
                                   **{k: getattr(defaults, k) for k in _LOOP_ONLY})
    return Config(name="vq_step", data=config.data, tcc=config.tcc, vq=config.vq,
                  vq_train=vq_train)


def make_train_step(model_def: ModelDef, config: Config, *, mesh=None, donate: bool = True):
    """`step(state, batch) -> (state, metrics)`, jitted once (config static, state donated).

    With `mesh` (`sharding.data_mesh()`), the state is replicated and `batch["motion"]` split
    over the `data` axis (`batch["cycles"]` index the global batch and are replicated).
    The jitted function is reused for an equal (config, mesh, donate): the model's graph is a
    function of the config, and only the structure of `model_def.rng_template` is used, so a
    second run in the same process (e.g. a resume) does not compile again.
    """
    config = step_config(config)
    cache_key = (config, None if mesh is None else (tuple(d.id for d in mesh.devices.flat),
                                                     mesh.axis_names), donate)
    if cache_key in _STEP_CACHE:
        return _STEP_CACHE[cache_key]
    fn = functools.partial(train_step, model_def=model_def, config=config)
    kwargs: dict[str, Any] = {"donate_argnums": (0,) if donate else ()}
    if mesh is not None:
        rep = replicated(mesh)
        kwargs["in_shardings"] = (rep, {"motion": batch_sharded(mesh), "cycles": rep})
        kwargs["out_shardings"] = (rep, rep)
    _STEP_CACHE[cache_key] = jitted = jax.jit(fn, **kwargs)
    return jitted
