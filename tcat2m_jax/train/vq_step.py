"""The tokenizer's training stage: the loss of docs/design.md section 3, EMA codebooks.

    loss = recon_weight  * smooth_l1(m, KCB(m_hat))                       (after KCB)
         + ric_weight    * smooth_l1 on the ric slice [4 : 4 + 3 (J - 1)]
         + root_weight   * root drift: smooth_l1 of the running sums of the root velocities
         + commit_weight * commitment (mean over active RVQ layers)
         + tcc_weight    * TCC alignment loss of the encoder latents over the batch's cycles

Cycles come from the sampler with the batch (`batch["cycles"] [P, L]`, indices into the global
batch): same-category cycles (`tcc.layout == "category"`, the paper) or every ordered pair
(`"all_pairs"`, the official code). Per step, from `fold_in(key, step)`: the quantization-dropout
draw (`num_active`, traced, so no recompilation), the Gumbel code draws and the dropout masks.
The EMA codebook update is the forward's returned `codebook_state`, kept in the state's
`extras["codebooks"]` (never touched by the optimizer).

    init_vq_state(model, config) -> (model_def, TrainState)    uninitialised codebooks
    make_vq_step(model_def, config, mesh=None, donate=True) -> step(state, batch)
    vq_batch_metrics(state, motion, index, *, model_def, joints_num) -> validation metrics
    vq_model_key(config): what the tokenizer's graph is a function of (compile caches)

The step is `train/step_builder.py`'s, with this objective; its optimizer is `vq_train`'s
(`train/optimizer.py`: value clipping 0.1, AdamW(0.9, 0.99)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from tcat2m_jax.config import Config, DataConfig, TCCConfig, VQConfig
from tcat2m_jax.motion import feature_slices, recover_from_ric
from tcat2m_jax.nn.model_state import ModelDef, merge_model
from tcat2m_jax.ops import losses
from tcat2m_jax.ops.quantize import ema_init, sample_num_active
from tcat2m_jax.ops.tcc import alignment_loss
from tcat2m_jax.train.state import TrainState, init_state
from tcat2m_jax.train.step_builder import make_train_step


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """The weights of the tokenizer's loss terms (`vq_train`'s)."""

    recon_weight: float
    ric_weight: float
    root_weight: float
    commit_weight: float
    tcc_weight: float

    @classmethod
    def of(cls, config: Config) -> LossWeights:
        tr = config.vq_train
        return cls(recon_weight=tr.recon_weight, ric_weight=tr.ric_weight,
                   root_weight=tr.root_weight,
                   commit_weight=tr.commit_weight, tcc_weight=tr.tcc_weight)


def init_vq_state(model, config: Config) -> tuple[ModelDef, TrainState]:
    """A fresh state for the tokenizer `model` (uninitialised codebooks: the first step fills
    them from its batch)."""
    vq = config.vq
    codebooks = ema_init(vq.num_quantizers, vq.num_codes, vq.code_dim)
    return init_state(model, config.vq_train, extras={"codebooks": codebooks})


def vq_loss(params, model_state, codebooks, motion, cycles, keys, num_active, *,
            model_def: ModelDef, joints_num: int, tcc: TCCConfig, weights: LossWeights
            ) -> tuple[jax.Array, dict[str, Any]]:
    """Total loss and its terms. `motion [B, T, F]` normalised; `cycles [P, L]` int."""
    tr = weights
    model = merge_model(model_def, params, model_state, keys["model"])
    out = model(motion, codebooks, key=keys["quantize"], train=True, num_active=num_active)
    rec = losses.reconstruction_loss(out["recon"], motion, joints_num=joints_num,
                                     ric_weight=tr.ric_weight)
    terms = {"recon": rec["recon"], "ric": rec["ric"], "root": rec["root"],
             "commit": out["commit_loss"]}
    if tr.tcc_weight > 0:
        terms["tcc"] = alignment_loss(out["tcc_embs"], cycles, tcc)  # TCCConfig is a TCCLoss
    else:
        terms["tcc"] = jnp.zeros((), jnp.float32)
    total = (tr.recon_weight * terms["recon"] + tr.ric_weight * terms["ric"]
             + tr.root_weight * terms["root"]
             + tr.commit_weight * terms["commit"] + tr.tcc_weight * terms["tcc"])
    aux = {"terms": terms, "codebook_state": out["codebook_state"],
           "perplexity": out["perplexity"], "code_counts": out["code_counts"]}
    return total, aux


def vq_objective(params, state: TrainState, batch: dict[str, jax.Array], key: jax.Array, *,
                 model_def: ModelDef, data: DataConfig, vq: VQConfig, tcc: TCCConfig,
                 weights: LossWeights):
    """The objective of `train/step_builder.py`: `batch` holds `motion [B, T, F]` float32 and
    `cycles [P, L]` int32; `key` is split into dropout / quantizer / model keys."""
    k_drop, k_quant, k_model = jax.random.split(key, 3)
    keys = {"quantize_dropout": k_drop, "quantize": k_quant, "model": k_model}
    num_active = sample_num_active(k_drop, vq.num_quantizers, vq.quantize_dropout_prob)
    loss, aux = vq_loss(params, state.model_state, state.extras["codebooks"], batch["motion"],
                        batch["cycles"], keys, num_active, model_def=model_def,
                        joints_num=data.joints_num, tcc=tcc, weights=weights)
    codebooks = aux["codebook_state"]
    active = jnp.arange(vq.num_quantizers) < num_active
    n_active = jnp.maximum(num_active, 1).astype(jnp.float32)
    used = jnp.mean((aux["code_counts"] > 0).astype(jnp.float32), axis=-1)  # [Q]
    alive = jnp.mean((codebooks.code_count >= 1.0).astype(jnp.float32), axis=-1)  # [Q]
    metrics = {
        **aux["terms"],
        "perplexity": aux["perplexity"],
        "code_usage": jnp.sum(jnp.where(active, used, 0.0)) / n_active,
        "codes_alive": jnp.mean(alive),
        "num_active": num_active.astype(jnp.float32),
    }
    return loss, (metrics, {**state.extras, "codebooks": codebooks})


def vq_static(config: Config) -> dict[str, Any]:
    """What the objective reads of `config`."""
    return {"data": config.data, "vq": config.vq, "tcc": config.tcc,
            "weights": LossWeights.of(config)}


def vq_model_key(config: Config) -> tuple:
    """What the tokenizer's graph is a function of (the compile caches' key,
    `train/step_builder.py`)."""
    return ("tokenizer", config.data, config.vq)


def make_vq_step(model_def: ModelDef, config: Config, *, mesh=None, donate: bool = True):
    """`step(state, batch) -> (state, metrics)`, jitted once (config static, state donated).

    With `mesh` (`sharding.data_mesh()`), the state is replicated and `batch["motion"]` split
    over the `data` axis (`batch["cycles"]` index the global batch and are replicated). Configs
    that differ only in fields the step does not read (e.g. `num_steps`) share one compiled
    step (`train/step_builder.py`)."""
    return make_train_step(vq_objective, model_def=model_def, model_key=vq_model_key(config),
                           train=config.vq_train, static=vq_static(config), mesh=mesh,
                           layout={"motion": "split", "cycles": "replicated"}, donate=donate)


def vq_batch_metrics(state: TrainState, motion: jax.Array, index, *, model_def: ModelDef,
                     joints_num: int) -> dict[str, jax.Array]:
    """Validation of one batch `motion [B, T, F]` (normalised), nearest codes, no dropout:
    MPJPE in mm of the recovered joints, root-aligned per frame (`mpjpe_mm`) and global
    (`mpjpe_global_mm`), L1 overall and per feature group, perplexity. `index` is unused."""
    del index
    model = merge_model(model_def, state.params, state.model_state)
    out = model(motion, state.extras["codebooks"], train=False)
    recon = out["recon"]
    mean = model.mean.get_value()[None, None, :]  # [1, 1, F]
    std = model.std.get_value()[None, None, :]
    j_rec = recover_from_ric(recon * std + mean, joints_num)  # [B, T, J, 3] metres
    j_gt = recover_from_ric(motion * std + mean, joints_num)
    err_global = jnp.linalg.norm(j_rec - j_gt, axis=-1)
    err_local = jnp.linalg.norm((j_rec - j_rec[..., :1, :]) - (j_gt - j_gt[..., :1, :]),
                                axis=-1)  # root-aligned per frame
    res = {"mpjpe_mm": 1000.0 * jnp.mean(err_local),
           "mpjpe_global_mm": 1000.0 * jnp.mean(err_global),
           "l1": jnp.mean(jnp.abs(recon - motion)),
           "perplexity": out["perplexity"]}
    for name, sl in feature_slices(joints_num).items():
        res[f"l1_{name}"] = jnp.mean(jnp.abs(recon[..., sl] - motion[..., sl]))
    return res
