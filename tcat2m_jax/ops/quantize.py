"""Residual vector quantization with EMA codebooks (pure functions, no Flax).

docs/design.md section 3. Legend: M flattened vectors, D dims, K codes, Q quantizer layers.

- `nearest_code` / `gumbel_code`: code choice by squared L2 distance
  (`|z|^2 - 2 z.c + |c|^2`, first index on ties) or by Gumbel-max on `-distance / temperature`
  (noise from `kernels.random.gumbel`: under the cpu kernels a counter hash, the same
  distribution as `jax.random.gumbel`, cheaper on CPU, one draw per quantizer layer and step;
  measured in docs/performance.md, Per kernel).
- `straight_through(z, q) = z + stop_gradient(q - z)`: value `q`, gradient identity.
- `residual_quantize`: layer i quantizes the residual left by layers < i; `z_q` is the sum.
  `num_active` may be traced: layers >= num_active contribute nothing and get code -1
  (quantization dropout without recompiling).
- `codes_to_latent`: the inverse lookup (-1 = unused layer = zero vector).
- EMA codebooks as explicit state: `ema_init` builds an uninitialised `CodebookState`,
  `ema_update` is the pure update from what each layer saw, and `residual_quantize_ema` is the
  training-mode forward (first-batch initialisation, quantize, update) returning the new state.

Facts about the official code (MoMask `QuantizeEMAReset` / `ResidualVQ`, as used by
Giat995/TCA-T2M) come from the golden README, section "Quantizers":
the EMA step is `code_sum <- mu code_sum + (1-mu) onehot^T x`, `code_count <- mu code_count +
(1-mu) counts`, codes with `code_count >= 1` (after the update) take `code_sum / code_count`,
the others are reset to "random" encoder outputs, which there are the first K rows of the
flattened batch (tiled with N(0, 0.01/sqrt(D)) noise when the batch has fewer than K rows).
A fresh quantizer initialises its codebook from the first K rows of its first training batch
(`code_sum = codebook`, `code_count = 1`) and applies the EMA update in the same call.
The training forward uses the codebook *before* the update.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, Real

from tcat2m_jax.kernels.argmax import argmax_last
from tcat2m_jax.kernels.random import gumbel

ResetMode = Literal["first_rows", "random"]
_RESET_MODES = ("first_rows", "random")


class CodebookState(NamedTuple):
    """EMA codebooks of a residual quantizer (lives in the train state, never in nnx params).

    codebook [Q, K, D]; code_sum [Q, K, D]; code_count [Q, K]; initialized [Q] bool.
    """

    codebook: Float[Array, "Q K D"]
    code_sum: Float[Array, "Q K D"]
    code_count: Float[Array, "Q K"]
    initialized: Bool[Array, " Q"]


# ----------------------------------------------------------------------------- code choice


def squared_distances(z: Float[Array, "M D"], codebook: Float[Array, "K D"]) -> Float[Array, "M K"]:
    """`|z|^2 - 2 z.c + |c|^2` for every pair (the official expansion, same rounding order)."""
    z2 = jnp.sum(z * z, axis=-1, keepdims=True)
    c2 = jnp.sum(codebook * codebook, axis=-1)[None, :]
    return z2 - 2.0 * (z @ codebook.T) + c2


def _flat(z: jax.Array) -> tuple[jax.Array, tuple[int, ...]]:
    return z.reshape(-1, z.shape[-1]), z.shape[:-1]


def nearest_code(z: Float[Array, "*batch D"], codebook: Float[Array, "K D"]
                 ) -> Int[Array, "*batch"]:
    """Index of the nearest code by squared L2 (first index on ties)."""
    flat, lead = _flat(z)
    return argmax_last(-squared_distances(flat, codebook)).reshape(lead)


def gumbel_code(key: jax.Array, z: Float[Array, "*batch D"], codebook: Float[Array, "K D"], *,
                temperature: float) -> Int[Array, "*batch"]:
    """Gumbel-max draw from softmax(-distance / temperature); `temperature > 0`."""
    if not temperature > 0:
        raise ValueError(f"temperature: expected > 0 for Gumbel sampling, got {temperature!r}")
    flat, lead = _flat(z)
    logits = -squared_distances(flat, codebook) / temperature
    noisy = logits + gumbel(key, logits.shape, logits.dtype)
    return argmax_last(noisy).reshape(lead)


def choose_code(z: Float[Array, "*batch D"], codebook: Float[Array, "K D"], *,
                key: jax.Array | None = None, temperature: float = 0.0) -> Int[Array, "*batch"]:
    """Gumbel-max when a key and `temperature > 0` are given, else the nearest code."""
    if key is not None and temperature > 0:
        return gumbel_code(key, z, codebook, temperature=temperature)
    return nearest_code(z, codebook)


def straight_through(z: Float[Array, "*batch D"], q: Float[Array, "*batch D"]
                     ) -> Float[Array, "*batch D"]:
    """Value `q`, gradient identity w.r.t. `z` (the straight-through estimator)."""
    return z + jax.lax.stop_gradient(q - z)


def commitment_loss(z: Float[Array, "*batch D"], q: Float[Array, "*batch D"]) -> Float[Array, ""]:
    """mean((z - sg(q))^2) over all elements (official `commit_loss`)."""
    return jnp.mean(jnp.square(z - jax.lax.stop_gradient(q)))


def perplexity(counts: Float[Array, "*layers K"]) -> Float[Array, "*layers"]:
    """exp(entropy) of code usage frequencies: `exp(-sum p log(p + 1e-7))` (official formula)."""
    p = counts / jnp.maximum(jnp.sum(counts, axis=-1, keepdims=True), 1e-12)
    return jnp.exp(-jnp.sum(p * jnp.log(p + 1e-7), axis=-1))


def code_counts(codes: Int[Array, "*batch"], num_codes: int) -> Float[Array, " K"]:
    """How many vectors chose each code; negative codes (unused layer) count nowhere."""
    onehot = jax.nn.one_hot(codes.reshape(-1), num_codes, dtype=jnp.float32)
    return jnp.sum(onehot, axis=0)


def code_usage(counts: Float[Array, "*layers K"]) -> Float[Array, "*layers"]:
    """Fraction of the K codes chosen at least once (per layer for `[Q, K]` counts)."""
    return jnp.mean((counts > 0).astype(jnp.float32), axis=-1)


# ----------------------------------------------------------------------------- residual VQ


def _check_codebooks(z: jax.Array, codebooks: jax.Array) -> None:
    if codebooks.ndim != 3:
        raise ValueError(f"codebooks: expected [Q, K, D], got shape {tuple(codebooks.shape)}")
    if z.shape[-1] != codebooks.shape[-1]:
        raise ValueError(f"z: expected last dim D={codebooks.shape[-1]} (codebooks [Q, K, D]), "
                         f"got shape {tuple(z.shape)}")


def _num_active(num_active, q: int) -> jax.Array:
    if num_active is None:
        return jnp.asarray(q, jnp.int32)
    return jnp.asarray(num_active, jnp.int32)


def residual_quantize_with_aux(
    z: Float[Array, "*batch D"], codebooks: Float[Array, "Q K D"], *,
    num_active: int | Int[ArrayLike, ""] | None = None, key: jax.Array | None = None,
    temperature: float = 0.0, per_layer_straight_through: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
    """`residual_quantize` plus `aux`: per-layer inputs, codes vectors, losses, counts.

    aux: `layer_inputs [Q, *batch, D]` (the residual each layer saw), `layer_codes
    [Q, *batch, D]` (its chosen code vectors, zero when inactive), `residual [*batch, D]`
    (z minus the sum of active code vectors, i.e. the official in-place-mutated input),
    `layer_commit [Q]`, `code_counts [Q, K]`, `perplexity` (mean over active layers),
    `active [Q]` bool. `per_layer_straight_through`: see `_quantized_output`.
    """
    _check_codebooks(z, codebooks)
    q_layers, k_codes, _ = codebooks.shape
    n_active = _num_active(num_active, q_layers)
    keys = [None] * q_layers if key is None else list(jax.random.split(key, q_layers))
    residual = z
    q_sum = jnp.zeros_like(z)
    codes, inputs, chosen, commits, counts = [], [], [], [], []
    for i in range(q_layers):
        active = i < n_active
        idx = choose_code(residual, codebooks[i], key=keys[i], temperature=temperature)
        qi = jnp.where(active, codebooks[i][idx], 0.0)
        inputs.append(residual)
        chosen.append(qi)
        commits.append(jnp.where(active, commitment_loss(residual, qi), 0.0))
        idx = jnp.where(active, idx, -1)
        codes.append(idx)
        counts.append(code_counts(idx, k_codes))
        q_sum = q_sum + qi
        residual = residual - jax.lax.stop_gradient(qi)
    commits = jnp.stack(commits)
    counts = jnp.stack(counts)
    active_mask = jnp.arange(q_layers) < n_active
    denom = jnp.maximum(n_active, 1).astype(z.dtype)
    aux = {
        "layer_inputs": jnp.stack(inputs),
        "layer_codes": jnp.stack(chosen),
        "residual": residual,
        "layer_commit": commits,
        "code_counts": counts,
        "perplexity": jnp.sum(jnp.where(active_mask, perplexity(counts), 0.0)) / denom,
        "active": active_mask,
    }
    z_q = _quantized_output(z, q_sum, n_active, per_layer_straight_through)
    return z_q, jnp.stack(codes, axis=-1), jnp.sum(commits) / denom, aux


def _quantized_output(z, q_sum, n_active, per_layer: bool):
    """Straight-through output: gradient identity (paper), or, `per_layer=True`, `num_active`
    times identity, as the official code gets by summing one straight-through output per layer
    (each `r_i + sg(q_i - r_i)` with `r_i` differing from z only by detached terms)."""
    if per_layer:
        return straight_through(n_active.astype(z.dtype) * z, q_sum)
    return straight_through(z, q_sum)


def residual_quantize(
    z: Float[Array, "*batch D"], codebooks: Float[Array, "Q K D"], *,
    num_active: int | Int[ArrayLike, ""] | None = None, key: jax.Array | None = None,
    temperature: float = 0.0,
) -> tuple[Float[Array, "*batch D"], Int[Array, "*batch Q"], Float[Array, ""]]:
    """Quantize `z` with Q residual layers.

    Returns `(z_q [..., D], codes [..., Q], commit_loss)`: `z_q` is the straight-through sum of
    the active layers' code vectors, codes of layers >= num_active are -1, and commit_loss is
    the mean over active layers of mean((r_i - sg(q_i))^2). `num_active` (default Q) may be a
    traced int; `key` with `temperature > 0` draws codes by Gumbel-max instead of argmin.
    """
    z_q, codes, commit, _ = residual_quantize_with_aux(
        z, codebooks, num_active=num_active, key=key, temperature=temperature)
    return z_q, codes, commit


def codes_to_latent(codes: Int[Array, "*batch Qc"], codebooks: Float[Array, "Q K D"]
                    ) -> Float[Array, "*batch D"]:
    """Sum of the code vectors of each layer; code -1 (or a missing trailing layer) = zero."""
    q_layers = codebooks.shape[0]
    if codes.shape[-1] > q_layers:
        raise ValueError(f"codes: expected at most Q={q_layers} layers in the last axis, "
                         f"got shape {tuple(codes.shape)}")
    return jnp.sum(layer_vectors(codes, codebooks), axis=0)


def layer_vectors(codes: Int[Array, "*batch Qc"], codebooks: Float[Array, "Q K D"]
                  ) -> Float[Array, "Q *batch D"]:
    """Per-layer code vectors `[Q, ..., D]` (official `get_codes_from_indices`); -1 = zero."""
    q_layers = codebooks.shape[0]
    out = []
    for i in range(q_layers):
        if i < codes.shape[-1]:
            idx = codes[..., i]
            out.append(jnp.where((idx >= 0)[..., None], codebooks[i][jnp.maximum(idx, 0)], 0.0))
        else:
            out.append(jnp.zeros((*codes.shape[:-1], codebooks.shape[-1]), codebooks.dtype))
    return jnp.stack(out)


def sample_num_active(key: jax.Array, num_quantizers: int,
                      prob: float | Real[ArrayLike, ""]) -> Int[Array, ""]:
    """Quantization dropout: with probability `prob` keep only the first r+1 layers,
    r ~ U{0..Q-1}; otherwise all Q. Returns the number of active layers (int32 scalar).
    `prob` may be a traced scalar (a jitted caller's argument)."""
    k_drop, k_r = jax.random.split(key)
    r = jax.random.randint(k_r, (), 0, num_quantizers)
    return jnp.where(jax.random.uniform(k_drop) < prob, r + 1, num_quantizers).astype(jnp.int32)


# ----------------------------------------------------------------------------- EMA codebooks


def ema_init(num_quantizers: int, num_codes: int, dim: int, dtype=jnp.float32) -> CodebookState:
    """An uninitialised state; the first `residual_quantize_ema` call fills it from the batch."""
    return CodebookState(
        codebook=jnp.zeros((num_quantizers, num_codes, dim), dtype),
        code_sum=jnp.zeros((num_quantizers, num_codes, dim), dtype),
        code_count=jnp.zeros((num_quantizers, num_codes), dtype),
        initialized=jnp.zeros((num_quantizers,), bool),
    )


def ema_from_codebooks(codebooks: Float[Array, "Q K D"]) -> CodebookState:
    """State for imported codebooks (e.g. an official checkpoint, which stores only `codebook`).

    Marked uninitialised, as the official code does after `load_state_dict`: a later
    training-mode forward re-initialises from its batch. Set `initialized` to keep them."""
    q, k, _ = codebooks.shape
    return CodebookState(codebook=jnp.asarray(codebooks), code_sum=jnp.asarray(codebooks),
                         code_count=jnp.ones((q, k), codebooks.dtype),
                         initialized=jnp.zeros((q,), bool))


def _check_reset(reset: str) -> None:
    if reset not in _RESET_MODES:
        raise ValueError(f"reset: expected one of {_RESET_MODES}, got {reset!r}")


def candidate_rows(key: jax.Array | None, x: Float[Array, "M D"], num_codes: int, *,
                   reset: ResetMode = "first_rows") -> Float[Array, "K D"]:
    """K encoder outputs to (re)initialise codes from.

    "first_rows": the first K rows of `x` (official); "random": K rows drawn without
    replacement. When M < K, rows are tiled (with replacement for "random") and N(0, 0.01/sqrt(D))
    noise is added (official `_tile`), which needs `key`.
    """
    _check_reset(reset)
    m, d = x.shape
    if m >= num_codes:
        if reset == "first_rows":
            return x[:num_codes]
        if key is None:
            raise ValueError("key: required for reset='random'")
        return x[jax.random.choice(key, m, (num_codes,), replace=False)]
    if key is None:
        raise ValueError(f"key: required to tile {m} vectors into {num_codes} codes")
    k_pick, k_noise = jax.random.split(key)
    if reset == "first_rows":
        reps = -(-num_codes // m)
        rows = jnp.tile(x, (reps, 1))[:num_codes]
    else:
        rows = x[jax.random.choice(k_pick, m, (num_codes,), replace=True)]
    std = 0.01 / jnp.sqrt(jnp.asarray(d, x.dtype))
    return rows + std * jax.random.normal(k_noise, rows.shape, x.dtype)


def ema_update_layer(key: jax.Array | None, codebook: Float[Array, "K D"],
                     code_sum: Float[Array, "K D"], code_count: Float[Array, " K"],
                     x: Float[Array, "M D"], codes: Int[Array, " M"], *, decay: float = 0.99,
                     reset: ResetMode = "first_rows"):
    """One layer's EMA step from its inputs `x` and chosen `codes` -> (codebook, sum, count)."""
    k_codes = codebook.shape[0]
    onehot = jax.nn.one_hot(codes, k_codes, dtype=x.dtype)  # [M, K]
    new_sum = decay * code_sum + (1.0 - decay) * (onehot.T @ x)
    new_count = decay * code_count + (1.0 - decay) * jnp.sum(onehot, axis=0)
    used = (new_count >= 1.0)[:, None]
    updated = new_sum / jnp.where(used, new_count[:, None], 1.0)
    rand = candidate_rows(key, x, k_codes, reset=reset)
    return jnp.where(used, updated, rand), new_sum, new_count


def ema_update(key: jax.Array | None, state: CodebookState, layer_inputs: Float[Array, "Q M D"],
               codes: Int[Array, "M Q"], *, decay: float = 0.99,
               reset: ResetMode = "first_rows") -> CodebookState:
    """EMA step of every layer from the residual it saw (`layer_inputs`) and its codes.

    Layers whose codes are all -1 (dropped by quantization dropout) keep their state. Layers
    not yet initialised are first filled from their inputs (`candidate_rows`, count 1), then
    updated, as the official first training forward does.
    """
    _check_reset(reset)
    q_layers, k_codes, _ = state.codebook.shape
    keys = [None] * q_layers if key is None else list(jax.random.split(key, 2 * q_layers))
    books, sums, counts = [], [], []
    for i in range(q_layers):
        x, idx = layer_inputs[i], codes[:, i]
        k_init, k_reset = (None, None) if key is None else (keys[2 * i], keys[2 * i + 1])
        cb, cs, cc = _maybe_initialise(k_init, state, i, x, reset)
        new_cb, new_cs, new_cc = ema_update_layer(k_reset, cb, cs, cc, x, idx, decay=decay,
                                                  reset=reset)
        used_layer = jnp.any(idx >= 0)
        books.append(jnp.where(used_layer, new_cb, state.codebook[i]))
        sums.append(jnp.where(used_layer, new_cs, state.code_sum[i]))
        counts.append(jnp.where(used_layer, new_cc, state.code_count[i]))
    used_layers = jnp.any(codes >= 0, axis=tuple(range(codes.ndim - 1)))
    return CodebookState(codebook=jnp.stack(books), code_sum=jnp.stack(sums),
                         code_count=jnp.stack(counts),
                         initialized=state.initialized | used_layers)


def _maybe_initialise(key, state: CodebookState, i: int, x: jax.Array, reset: ResetMode):
    k_codes = state.codebook.shape[1]
    init_rows = candidate_rows(key, x, k_codes, reset=reset)
    done = state.initialized[i]
    cb = jnp.where(done, state.codebook[i], init_rows)
    cs = jnp.where(done, state.code_sum[i], init_rows)
    cc = jnp.where(done, state.code_count[i], jnp.ones_like(state.code_count[i]))
    return cb, cs, cc


def residual_quantize_ema(
    key: jax.Array | None, state: CodebookState, z: Float[Array, "*batch D"], *,
    num_active: int | Int[ArrayLike, ""] | None = None, temperature: float = 0.0,
    decay: float = 0.99, reset: ResetMode = "first_rows", per_layer_straight_through: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array, CodebookState, dict[str, jax.Array]]:
    """Training-mode residual quantization: returns `(z_q, codes, commit_loss, new_state, aux)`.

    Per layer: a not-yet-initialised codebook is first filled from the layer's input, codes are
    chosen (Gumbel-max with `temperature > 0` and a key), then the EMA update is applied; the
    outputs use the codebook before the update. `aux` as in `residual_quantize_with_aux`.
    The same `key` and inputs give the same result.
    """
    _check_reset(reset)
    _check_codebooks(z, state.codebook)
    q_layers, k_codes, d = state.codebook.shape
    flat, lead = _flat(z)
    n_active = _num_active(num_active, q_layers)
    keys = ([None] * (3 * q_layers) if key is None
            else list(jax.random.split(key, 3 * q_layers)))
    residual = flat
    q_sum = jnp.zeros_like(flat)
    out = {name: [] for name in ("codes", "inputs", "chosen", "commit", "counts", "used",
                                 "book", "sum", "count")}
    for i in range(q_layers):
        k_init, k_code, k_reset = keys[3 * i:3 * i + 3]
        active = i < n_active
        cb, cs, cc = _maybe_initialise(k_init, state, i, residual, reset)
        idx = choose_code(residual, cb, key=k_code, temperature=temperature)
        qi = jnp.where(active, cb[idx], 0.0)
        new_cb, new_cs, new_cc = ema_update_layer(k_reset, cb, cs, cc, residual, idx,
                                                  decay=decay, reset=reset)
        idx = jnp.where(active, idx, -1)
        out["codes"].append(idx)
        out["inputs"].append(residual)
        out["chosen"].append(qi)
        out["commit"].append(jnp.where(active, commitment_loss(residual, qi), 0.0))
        out["counts"].append(code_counts(idx, k_codes))
        out["used"].append(cb)
        # Dropped layers keep their state (initialised or not).
        out["book"].append(jnp.where(active, new_cb, state.codebook[i]))
        out["sum"].append(jnp.where(active, new_cs, state.code_sum[i]))
        out["count"].append(jnp.where(active, new_cc, state.code_count[i]))
        q_sum = q_sum + qi
        residual = residual - jax.lax.stop_gradient(qi)
    active_mask = jnp.arange(q_layers) < n_active
    new_state = CodebookState(codebook=jnp.stack(out["book"]), code_sum=jnp.stack(out["sum"]),
                              code_count=jnp.stack(out["count"]),
                              initialized=state.initialized | active_mask)
    denom = jnp.maximum(n_active, 1).astype(z.dtype)
    counts = jnp.stack(out["counts"])
    aux = {
        "layer_inputs": jnp.stack(out["inputs"]).reshape(q_layers, *lead, d),
        "layer_codes": jnp.stack(out["chosen"]).reshape(q_layers, *lead, d),
        "residual": residual.reshape(*lead, d),
        "layer_commit": jnp.stack(out["commit"]),
        "code_counts": counts,
        "perplexity": jnp.sum(jnp.where(active_mask, perplexity(counts), 0.0)) / denom,
        "active": active_mask,
        "codebooks_used": jnp.stack(out["used"]),
    }
    z_q = _quantized_output(flat, q_sum, n_active, per_layer_straight_through).reshape(*lead, d)
    codes = jnp.stack(out["codes"], axis=-1).reshape(*lead, q_layers)
    return z_q, codes, jnp.sum(aux["layer_commit"]) / denom, new_state, aux
