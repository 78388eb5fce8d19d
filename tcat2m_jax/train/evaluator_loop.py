"""`tcat2m train-evaluator`: a text-motion evaluator trained on the user's dataset.

    train_evaluator(config, *, data_dir, workdir, progress=True) -> summary
    (loading it: `store.run_dir.load_evaluator_run(W)` -> EvaluatorRun)

Run directory (next to, and independent of, the generator's stages)::

    W/evaluator/config.json            the Config it was trained with (checked on resume)
    W/evaluator/movement/              phase 1: checkpoints/, metrics.jsonl, tensorboard/
    W/evaluator/match/                 phase 2: checkpoints/, metrics.jsonl, tensorboard/
    W/evaluator/final/                 state/ (orbax params), mean.npy, std.npy, meta.json

Both phases run through `train/loop.py` (orbax checkpoints, exact resume, NaN guard, progress,
logs); batches are pure functions of (seed, step). The evaluator's normalisation is its own:
mean and std of the training split's raw features with the std averaged per feature group, as
HumanML3D computes `Mean`/`Std` (`data.synthetic.normalization_stats`). Word vectors:
`config.evaluator.glove_dir` (GloVe, 300-d) when set, else MiniLM's input embeddings
(`data.offline_vectors`, 384-d). `meta.json` records the sizes, the word vectors' identity and a
SHA-256 of the trained weights (written by `store/run_dir.py`): `EvaluatorRun.identity` names the
evaluator in every report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from tcat2m_jax.config import Config
from tcat2m_jax.data.offline_vectors import caption_words, make_vectorizer, word_vectors_spec
from tcat2m_jax.data.word_vectors import WordVectorizer
from tcat2m_jax.eval.run_eval import to_evaluator_space
from tcat2m_jax.nn.model_state import count_params, merge_model
from tcat2m_jax.store.run_dir import (
    EVALUATOR_SECTIONS,
    check_or_write_config,
    config_defaults,
    export_evaluator,
    load_evaluator_run,
)
from tcat2m_jax.train.loop import LoopOptions, train_loop
from tcat2m_jax.train.step_builder import eval_hook
from tcat2m_jax.train.workdir_lock import stage_lock

EVAL_SEED = 2468
RESUMABLE = ("evaluator.num_steps", "evaluator.movement_steps", "vq_train.num_steps",
             "transformer_train.num_steps")


# ---------------------------------------------------------------------------------------------
# word vectors and batches


def dataset_words(*datasets) -> list[str]:
    """Every caption word of the given `MotionDataset`s."""
    return caption_words(c.tokens for ds in datasets for clip in ds.clips for c in clip.captions)


def evaluator_stats(dataset) -> tuple[np.ndarray, np.ndarray]:
    """The evaluator's own (mean, std) [F] from the raw features of `dataset` (train split)."""
    from tcat2m_jax.data.synthetic import normalization_stats

    raw = [dataset.denormalize(c.motion) for c in dataset.clips]
    return normalization_stats(raw, dataset.config.joints_num)


def match_batch(batch: dict, dataset, vectorizer: WordVectorizer, mean, std, *,
                max_text_len: int) -> dict[str, np.ndarray]:
    """A `MotionDataset` text-motion batch -> the evaluator's inputs (module docstring)."""
    lengths = np.asarray(batch["length"], np.int32)
    raw = np.asarray(dataset.denormalize(batch["motion"]), np.float32)
    word_embs, pos, cap_lens = vectorizer.encode_batch(batch["tokens"],
                                                       max_text_len=max_text_len)
    return {"word_embs": word_embs, "pos_onehot": pos, "cap_lens": cap_lens,
            "motions": to_evaluator_space(raw, lengths, mean, std), "lengths": lengths}


# ---------------------------------------------------------------------------------------------
# training


def _options(ev, num_steps: int, progress: bool) -> LoopOptions:
    return LoopOptions(num_steps=num_steps, log_every=ev.log_every,
                       checkpoint_every=ev.checkpoint_every, eval_every=ev.eval_every,
                       keep_checkpoints=ev.keep_checkpoints, progress=progress)


def _load_splits(config: Config, data_dir: Path):
    from tcat2m_jax.data.dataset import MotionDataset

    if not data_dir.is_dir():
        raise FileNotFoundError(f"--data {data_dir}: dataset directory not found")
    train = MotionDataset.load(data_dir, config.data, "train")
    if len(train) < config.evaluator.batch_size:
        raise ValueError(f"dataset {data_dir} (train split): {len(train)} clips, fewer than "
                         f"evaluator.batch_size={config.evaluator.batch_size}")
    if len(train.window_indices) == 0:
        raise ValueError(f"dataset {data_dir} (train split): no clip of >= data.window_size="
                         f"{config.data.window_size} frames for the movement pre-training; "
                         f"{train.shortage()}")
    val = None
    if (data_dir / "val.txt").is_file():
        val = MotionDataset.load(data_dir, config.data, "val")
        val = val if len(val) >= 2 else None
    return train, val


def _match_eval_fn(model_def, val, vectorizer, mean, std, config: Config):
    """Validation R-precision (batches of min(B, clips), drop_last) and matching distance."""
    from tcat2m_jax.eval import metrics
    from tcat2m_jax.train.evaluator_step import embed_batch, evaluator_model_key

    ev = config.evaluator
    bs = min(ev.batch_size, len(val))
    batches = [match_batch(b, val, vectorizer, mean, std, max_text_len=ev.max_text_len)
               for b in val.iter_batches(bs, seed=EVAL_SEED, drop_last=True)]

    def reduce(outs) -> dict[str, float]:
        hits, dist, n = np.zeros(3), 0.0, 0
        for o in outs:
            text, motion = np.asarray(o["text"]), np.asarray(o["motion"])
            hits += metrics.r_precision(text, motion, top_k=3)
            dist += float(metrics.matching_score(text, motion))
            n += len(text)
        return {"top1": hits[0] / n, "top3": hits[2] / n, "matching_score": dist / n,
                "batch": float(bs)}

    return eval_hook(embed_batch, batches, model_def=model_def,
                     model_key=evaluator_model_key(config, vectorizer.dim), reduce=reduce)


def train_evaluator(config: Config, *, data_dir, workdir, progress: bool = True
                    ) -> dict[str, Any]:
    """Train (or resume) the evaluator in `workdir/evaluator/`; returns a JSON-able summary.

    One training at a time holds `W/evaluator/train.lock`; `final/` is written (atomically)
    only when both phases complete: an interrupted run returns the interrupted phase's summary
    (`interrupted`, `final_dir` None) and resumes from its checkpoints."""
    root = Path(workdir) / "evaluator"
    with stage_lock(root, enabled=jax.process_index() == 0):
        return _train_locked(config, Path(data_dir), Path(workdir), progress)


def _train_locked(config: Config, data_dir: Path, workdir: Path, progress: bool
                  ) -> dict[str, Any]:
    from tcat2m_jax.train.evaluator_step import (
        build_autoencoder,
        build_evaluator,
        evaluator_sizes,
        make_match_step,
        make_movement_step,
    )
    from tcat2m_jax.train.state import init_state

    ev = config.evaluator
    train, val = _load_splits(config, data_dir)
    root = workdir / "evaluator"
    check_or_write_config(root, config.to_dict(), may_differ=RESUMABLE,
                          defaults=config_defaults(), sections=EVALUATOR_SECTIONS)
    spec = word_vectors_spec(config)
    vectorizer = make_vectorizer(spec, dataset_words(train, *([val] if val else [])))
    mean, std = evaluator_stats(train)

    # Phase 1: the movement autoencoder on evaluator-normalised windows.
    ae = build_autoencoder(config, seed=ev.seed)
    ae_def, ae_state = init_state(ae, ev)
    window = ev.window_size

    def movement_batch(step: int) -> dict[str, np.ndarray]:
        b = train.vq_batch(ev.seed, step, ev.batch_size)["motion"][:, :window]
        raw = train.denormalize(b)
        return {"motion": ((raw - mean[None, None]) / std[None, None]).astype(np.float32)}

    ae_state, ae_summary = train_loop(state=ae_state, step_fn=make_movement_step(ae_def, config),
                                      batch_fn=movement_batch, workdir=root / "movement",
                                      options=_options(ev, ev.movement_steps, progress))
    if ae_summary["interrupted"]:
        return {**ae_summary, "phase": "movement", "workdir": str(workdir), "final_dir": None}
    pretrained = merge_model(ae_def, ae_state.params, ae_state.model_state).encoder

    # Phase 2: text and motion encoders, the movement encoder frozen.
    model = build_evaluator(config, vectorizer.dim, seed=ev.seed + 1)
    _copy_params(pretrained, model.movement_encoder)
    model_def, state = init_state(model, ev)

    def batch_fn(step: int) -> dict[str, np.ndarray]:
        b = train.text_motion_batch(ev.seed, step, ev.batch_size)
        return match_batch(b, train, vectorizer, mean, std, max_text_len=ev.max_text_len)

    eval_fn = None if val is None else _match_eval_fn(model_def, val, vectorizer, mean, std,
                                                      config)
    match_step = make_match_step(model_def, config, vectorizer.dim)
    state, summary = train_loop(state=state, step_fn=match_step, batch_fn=batch_fn,
                                workdir=root / "match", eval_fn=eval_fn,
                                options=_options(ev, ev.num_steps, progress))
    if summary["interrupted"]:
        return {**summary, "phase": "match", "workdir": str(workdir), "final_dir": None}
    final = export_evaluator(workdir, params=state.params, step=state.step, config=config,
                             sizes=evaluator_sizes(config, vectorizer.dim), mean=mean, std=std,
                             word_vectors=spec, data_dir=data_dir)
    summary.update({"workdir": str(workdir), "final_dir": str(final),
                    "movement": {k: ae_summary.get(k) for k in ("final_step", "train")},
                    "word_vectors": spec, "num_params": count_params(state.params),
                    "dataset": {"train_clips": len(train), "val_clips": len(val) if val else 0},
                    "identity": load_evaluator_run(workdir).identity})
    return summary


def _copy_params(source, target) -> None:
    from flax import nnx

    nnx.update(target, nnx.state(source, nnx.Param))
