"""One step builder and one evaluation hook for every stage.

A stage supplies its objective, a pure function of the parameters:

    objective(params, state, batch, key, *, model_def, **static) -> (loss, (metrics, extras))

`key` is the step's key `fold_in(state.key, state.step)`; `metrics` a dict of scalars; `extras`
the new `state.extras` (e.g. the tokenizer's EMA codebooks; `state.extras` when unchanged).
`train_step` differentiates it, applies the optimizer of the stage's training config
(`train/optimizer.py`) and logs `loss`, the objective's metrics, `grad_norm` and `lr`.

`make_train_step` jits it once (the objective and its `static` settings static, the state
donated) and, with a mesh (`sharding.data_mesh()`), replicates the state and splits the batch
over the `data` axis. `static` holds every setting the objective reads (hashable: config
sections, numbers) and `model_key` what the module's graph is a function of (its config
sections and sizes); with the optimizer's settings, the mesh and the donation they are the key
of the compile cache: a second build with an equal key (a resumed run, another run of the same
model in the process) gets the compiled step back, whatever fields of its config the step does
not read (steps, logging) differ.

`eval_hook(batch_metrics, batches, model_def=, model_key=, static=)` is the evaluation every
stage hands the loop: `eval_fn(state, step) -> {name: float}`, the jitted `batch_metrics(state,
batch, index, *, model_def, **static)` over fixed batches (cached as the step is), reduced by
their mean (or by `reduce`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Hashable, Mapping, Sequence
from typing import Any

import jax
import numpy as np
import optax

from tcat2m_jax.nn.model_state import ModelDef
from tcat2m_jax.train.optimizer import make_optimizer, optimizer_settings
from tcat2m_jax.train.schedules import learning_rate_schedule
from tcat2m_jax.train.sharding import batch_sharded, replicated
from tcat2m_jax.train.state import TrainState

Static = tuple[tuple[str, Hashable], ...]
_COMPILED: dict[Hashable, Any] = {}


def train_step(state: TrainState, batch: Any, *, objective: Callable, model_def: ModelDef,
               train: Any, static: Static) -> tuple[TrainState, dict[str, jax.Array]]:
    """One update of `state` on `batch` (see the module docstring)."""
    key = jax.random.fold_in(jax.random.wrap_key_data(state.key), state.step)

    def loss_of(params):
        return objective(params, state, batch, key, model_def=model_def, **dict(static))

    (loss, (metrics, extras)), grads = jax.value_and_grad(loss_of, has_aux=True)(state.params)
    updates, opt_state = make_optimizer(train).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = {"loss": loss, **metrics, "grad_norm": optax.tree.norm(grads),
               "lr": learning_rate_schedule(train)(state.step)}
    new_state = state._replace(params=params, opt_state=opt_state, extras=extras,
                               step=state.step + 1)
    return new_state, metrics


def _mesh_key(mesh) -> Hashable:
    return None if mesh is None else (tuple(d.id for d in mesh.devices.flat), mesh.axis_names)


def make_train_step(objective: Callable, *, model_def: ModelDef, model_key: Hashable, train: Any,
                    static: Mapping[str, Hashable] | Static = (), mesh=None,
                    layout: Mapping[str, str] | None = None, donate: bool = True):
    """`step(state, batch) -> (state, metrics)`, jitted once (module docstring).

    `train`: the stage's training config (its optimizer fields). With `mesh`, the state is
    replicated and the batch split over the `data` axis along its first dimension: every array,
    or per key as `layout` says ("split" or "replicated", e.g. the tokenizer's `cycles`, which
    index the global batch)."""
    static = tuple(sorted(dict(static).items()))
    layout_key = None if layout is None else tuple(sorted(layout.items()))
    bad = [v for _, v in layout_key or () if v not in ("split", "replicated")]
    if bad:
        raise ValueError(f"layout: expected 'split' or 'replicated' per batch key, got {bad}")
    cache_key = ("train", objective, model_key, static, optimizer_settings(train),
                 _mesh_key(mesh), layout_key, donate)
    if cache_key in _COMPILED:
        return _COMPILED[cache_key]
    fn = functools.partial(train_step, objective=objective, model_def=model_def, train=train,
                           static=static)
    kwargs: dict[str, Any] = {"donate_argnums": (0,) if donate else ()}
    if mesh is not None:
        rep, split = replicated(mesh), batch_sharded(mesh)
        batch = split if layout is None else {
            k: rep if v == "replicated" else split for k, v in layout.items()}
        kwargs["in_shardings"] = (rep, batch)
        kwargs["out_shardings"] = (rep, rep)
    _COMPILED[cache_key] = jitted = jax.jit(fn, **kwargs)
    return jitted


def mean_of_batches(outs: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Each metric's mean over the batches."""
    return {k: float(np.mean([o[k] for o in outs])) for k in outs[0]}


def eval_hook(batch_metrics: Callable, batches: Sequence[Any], *, model_def: ModelDef,
              model_key: Hashable, static: Mapping[str, Hashable] | Static = (),
              reduce: Callable[[list], dict[str, float]] = mean_of_batches):
    """`eval_fn(state, step) -> dict` for the loop: `batch_metrics(state, batch, index, *,
    model_def, **static) -> {name: scalar}`, jitted once per (function, static) as the train
    step is, run over the fixed `batches` and reduced by `reduce` (default: each metric's
    mean over the batches)."""
    static = tuple(sorted(dict(static).items()))
    cache_key = ("eval", batch_metrics, model_key, static)
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = jax.jit(functools.partial(batch_metrics, model_def=model_def,
                                                         **dict(static)))
    jitted = _COMPILED[cache_key]

    def eval_fn(state: TrainState, step: int) -> dict[str, float]:
        outs = [jitted(state, b, np.int32(i)) for i, b in enumerate(batches)]
        return reduce(jax.device_get(outs))

    return eval_fn
