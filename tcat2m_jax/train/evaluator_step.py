"""Training steps of a text-motion evaluator (Guo et al. 2022): two phases, one state layout.

    build_evaluator(config, dim_word, *, seed) -> T2MEvaluator  (sizes of config.evaluator)
    MovementAutoencoder(evaluator sizes)      the movement encoder + `nn.movement_decoder`
    init_state(model, ev_config) -> (model_def, TransformerTrainState)
    make_movement_step(model_def, ev_config) -> step(state, {"motion" [B, W, F]})
    make_match_step(model_def, ev_config) -> step(state, batch)   batch below
    embed_fn(model_def) -> jitted (params, batch) -> (text [B, D], motion [B, D])

Phase 1 (`movement`): the movement encoder and a decoder reconstruct evaluator-normalised
windows without the foot contacts (L1, as Guo et al.'s movement autoencoder). Phase 2
(`match`): `T2MEvaluator` with the pre-trained movement encoder frozen (its output under
`stop_gradient`, as the official trainer detaches it), text and motion encoders trained with
`ops.evaluator_losses.matched_mismatched_loss`; the shift of the mismatched pairs is drawn
from the step's key in [1, B - 1]. Optimiser: global-norm clipping then Adam. Keys are
`fold_in(key, step)`. Phase-2 batches: `word_embs [B, S, W]`, `pos_onehot [B, S, 15]`,
`cap_lens [B]`, `motions [B, T, F]` (evaluator-normalised, zero past the length),
`lengths [B]` frames.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from tcat2m_jax.config import Config, EvaluatorConfig
from tcat2m_jax.nn.evaluator import MovementConvEncoder, T2MEvaluator
from tcat2m_jax.nn.model_state import ModelDef, merge_model, split_model
from tcat2m_jax.nn.movement_decoder import MovementConvDecoder
from tcat2m_jax.ops.evaluator_losses import matched_mismatched_loss
from tcat2m_jax.train.transformer_step import TransformerTrainState


def evaluator_sizes(config: Config, dim_word: int) -> dict[str, int]:
    """`T2MEvaluator` keyword sizes for `config` and `dim_word`-dim word vectors."""
    ev = config.evaluator
    return dict(dim_pose=config.data.feature_dim, dim_word=dim_word,
                dim_text_hidden=ev.dim_text_hidden, dim_motion_hidden=ev.dim_motion_hidden,
                dim_movement_enc_hidden=ev.dim_movement_enc_hidden,
                dim_movement_latent=ev.dim_movement_latent,
                dim_coemb_hidden=ev.dim_coemb_hidden)


def build_evaluator(config: Config, dim_word: int, *, seed: int = 0) -> T2MEvaluator:
    return T2MEvaluator(**evaluator_sizes(config, dim_word), rngs=nnx.Rngs(seed))


class MovementAutoencoder(nnx.Module):
    """`encoder` (the evaluator's MovementConvEncoder) + `decoder`: [B, W, F-4] -> same."""

    def __init__(self, dim_pose: int, hidden: int, latent: int, *, rngs: nnx.Rngs):
        self.encoder = MovementConvEncoder(dim_pose - 4, hidden, latent, rngs=rngs)
        self.decoder = MovementConvDecoder(latent, hidden, dim_pose - 4, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.decoder(self.encoder(x))


def build_autoencoder(config: Config, *, seed: int = 0) -> MovementAutoencoder:
    ev = config.evaluator
    return MovementAutoencoder(config.data.feature_dim, ev.dim_movement_enc_hidden,
                               ev.dim_movement_latent, rngs=nnx.Rngs(seed))


def make_optimizer(ev: EvaluatorConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(ev.grad_clip_norm), optax.adam(ev.learning_rate))


def init_state(model: nnx.Module, ev: EvaluatorConfig
               ) -> tuple[ModelDef, TransformerTrainState]:
    model_def, params, model_state = split_model(model)
    return model_def, TransformerTrainState(
        params=params, model_state=model_state, opt_state=make_optimizer(ev).init(params),
        step=jnp.zeros((), jnp.int32), key=jax.random.key_data(jax.random.key(ev.seed)))


def _update(state: TransformerTrainState, loss_fn, ev: EvaluatorConfig):
    key = jax.random.fold_in(jax.random.wrap_key_data(state.key), state.step)
    (_, metrics), grads = jax.value_and_grad(lambda p: loss_fn(p, key), has_aux=True)(
        state.params)
    updates, opt_state = make_optimizer(ev).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = {**metrics, "grad_norm": optax.tree.norm(grads)}
    return state._replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def movement_step(state: TransformerTrainState, batch: dict[str, jax.Array], *,
                  model_def: ModelDef, ev: EvaluatorConfig):
    """One autoencoder update; batch["motion"] [B, W, F] evaluator-normalised windows."""
    x = batch["motion"][..., :-4]

    def loss_fn(params, key):
        model = merge_model(model_def, params, state.model_state)
        loss = jnp.mean(jnp.abs(model(x) - x))
        return loss, {"loss": loss}

    return _update(state, loss_fn, ev)


def _embeddings(model: T2MEvaluator, batch: dict[str, jax.Array], *, frozen_movement: bool):
    movements = model.movement_encoder(batch["motions"][..., :-4])
    if frozen_movement:
        movements = jax.lax.stop_gradient(movements)
    motion = model.motion_encoder(movements, batch["lengths"] // model.unit_length)
    text = model.text_embeddings(batch["word_embs"], batch["pos_onehot"], batch["cap_lens"])
    return text, motion


def match_step(state: TransformerTrainState, batch: dict[str, jax.Array], *,
               model_def: ModelDef, ev: EvaluatorConfig):
    """One contrastive update of the text and motion encoders (movement encoder frozen)."""
    b = batch["lengths"].shape[0]

    def loss_fn(params, key):
        model = merge_model(model_def, params, state.model_state)
        text, motion = _embeddings(model, batch, frozen_movement=True)
        shift = jax.random.randint(key, (), 1, b)
        loss, pos, neg = matched_mismatched_loss(text, motion, shift, margin=ev.margin)
        return loss, {"loss": loss, "loss_pos": pos, "loss_neg": neg}

    return _update(state, loss_fn, ev)


def make_movement_step(model_def: ModelDef, ev: EvaluatorConfig):
    return jax.jit(functools.partial(movement_step, model_def=model_def, ev=ev),
                   donate_argnums=(0,))


def make_match_step(model_def: ModelDef, ev: EvaluatorConfig):
    return jax.jit(functools.partial(match_step, model_def=model_def, ev=ev),
                   donate_argnums=(0,))


def embed_fn(model_def: ModelDef):
    """Jitted `(params, model_state, batch) -> (text [B, D], motion [B, D])` embeddings."""

    def embed(params, model_state, batch):
        model = merge_model(model_def, params, model_state)
        return _embeddings(model, batch, frozen_movement=False)

    return jax.jit(embed)
