"""A module as a pure pytree and back: the plumbing every stage's training and loading share.

    model_def, params, model_state = split_model(module)
    module = merge_model(model_def, params, model_state, key)   # dropout streams from `key`
    count_params(params) -> int

`params` are the module's `nnx.Param` leaves (what an optimizer trains), `model_state` the other
variables (e.g. the dataset mean/std the tokenizer de-normalises with). The static structure
(`nnx.GraphDef`) and a template of the RNG streams are kept apart (`ModelDef`): a training step
reseeds every stream from its step key, so dropout masks are a function of (seed, step) and
need not be checkpointed.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx


class ModelDef(NamedTuple):
    """What rebuilds the model from a state: its graph and a template of its RNG streams."""

    graphdef: nnx.GraphDef
    rng_template: nnx.State


def split_model(model: nnx.Module) -> tuple[ModelDef, nnx.State, nnx.State]:
    """`(model_def, params, model_state)`: trained `nnx.Param`s, RNG streams, the rest."""
    graphdef, params, rngs, model_state = nnx.split(model, nnx.Param, nnx.RngState, ...)
    return ModelDef(graphdef, rngs), params, model_state


def reseeded(rng_template: nnx.State, key: jax.Array) -> nnx.State:
    """Every RNG stream of the template re-keyed by `fold_in(key, i)` (i = its leaf index)."""
    leaves, treedef = jax.tree.flatten(rng_template)
    out = []
    for i, leaf in enumerate(leaves):
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            out.append(jax.random.fold_in(key, i))
        else:  # the stream's counter
            out.append(jnp.zeros_like(leaf))
    return jax.tree.unflatten(treedef, out)


def merge_model(model_def: ModelDef, params: nnx.State, model_state: nnx.State,
                key: jax.Array | None = None) -> Any:
    """The module for `params`; dropout streams seeded from `key` (template keys if None)."""
    rngs = model_def.rng_template if key is None else reseeded(model_def.rng_template, key)
    return nnx.merge(model_def.graphdef, params, rngs, model_state)


def count_params(params: nnx.State) -> int:
    """Number of scalars in a parameter state."""
    return int(sum(x.size for x in jax.tree.leaves(params)))
