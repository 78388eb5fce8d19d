"""Training steps of a text-motion evaluator (Guo et al. 2022): two phases, one state layout.

    build_evaluator(config, dim_word, *, seed) -> T2MEvaluator  (sizes of config.evaluator)
    MovementAutoencoder(evaluator sizes)      the movement encoder + `nn.movement_decoder`
    init_state(model, config.evaluator) -> (model_def, TrainState)      (train/state.py)
    make_movement_step(model_def, config) -> step(state, {"motion" [B, W, F]})
    make_match_step(model_def, config, dim_word) -> step(state, batch)   batch below
    embed_batch(state, batch, index, ...) -> {"text": [B, D], "motion": [B, D]} (validation)

Phase 1 (`movement`): the movement encoder and a decoder reconstruct evaluator-normalised
windows without the foot contacts (L1, as Guo et al.'s movement autoencoder). Phase 2
(`match`): `T2MEvaluator` with the pre-trained movement encoder frozen (its output under
`stop_gradient`, as the official trainer detaches it), text and motion encoders trained with
`ops.evaluator_losses.matched_mismatched_loss`; the shift of the mismatched pairs is drawn
from the step's key in [1, B - 1]. Both phases use `train/step_builder.py`'s step with the optimizer
of the `evaluator` section (`train/optimizer.py`: global-norm clipping, then Adam). Keys are
`fold_in(key, step)`. Phase-2 batches: `word_embs [B, S, W]`, `pos_onehot [B, S, 15]`,
`cap_lens [B]`, `motions [B, T, F]` (evaluator-normalised, zero past the length),
`lengths [B]` frames.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.config import Config
from tcat2m_jax.nn.evaluator import MovementConvEncoder, T2MEvaluator
from tcat2m_jax.nn.model_state import ModelDef, merge_model
from tcat2m_jax.nn.movement_decoder import MovementConvDecoder
from tcat2m_jax.ops.evaluator_losses import matched_mismatched_loss
from tcat2m_jax.train.state import TrainState
from tcat2m_jax.train.step_builder import make_train_step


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


def evaluator_model_key(config: Config, dim_word: int) -> tuple:
    """What the evaluator's graph is a function of (the compile caches' key): its sizes."""
    return ("evaluator", *sorted(evaluator_sizes(config, dim_word).items()))


def movement_objective(params, state: TrainState, batch: dict[str, jax.Array], key, *,
                       model_def: ModelDef):
    """Phase 1: L1 reconstruction of `batch["motion"] [B, W, F]` (evaluator-normalised)
    without the foot contacts."""
    del key
    x = batch["motion"][..., :-4]
    model = merge_model(model_def, params, state.model_state)
    loss = jnp.mean(jnp.abs(model(x) - x))
    return loss, ({"loss": loss}, state.extras)


def _embeddings(model: T2MEvaluator, batch: dict[str, jax.Array], *, frozen_movement: bool):
    movements = model.movement_encoder(batch["motions"][..., :-4])
    if frozen_movement:
        movements = jax.lax.stop_gradient(movements)
    motion = model.motion_encoder(movements, batch["lengths"] // model.unit_length)
    text = model.text_embeddings(batch["word_embs"], batch["pos_onehot"], batch["cap_lens"])
    return text, motion


def match_objective(params, state: TrainState, batch: dict[str, jax.Array], key, *,
                    model_def: ModelDef, margin: float):
    """Phase 2: the contrastive loss of the text and motion encoders (movement encoder frozen);
    the shift of the mismatched pairs drawn from `key` in [1, B - 1]."""
    b = batch["lengths"].shape[0]
    model = merge_model(model_def, params, state.model_state)
    text, motion = _embeddings(model, batch, frozen_movement=True)
    shift = jax.random.randint(key, (), 1, b)
    loss, pos, neg = matched_mismatched_loss(text, motion, shift, margin=margin)
    return loss, ({"loss": loss, "loss_pos": pos, "loss_neg": neg}, state.extras)


def make_movement_step(model_def: ModelDef, config: Config):
    """The jitted phase-1 step (`train/step_builder.py`; optimizer: the `evaluator` section's)."""
    ev = config.evaluator
    sizes = ("movement", config.data.feature_dim, ev.dim_movement_enc_hidden,
             ev.dim_movement_latent)
    return make_train_step(movement_objective, model_def=model_def, model_key=sizes, train=ev)


def make_match_step(model_def: ModelDef, config: Config, dim_word: int):
    """The jitted phase-2 step (`train/step_builder.py`; optimizer: the `evaluator` section's)."""
    return make_train_step(match_objective, model_def=model_def,
                           model_key=evaluator_model_key(config, dim_word),
                           train=config.evaluator, static={"margin": config.evaluator.margin})


def embed_batch(state: TrainState, batch: dict[str, jax.Array], index, *, model_def: ModelDef
                ) -> dict[str, jax.Array]:
    """`{"text": [B, D], "motion": [B, D]}` embeddings of a phase-2 batch (`train/step_builder.py`'s
    evaluation hook; `index` unused)."""
    del index
    model = merge_model(model_def, state.params, state.model_state)
    text, motion = _embeddings(model, batch, frozen_movement=False)
    return {"text": text, "motion": motion}
