"""The transformer stages' training steps (train/transformer_step.py through train/step_builder.py):
one compilation, exact resume from a checkpoint, the optimizer the config describes, and the
token cache's invalidation."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tcat2m_jax.config import (
    Config,
    TransformerConfig,
    TransformerTrainConfig,
    VQConfig,
)
from tcat2m_jax.nn.build import build_stage_model
from tcat2m_jax.train.checkpoint import Checkpointer
from tcat2m_jax.train.optimizer import make_optimizer
from tcat2m_jax.train.schedules import learning_rate_schedule
from tcat2m_jax.train.state import init_state
from tcat2m_jax.train.step_builder import make_train_step
from tcat2m_jax.train.token_cache import TokenSet, cached_token_set
from tcat2m_jax.train.transformer_step import (
    make_transformer_step,
    transformer_model_key,
    transformer_objective,
    transformer_static,
)

TEXT_DIM, TOKENS, CLIPS = 8, 6, 12


def micro_config(**train) -> Config:
    tr = dict(batch_size=4, num_steps=4, warmup_steps=2, lr_milestones=(3,),
              learning_rate=1e-3)
    tr.update(train)
    return Config(name="micro-transformer",
                  vq=VQConfig(num_codes=16, code_dim=8, num_quantizers=3),
                  transformer=TransformerConfig(latent_dim=16, num_layers=1, num_heads=2,
                                                ff_dim=32, dropout=0.1),
                  transformer_train=TransformerTrainConfig(**tr))


def token_set(config: Config, seed: int = 0) -> TokenSet:
    """Random codes of CLIPS clips (-1 past each length) with two captions each."""
    rng = np.random.default_rng(seed)
    q, k = config.vq.num_quantizers, config.vq.num_codes
    lengths = rng.integers(2, TOKENS + 1, CLIPS).astype(np.int32)
    codes = rng.integers(0, k, (CLIPS, TOKENS, q)).astype(np.int32)
    codes = np.where(np.arange(TOKENS)[None, :, None] < lengths[:, None, None], codes, -1)
    return TokenSet(codes=codes, lengths=lengths, frames=4 * lengths,
                    category=np.zeros(CLIPS, np.int32),
                    caption_start=2 * np.arange(CLIPS, dtype=np.int32),
                    caption_count=np.full(CLIPS, 2, np.int32),
                    text=rng.normal(size=(2 * CLIPS, TEXT_DIM)).astype(np.float32))


def fresh(stage: str, config: Config):
    model = build_stage_model(stage, config, TEXT_DIM, seed=0)
    return init_state(model, config.transformer_train)


@pytest.mark.parametrize("stage", ["mask", "res"])
def test_second_step_does_not_recompile(stage):
    config = micro_config()
    model_def, state = fresh(stage, config)
    chex.clear_trace_counter()  # counted per function, across the parametrised cases
    objective = chex.assert_max_traces(transformer_objective, n=1)  # a second trace fails
    step = make_train_step(objective, model_def=model_def,
                           model_key=transformer_model_key(stage, config, TEXT_DIM),
                           train=config.transformer_train, static=transformer_static(stage, config))
    data = token_set(config)
    sched = learning_rate_schedule(config.transformer_train)
    for s in range(3):  # new batches, same shapes
        state, metrics = step(state, data.batch(0, s, 4))
        metrics = jax.device_get(metrics)
        assert np.isfinite(metrics["loss"]) and 0.0 <= metrics["acc"] <= 1.0
        np.testing.assert_allclose(metrics["lr"], sched(s), rtol=1e-6)
    assert step._cache_size() == 1 and int(state.step) == 3


def test_equal_configs_share_one_compiled_step():
    """Fields the step does not read (steps, logging) give the same compiled step back."""
    config = micro_config()
    model_def, _ = fresh("mask", config)
    longer = config.replace(transformer_train={"num_steps": 99, "log_every": 7})
    step = make_transformer_step(model_def, "mask", config, TEXT_DIM)
    assert make_transformer_step(model_def, "mask", longer, TEXT_DIM) is step
    other = config.replace(transformer_train={"adam_b2": 0.999})
    assert make_transformer_step(model_def, "mask", other, TEXT_DIM) is not step


def test_resume_from_a_checkpoint_is_exact(tmp_path):
    """4 steps straight == 2 steps, checkpoint, restore into a fresh state, 2 more steps."""
    config = micro_config()
    data = token_set(config)
    model_def, state = fresh("res", config)
    step = make_transformer_step(model_def, "res", config, TEXT_DIM, donate=False)
    straight = state
    for s in range(4):
        straight, _ = step(straight, data.batch(0, s, 4))
    half = state
    for s in range(2):
        half, _ = step(half, data.batch(0, s, 4))
    with Checkpointer(tmp_path / "ckpt", async_save=False) as ckpt:
        ckpt.save(2, half)
        ckpt.wait()
        _, like = fresh("res", config)
        resumed, _ = ckpt.restore(2, like)
    for s in range(2, 4):
        resumed, _ = step(resumed, data.batch(0, s, 4))
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_optimizer_is_the_configs():
    """Betas, weight decay and clipping of `transformer_train` reach the update: one step of
    the factory's optimizer equals optax's own chain built by hand."""
    train = TransformerTrainConfig(learning_rate=1e-2, warmup_steps=0, lr_milestones=(),
                                   adam_b1=0.5, adam_b2=0.9, weight_decay=0.1,
                                   grad_clip_norm=0.01)
    params = {"w": jnp.asarray([1.0, -2.0, 3.0])}
    grads = {"w": jnp.asarray([0.5, 0.25, -4.0])}
    want = optax.chain(optax.clip_by_global_norm(0.01),
                       optax.adamw(1e-2, b1=0.5, b2=0.9, weight_decay=0.1))
    got = make_optimizer(train)
    u_want, _ = want.update(grads, want.init(params), params)
    u_got, _ = got.update(grads, got.init(params), params)
    np.testing.assert_allclose(u_got["w"], u_want["w"], rtol=1e-6)
    unclipped = make_optimizer(TransformerTrainConfig(learning_rate=1e-2, warmup_steps=0,
                                                      lr_milestones=(), adam_b1=0.5,
                                                      adam_b2=0.9, weight_decay=0.1))
    u_free, _ = unclipped.update(grads, unclipped.init(params), params)
    assert not np.allclose(u_free["w"], u_got["w"])  # the clipping did act


@pytest.mark.parametrize("field, value, message", [
    ("adam_b1", 1.0, "config transformer_train.adam_b1: expected in [0, 1), got 1.0"),
    ("grad_clip_norm", 0.0, "config transformer_train.grad_clip_norm: expected None (off) or > 0"),
    ("weight_decay", -1.0, "config transformer_train.weight_decay: expected None (Adam) or >= 0"),
    ("lr_milestones", (5, 2), "config transformer_train.lr_milestones: expected increasing"),
    ("learning_rate", 0.0, "config transformer_train.learning_rate: expected > 0"),
])
def test_optimizer_fields_are_validated(field, value, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(")
                       .replace(")", r"\)")):
        TransformerTrainConfig(**{field: value})


# ---------------------------------------------------------------------------------------------
# the token cache


class _Encoder:
    def __init__(self, identity):
        self.identity = identity


class _TextCache:
    """Pooled features of captions; counts the captions it was asked for."""

    def __init__(self, identity="enc-a"):
        self.encoder, self.asked = _Encoder(identity), 0

    def pooled(self, captions):
        self.asked += len(captions)
        return np.stack([np.full(TEXT_DIM, len(c), np.float32) for c in captions])


class _Tokenizer:
    """codes[b, n, q] = (sum of frame 4n of clip b) + q, mod 16: a function of the motion."""

    def tokenize(self, motion, codebook):
        n = motion.shape[1] // 4
        base = jnp.floor(jnp.abs(motion[:, ::4][:, :n].sum(-1)))
        return (base[..., None] + jnp.arange(codebook.shape[0])[None, None]).astype(jnp.int32) % 16


class _Dataset:
    def __init__(self, ids, seed=0):
        from types import SimpleNamespace

        rng = np.random.default_rng(seed)
        self.config = SimpleNamespace(unit_length=4, max_motion_length=24)
        self.clips = [SimpleNamespace(id=i, captions=[SimpleNamespace(text=f"clip {i}")])
                      for i in ids]
        self.motion = rng.normal(size=(len(ids), 24, 4)).astype(np.float32)
        self.length = np.full(len(ids), 20, np.int32)

    def iter_batches(self, batch_size):
        for s in range(0, len(self.clips), batch_size):
            yield {"motion": self.motion[s:s + batch_size], "length": self.length[s:s + batch_size],
                   "category": np.zeros(len(self.motion[s:s + batch_size]), np.int32)}


def test_token_cache_is_reused_and_invalidated(tmp_path):
    book = jnp.zeros((3, 16, 8))
    tok, ds = _Tokenizer(), _Dataset(["a", "b", "c"])
    text = _TextCache()
    first = cached_token_set(tmp_path, "train", ds, tok, book, text, vq_identity="vq@10")
    assert text.asked == 3 and len(list(tmp_path.glob("tokens-train-*.npz"))) == 1
    again = cached_token_set(tmp_path, "train", ds, tok, book, text, vq_identity="vq@10")
    assert text.asked == 3  # read back, nothing recomputed
    np.testing.assert_array_equal(again.codes, first.codes)
    assert first.codes.shape == (3, 6, 3) and np.all(first.codes[:, 5:] == -1)  # 20 frames
    # Another tokenizer step, another text encoder, other clips: each a new cache file.
    cached_token_set(tmp_path, "train", ds, tok, book, text, vq_identity="vq@20")
    cached_token_set(tmp_path, "train", ds, tok, book, _TextCache("enc-b"),
                     vq_identity="vq@20")
    cached_token_set(tmp_path, "train", _Dataset(["a", "b"]), tok, book, text,
                     vq_identity="vq@20")
    assert text.asked == 3 + 3 + 2
    assert len(list(tmp_path.glob("tokens-train-*.npz"))) == 4
