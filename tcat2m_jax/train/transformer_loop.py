"""Training the text-to-token stages: `train_mask`, `train_res`, `train_length`.

All three run in the same run directory as the tokenizer, after `train_vq`::

    W/config.json                  the run's Config (checked on resume)
    W/vq/final/                    the frozen tokenizer (`store.run_dir.load_vq`)
    W/cache/text/                  pooled text features of every caption (TextFeatureCache)
    W/cache/tokens-<split>-*.npz   RVQ codes of every clip (`token_cache.py`)
    W/<stage>/checkpoints/         orbax checkpoints, exact resume (`train/loop.py`)
    W/<stage>/metrics.jsonl, tensorboard/
    W/<stage>/final/               the trained module alone, for `tcat2m_jax.load(W)`
                                   (`store/run_dir.py`); written only when the stage completes
    W/<stage>/best/                with `evaluator_run=`: the module at the lowest validation
                                   FID so far, and best.json (`train/best_checkpoint.py`)
    W/<stage>/train.lock           held while the stage trains (`workdir_lock.py`)

with <stage> = mask | res | length. The loop qualities are those of the tokenizer's: one jitted,
donated step, batches a pure function of (seed, step), checkpoints every N steps and on
SIGINT/SIGTERM, NaN guard, JSONL + TensorBoard logs, progress with ETA, data parallel over all
local devices (batch split over the `data` mesh axis). Validation: loss and token accuracy on
the val split (fixed masking keys).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax

from tcat2m_jax.config import Config
from tcat2m_jax.nn.build import build_stage_model
from tcat2m_jax.nn.model_state import count_params, split_model
from tcat2m_jax.store.final import starts_from_final
from tcat2m_jax.store.run_dir import (
    check_stage_config,
    export_stage,
    load_evaluator_run,
    load_stage,
    load_vq,
    text_encoder_for,
    vq_export_step,
)
from tcat2m_jax.train.loop import options_from, train_loop
from tcat2m_jax.train.sharding import check_batch_divisible, data_mesh, replicate, shard_batch
from tcat2m_jax.train.state import TrainState, init_state
from tcat2m_jax.train.step_builder import eval_hook
from tcat2m_jax.train.token_cache import TokenSet, cached_token_set
from tcat2m_jax.train.transformer_step import (
    make_transformer_step,
    transformer_batch_metrics,
    transformer_model_key,
    transformer_static,
)
from tcat2m_jax.train.workdir_lock import stage_lock

EVAL_SEED = 4321


def _token_sets(config: Config, data_dir: Path, workdir: Path, *, crops: bool = False
                ) -> tuple[TokenSet, TokenSet | None]:
    """The train and val token sets (val None when the split is missing or empty); the train
    set with its crops when `crops`."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.store.text_cache import TextFeatureCache

    if not data_dir.is_dir():
        raise FileNotFoundError(f"--data {data_dir}: dataset directory not found")
    vq_model, codebooks = load_vq(workdir)
    vq_identity = f"{workdir.resolve()}/vq/final@{vq_export_step(workdir)}"
    encoder = text_encoder_for(config)
    cache_dir = Path(config.text.cache_dir) if config.text.cache_dir else workdir / "cache" / "text"
    text_cache = TextFeatureCache(cache_dir, encoder, store_tokens=False)
    sets = []
    for split in ("train", "val"):
        if split == "val" and not (data_dir / "val.txt").is_file():
            sets.append(None)
            continue
        ds = MotionDataset.load(data_dir, config.data, split)
        if len(ds) == 0:
            if split == "train":
                raise ValueError(f"dataset {data_dir} (train split): no usable clips; "
                                 f"{ds.shortage()}")
            sets.append(None)
            continue
        sets.append(cached_token_set(workdir / "cache", split, ds, vq_model,
                                     codebooks.codebook, text_cache, vq_identity=vq_identity,
                                     crops=crops and split == "train"))
    return sets[0], sets[1]


def _train_stage(stage: str, config: Config, *, data_dir, workdir, progress: bool = True,
                 devices=None, evaluator_run=None) -> dict[str, Any]:
    data_dir, workdir = Path(data_dir), Path(workdir)
    if not (workdir / "vq" / "final").is_dir():
        raise FileNotFoundError(f"--workdir {workdir}: no trained tokenizer in {workdir}/vq/final;"
                                " run `tcat2m train-vq` with this --workdir first")
    with stage_lock(workdir / stage, enabled=jax.process_index() == 0):
        return _train_locked(stage, config, data_dir, workdir, progress, devices,
                             evaluator_run)


def _train_locked(stage: str, config: Config, data_dir: Path, workdir: Path, progress: bool,
                  devices, evaluator_run) -> dict[str, Any]:
    check_stage_config(workdir, stage, config)
    tr = config.stage_train(stage)
    mesh = data_mesh(devices)
    check_batch_divisible(tr.batch_size, mesh)
    train_set, val_set = _token_sets(config, data_dir, workdir, crops=tr.random_crop)

    text_dim = train_set.text.shape[1]
    model = build_stage_model(stage, config, text_dim, seed=tr.seed)
    model_def, state = init_state(model, tr)
    fine_tune = starts_from_final(workdir / stage)
    if fine_tune:  # the exported (or imported) module, a fresh optimizer
        _, params, model_state = split_model(load_stage(workdir, stage))
        state = state._replace(params=params, model_state=model_state)
    state = replicate(state, mesh)
    step_fn = make_transformer_step(model_def, stage, config, text_dim, mesh=mesh)
    if tr.length_buckets > 1:  # a bucket smaller than the batch fails now, not at step k
        train_set.batch(tr.seed, 0, tr.batch_size, length_buckets=tr.length_buckets)

    def batch_fn(step: int) -> dict[str, jax.Array]:
        return shard_batch(train_set.batch(tr.seed, step, tr.batch_size,
                                           random_crop=tr.random_crop,
                                           length_buckets=tr.length_buckets), mesh)

    eval_fn = None
    if val_set is not None:
        val_items = [(val_set.batch(EVAL_SEED, i, tr.batch_size), jax.random.key(EVAL_SEED + i))
                     for i in range(max(1, -(-len(val_set) // tr.batch_size)))]
        eval_fn = eval_hook(transformer_batch_metrics, val_items, model_def=model_def,
                            model_key=transformer_model_key(stage, config, text_dim),
                            static=transformer_static(stage, config))

    if evaluator_run is not None:
        eval_fn = _with_best_fid(stage, config, model_def, val_set, data_dir, workdir,
                                 evaluator_run, eval_fn, text_dim=text_dim)
    stage_dir = workdir / stage
    state, summary = train_loop(state=state, step_fn=step_fn, batch_fn=batch_fn,
                                workdir=stage_dir, options=options_from(tr, progress=progress),
                                eval_fn=eval_fn)
    if not summary["interrupted"]:
        _export(workdir, stage, state, config, text_dim=text_dim)
    summary.update({"stage": stage, "workdir": str(workdir), "fine_tuned": fine_tune,
                    "final_dir": None if summary["interrupted"] else str(stage_dir / "final"),
                    "dataset": {"train_clips": len(train_set),
                                "val_clips": 0 if val_set is None else len(val_set)},
                    "devices": int(mesh.size), "num_params": count_params(state.params)})
    return summary


def _with_best_fid(stage, config, model_def, val_set, data_dir, workdir, evaluator_run,
                   eval_fn, *, text_dim: int):
    """`eval_fn` plus the evaluator's validation FID, keeping `W/<stage>/best/`."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.train.best_checkpoint import fid_keeper

    if val_set is None:
        raise ValueError(f"--evaluator-run: the best checkpoint is chosen on the val split, and "
                         f"{data_dir} has no usable val split")
    if not hasattr(evaluator_run, "evaluator"):
        evaluator_run = load_evaluator_run(evaluator_run)
    keeper = fid_keeper(stage, config, model_def, val_set,
                        MotionDataset.load(data_dir, config.data, "val"), workdir, evaluator_run,
                        lambda state, path: _export(workdir, stage, state, config,
                                                    text_dim=text_dim, directory=path))
    return lambda state, step: {**eval_fn(state, step), **keeper(state, step)}


def train_mask(config: Config, *, data_dir, workdir, **kwargs) -> dict[str, Any]:
    """Train (or resume) the masked motion transformer in `workdir` (after `train_vq`)."""
    return _train_stage("mask", config, data_dir=data_dir, workdir=workdir, **kwargs)


def train_res(config: Config, *, data_dir, workdir, **kwargs) -> dict[str, Any]:
    """Train (or resume) the residual transformer in `workdir` (after `train_vq`)."""
    return _train_stage("res", config, data_dir=data_dir, workdir=workdir, **kwargs)


def train_length(config: Config, *, data_dir, workdir, **kwargs) -> dict[str, Any]:
    """Train (or resume) the length estimator in `workdir` (after `train_vq`)."""
    return _train_stage("length", config, data_dir=data_dir, workdir=workdir, **kwargs)


def _export(workdir: Path, stage: str, state: TrainState, config: Config, *,
            text_dim: int, directory: Path | None = None) -> Path:
    return export_stage(workdir, stage, params=state.params, model_state=state.model_state,
                        step=state.step, config=config, text_dim=text_dim, directory=directory)
