"""Training the TCaS-VQ-VAE tokenizer: `train_vq(config, data_dir=, workdir=)`.

Run directory layout::

    W/config.json                 the run's Config (checked on resume)
    W/vq/checkpoints/<step>/      orbax checkpoints of the TrainState (last N kept)
    W/vq/metrics.jsonl            train/* every log_every steps, val/* every eval_every steps
    W/vq/tensorboard/             the same scalars as TensorBoard event files
    W/vq/final/                   the tokenizer alone (params, mean/std, codebooks) for
                                  inference and the transformer stages (`store.run_dir.load_vq`);
                                  written only when training completes (not when interrupted)
    W/vq/train.lock               held while training (`workdir_lock.py`)

Batches are a pure function of (seed, step) (`MotionDataset.vq_category_batch`), the step's keys
are `fold_in(key, step)`, so a run killed at any moment and restarted from its workdir ends with
the same parameters as an uninterrupted one (`train/loop.py`).

Validation (every eval_every steps): `eval_windows` fixed windows of the val split reconstructed
with nearest codes (no dropout, no Gumbel); MPJPE in mm of the joints recovered from the
de-normalised features (`recover_from_ric`), root-aligned per frame (`mpjpe_mm`) and global
(`mpjpe_global_mm`, includes the root trajectory drift); L1 per feature group (root, ric, rot,
vel, contacts) on normalised features; perplexity of the chosen codes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax

from tcat2m_jax.config import Config
from tcat2m_jax.nn.build import build_tokenizer
from tcat2m_jax.nn.model_state import ModelDef, count_params, split_model
from tcat2m_jax.store.final import starts_from_final
from tcat2m_jax.store.run_dir import (
    check_stage_config,
    export_vq,
    load_vq,
)
from tcat2m_jax.train.loop import options_from, train_loop
from tcat2m_jax.train.sharding import (
    check_batch_divisible,
    data_mesh,
    replicate,
    replicated,
    shard_batch,
)
from tcat2m_jax.train.step_builder import eval_hook
from tcat2m_jax.train.vq_step import init_vq_state, make_vq_step, vq_batch_metrics, vq_model_key
from tcat2m_jax.train.workdir_lock import stage_lock

EVAL_SEED = 1234  # the validation windows, fixed for the whole run


def _load_datasets(config: Config, data_dir: Path):
    from tcat2m_jax.data.dataset import MotionDataset

    train = MotionDataset.load(data_dir, config.data, "train")
    if len(train.window_indices) == 0:
        raise ValueError(f"dataset {data_dir} (train split): no clip has >= window_size="
                         f"{config.data.window_size} frames; {train.shortage()}")
    val = None
    if (data_dir / "val.txt").is_file():
        val = MotionDataset.load(data_dir, config.data, "val")
        if len(val.window_indices) == 0:
            val = None
    return train, val


def make_eval_fn(model_def: ModelDef, config: Config, dataset, *, mesh=None):
    """`eval_fn(state, step) -> dict` on fixed validation windows (see the module docstring)."""
    bs = config.vq_train.batch_size
    n_batches = max(1, -(-config.vq_train.eval_windows // bs))
    batches = [dataset.vq_batch(EVAL_SEED, i, bs)["motion"] for i in range(n_batches)]
    if mesh is not None:
        batches = [shard_batch(b, mesh) for b in batches]
    return eval_hook(vq_batch_metrics, batches, model_def=model_def,
                     model_key=vq_model_key(config), static={"joints_num": config.data.joints_num})


def train_vq(config: Config, *, data_dir: str | Path, workdir: str | Path,
             progress: bool = True, devices=None) -> dict[str, Any]:
    """Train (or resume) the tokenizer in `workdir`; returns a JSON-able summary.

    `devices` (default all) form the data-parallel mesh; `batch_size` must divide by their count.
    Interrupted (SIGINT/SIGTERM), the summary has `interrupted` and no `final/` is written.
    `WorkdirLockedError` when another process trains the tokenizer in `workdir`.
    """
    data_dir, workdir = Path(data_dir), Path(workdir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"--data {data_dir}: dataset directory not found")
    with stage_lock(workdir / "vq", enabled=jax.process_index() == 0):
        return _train_vq(config, data_dir, workdir, progress, devices)


def _train_vq(config: Config, data_dir: Path, workdir: Path, progress: bool, devices):
    train_ds, val_ds = _load_datasets(config, data_dir)
    check_stage_config(workdir, "vq", config)
    mesh = data_mesh(devices)
    tr, tcc = config.vq_train, config.tcc
    check_batch_divisible(tr.batch_size, mesh)

    model = build_tokenizer(config, mean=train_ds.mean, std=train_ds.std)
    model_def, state = init_vq_state(model, config)
    fine_tune = starts_from_final(workdir / "vq")
    if fine_tune:  # the exported (or imported) tokenizer, its codebooks and mean/std
        trained, codebooks = load_vq(workdir)
        _, params, model_state = split_model(trained)
        state = state._replace(params=params, model_state=model_state,
                               extras={"codebooks": codebooks})
    state = replicate(state, mesh)
    step_fn = make_vq_step(model_def, config, mesh=mesh)
    rep = replicated(mesh)

    def batch_fn(step: int) -> dict[str, jax.Array]:
        b = train_ds.vq_category_batch(tr.seed, step, tr.batch_size,
                                       cycle_length=tcc.cycle_length, layout=tcc.layout)
        return {"motion": shard_batch(b["motion"], mesh),
                "cycles": jax.device_put(b["cycles"], rep)}

    eval_fn = make_eval_fn(model_def, config, val_ds, mesh=mesh) if val_ds is not None else None

    def eval_before(state):  # the untrained model's validation error, once, for the summary
        return None if eval_fn is None else eval_fn(state, 0)

    stage = workdir / "vq"
    initial_eval = None
    if eval_fn is not None and not (stage / "checkpoints").exists():
        initial_eval = eval_before(state)
    state, summary = train_loop(state=state, step_fn=step_fn, batch_fn=batch_fn, workdir=stage,
                                options=options_from(tr, progress=progress), eval_fn=eval_fn)
    if not summary["interrupted"]:
        export_vq(workdir, params=state.params, model_state=state.model_state,
                  codebooks=state.extras["codebooks"], step=state.step, config=config)
    summary.update({
        "workdir": str(workdir), "fine_tuned": fine_tune,
        "final_dir": None if summary["interrupted"] else str(stage / "final"),
        "dataset": {"train_clips": len(train_ds), "val_clips": len(val_ds) if val_ds else 0},
        "devices": int(mesh.size),
        "num_params": count_params(state.params),
    })
    if initial_eval is not None:
        summary["eval_initial"] = initial_eval
    return summary
