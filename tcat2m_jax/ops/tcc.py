"""Temporal cycle-consistency (TCC) loss as pure JAX functions (docs/design.md sections 4 and 6).

A cycle u -> v (-> w ...) -> u starts from steps of u, replaces each by its soft nearest neighbour
in v (softmax of similarities, divided by the embedding size D and the temperature), hops on,
and finally scores the start sequence's steps against the last soft neighbour. Those cycle-back
logits give the loss (`tcc_terms.step_terms`): classification, or regression of the index.

Three formulations of the same loss, chosen by `alignment_loss(method=...)`:

* ``"direct"``: forms every soft neighbour [N, D] (the official code's formulation). Per
  L-cycle L similarity and L - 1 soft-neighbour contractions of 2 N^2 D FLOPs each:
  (2 L - 1) 2 N^2 D forward (6 N^2 D for L = 2); memory O(P N D).
* ``"gram"``: every similarity a cycle needs is a function of the Gram matrix of the batch's
  steps, G = X X^T ([B N, B N]), and of the soft-alignment weights. For l2,
  ||v~_k - u_j||^2 = (a_k G_vv a_k^T) - 2 (a G_vu)_kj + ||u_j||^2 with a the weights over v's
  steps; for cosine only the middle term. After the first hop a soft neighbour is a convex
  combination of the rows of one sequence, so it stays a weight vector over that sequence's
  steps and every hop is `weights @ Gram block`: 4 N^3 per hop after the first, per cycle,
  independent of D. The Gram is one 2 (B N)^2 D matmul (its backward one more, through a
  symmetric custom JVP); blocks are gathered per cycle. Memory: [B, B, N, N] + O(P N^2).
* ``"pairs"`` (2-cycles, every start step): the Gram formulation evaluated densely for all
  B^2 ordered pairs without gathers, then weighted by how often each pair occurs in `cycles`.
  For the official all-pairs batch this is 2 (B N)^2 D + 4 B^2 N^3 forward instead of
  6 B^2 N^2 D, as one large matmul instead of thousands of small ones.
``"auto"`` (`_resolve_method`): "pairs" for 2-cycles without `starts` when 4 P >= B^2 (e.g. the
official all-pairs layout); else "direct" when P L <= 2 B (sparse cycles, each sequence in about
L of them, as the category sampler builds: the paper's layout); else "gram". All are exact
rewritings of each other (the tests compare them in float64 to 1e-12). Measured
(`benchmarks/tcc_cost.py`, docs/performance.md): "pairs" 11-19x the official all-pairs loss;
"direct" the faster for category pairs (B = 256); "gram" 7.8x "direct" for 2048 random
3-cycles of B = 64 and 1.15x at 256 (the "cycles3" rows).

Cost growth, forward + backward ~ 3x forward (matmul FLOPs; `benchmarks/tcc_cost.py` counts
them): pairs ~ 4 (B N)^2 D + 12 B^2 N^3; gram ~ 4 (B N)^2 D + 12 P (L - 1) N^3; direct ~
3 (2 L - 1) 2 P N^2 D. Memory of pairs/gram ~ 4 B^2 N^2 bytes (f32) for the Gram (67 MB at
B = 256, N = 16) plus per-cycle buffers of P N^2 (chunk with `chunk_size` to cap them); direct
O(P N D).

Official code semantics (`tests/fixtures/golden/README.md`, section "TCC"): l2 similarity as
|a|^2 + |b|^2 - 2 a.b clamped at >= 0 (the stochastic path does not clamp; the clamp only acts
where the squared distance is ~0); `cosine` is the raw dot product (L2-normalise the embeddings
with `normalize_embeddings=True` to make it a cosine). The official all-pairs batch is
`alignment_loss(embs, all_ordered_pairs(B))`; its stochastic path is
`alignment_loss(embs, official_stochastic_cycles(P, L), starts=n_idx)`; its layout (the
encoder's channel axis used as the time axis) is `steps_major(z, time_axis=1)` on a
(B, C, T) tensor, the paper's is `time_axis=2`.

Reduction: the mean of the per-step losses over all valid start steps of all cycles (with equal
lengths and no mask, the official mean over the B (B - 1) N rows).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Literal, NamedTuple, get_args

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from tcat2m_jax.config.tcc import Similarity, TCCLoss, check_similarity, loss_params
from tcat2m_jax.ops.tcc_terms import step_terms

Method = Literal["auto", "pairs", "gram", "direct"]

__all__ = [
    "all_ordered_pairs", "alignment_loss", "batch_gram", "cycle_logits", "cycle_loss",
    "official_stochastic_cycles", "sample_cycles", "sample_starts", "scaled_similarity",
    "steps_major", "stochastic_alignment_loss", "TCCLoss",
]


# ----------------------------------------------------------------------------- cycles / layout

def all_ordered_pairs(batch_size: int) -> np.ndarray:
    """All ordered pairs (i, j), i != j, row-major (i outer, j inner), as the official batch.

    Returns int32 ``[B*(B-1), 2]``; usable directly as `alignment_loss` cycles (L = 2).
    """
    if not isinstance(batch_size, (int, np.integer)) or batch_size < 2:
        raise ValueError(f"batch_size: expected an int >= 2, got {batch_size!r}")
    i, j = np.meshgrid(np.arange(batch_size), np.arange(batch_size), indexing="ij")
    keep = i != j
    return np.stack([i[keep], j[keep]], axis=-1).astype(np.int32)


def official_stochastic_cycles(num_cycles: int, cycle_length: int) -> np.ndarray:
    """The cycles the official stochastic path builds: every row is [0, 1, ..., L-1].

    Its `gen_cycles` shuffles rows of a matrix whose rows are all `arange(B)`, so only the
    first `cycle_length` sequences of the batch are used (golden README, "Stochastic path").
    Returns int32 ``[P, L]``.
    """
    if num_cycles < 1 or cycle_length < 2:
        raise ValueError(f"num_cycles >= 1 and cycle_length >= 2 expected, got "
                         f"num_cycles={num_cycles}, cycle_length={cycle_length}")
    return np.tile(np.arange(cycle_length, dtype=np.int32), (num_cycles, 1))


def sample_cycles(key: PRNGKeyArray, batch_size: int, *, num_cycles: int,
                  cycle_length: int = 2) -> Int[Array, "P L"]:
    """`num_cycles` random cycles of `cycle_length` distinct sequences of a batch.

    Each row is the first L entries of an independent uniform permutation of ``range(B)``
    (what the TCC reference's `gen_cycles` intends). Returns int32 ``[P, L]``.
    """
    if not 2 <= cycle_length <= batch_size:
        raise ValueError(f"cycle_length: expected 2 <= cycle_length <= batch_size="
                         f"{batch_size}, got {cycle_length}")
    if num_cycles < 1:
        raise ValueError(f"num_cycles: expected >= 1, got {num_cycles}")
    u = jax.random.uniform(key, (num_cycles, batch_size))
    return jnp.argsort(u, axis=-1)[:, :cycle_length].astype(jnp.int32)


def sample_starts(key: PRNGKeyArray, mask: Bool[Array, "P N"]) -> Int[Array, " P"]:
    """One start step per row, uniform over the row's valid steps. Returns int32 ``[P]``."""
    logits = jnp.where(mask, 0.0, -jnp.inf)
    return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)


def steps_major(x: Float[Array, "B A1 A2"], *, time_axis: Literal[1, 2] = 1
                ) -> Float[Array, "B N D"]:
    """Put the aligned ("time") axis second: returns ``[B, N, D]``.

    The official code calls its loss on the encoder output (B, C, T) and treats axis 1 as time,
    so it aligns the C channels with T as the embedding (docs/design.md 6.1): `time_axis=1`. The
    paper aligns the T latent steps of a (B, C, T) tensor: `time_axis=2`.
    """
    if x.ndim != 3:
        raise ValueError(f"embs: expected a 3-D [B, N, D] array, got shape {x.shape}")
    if time_axis == 1:
        return x
    if time_axis == 2:
        return jnp.swapaxes(x, 1, 2)
    raise ValueError(f"time_axis: expected 1 or 2, got {time_axis!r}")


# ----------------------------------------------------------------------------- similarities

def _normalize(x: Float[Array, "*s D"]) -> Float[Array, "*s D"]:
    # As torch.nn.functional.normalize (eps 1e-12), which the official code uses.
    norm = jnp.sqrt(jnp.sum(x * x, axis=-1, keepdims=True))
    return x / jnp.maximum(norm, 1e-12)


def _scale(sim: Float[Array, "R M"], dim: int, temperature: float) -> Float[Array, "R M"]:
    return sim / dim / temperature


def _from_gram(qq: Float[Array, " R"], qc: Float[Array, "R M"], cc: Float[Array, " M"], *,
               similarity: Similarity, dim: int, temperature: float) -> Float[Array, "R M"]:
    """Scaled similarity from |q|^2, q.c and |c|^2 (l2: minus the clamped squared distance)."""
    if similarity == "l2":
        sim = -jnp.maximum(qq[:, None] + cc[None, :] - 2.0 * qc, 0.0)
    else:
        sim = qc
    return _scale(sim, dim, temperature)


def scaled_similarity(q: Float[Array, "R D"], c: Float[Array, "M D"], *,
                      similarity: Similarity = "l2", temperature: float = 0.1
                      ) -> Float[Array, "R M"]:
    """Similarity of every row of `q` to every row of `c`, divided by D and the temperature.

    l2: -max(|q|^2 + |c|^2 - 2 q.c, 0); cosine: q.c (the official definitions).
    """
    check_similarity(similarity)
    return _from_gram(jnp.sum(q * q, -1), q @ c.T, jnp.sum(c * c, -1), similarity=similarity,
                      dim=q.shape[-1], temperature=temperature)


def _masked_softmax(logits: Float[Array, "R M"], mask: Bool[Array, " M"] | None
                    ) -> Float[Array, "R M"]:
    if mask is None:
        return jax.nn.softmax(logits, axis=-1)
    return jax.nn.softmax(jnp.where(mask[None, :], logits, -jnp.inf), axis=-1)


# ----------------------------------------------------------------------------- one cycle

def _direct_logits(seqs: Sequence[Float[Array, "_ D"]], masks: Sequence[Bool[Array, " _"] | None],
                   starts: Int[Array, " R"], *, similarity: Similarity, temperature: float
                   ) -> Float[Array, "R _"]:
    """Cycle-back logits forming every soft neighbour (official formulation).

    The sequences of a cycle may differ in length (unpadded ones), hence `_` for their steps
    (the logits are over seqs[0]'s); masks are None without padding."""
    query = seqs[0][starts]
    hops = list(range(1, len(seqs))) + [0]
    for h, b in enumerate(hops):
        sim = scaled_similarity(query, seqs[b], similarity=similarity, temperature=temperature)
        if h == len(hops) - 1:
            return sim
        query = _masked_softmax(sim, masks[b]) @ seqs[b]
    raise AssertionError("unreachable")


def _gram_logits(cross: Sequence[Float[Array, "_ _"]], selfg: Sequence[Float[Array, "_ _"] | None],
                 sq: Sequence[Float[Array, " _"]], masks: Sequence[Bool[Array, " _"] | None],
                 starts: Int[Array, " R"], *, similarity: Similarity, temperature: float,
                 dim: int) -> Float[Array, "R _"]:
    """Cycle-back logits from Gram blocks only; soft neighbours stay weights over steps.

    `_`: the sequences of a cycle may differ in length; masks are None without padding.

    For a cycle through sequences c_0, ..., c_{L-1} (L = len(cross)): cross[h] =
    X_{c_h} X_{c_{h+1 mod L}}^T, selfg[h] = X_{c_h} X_{c_h}^T (used for h >= 1 and l2 only),
    sq[h] = squared norms of c_h's steps. A hop from weights a over c_h's steps to c_{h+1}:
    a.x = a @ cross[h], |a x|^2 = diag(a selfg[h] a^T).
    """
    length = len(cross)
    kw = dict(similarity=similarity, dim=dim, temperature=temperature)
    sim = _from_gram(sq[0][starts], cross[0][starts], sq[1 % length], **kw)
    for h in range(1, length):
        weights = _masked_softmax(sim, masks[h])
        qc = weights @ cross[h]
        nxt = (h + 1) % length
        if similarity == "l2":
            qq = jnp.sum((weights @ selfg[h]) * weights, axis=-1)
            sim = _from_gram(qq, qc, sq[nxt], **kw)
        else:
            sim = _scale(qc, dim, temperature)
    return sim


@jax.custom_jvp
def _self_gram(x: Float[Array, "M D"]) -> Float[Array, "M M"]:
    """X X^T whose backward pass is one matmul, (g + g^T) X, instead of two."""
    return x @ x.T


@_self_gram.defjvp
def _self_gram_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    t = dx @ x.T
    return x @ x.T, t + t.T


def batch_gram(x: Float[Array, "B N D"]) -> Float[Array, "B B N N"]:
    """Gram blocks of all steps of a batch: out[a, b] = X_a X_b^T, one [B N, B N] matmul."""
    b, n, d = x.shape
    return _self_gram(x.reshape(b * n, d)).reshape(b, n, b, n).transpose(0, 2, 1, 3)


# ----------------------------------------------------------------------------- public losses

def cycle_logits(
    u: Float[Array, "N D"],
    v: Float[Array, "M D"],
    params: TCCLoss | None = None,
    *,
    via: Sequence[Float[Array, "K D"]] = (),
    u_mask: Bool[Array, " N"] | None = None,
    v_mask: Bool[Array, " M"] | None = None,
    via_masks: Sequence[Bool[Array, " K"]] | None = None,
    **changes,
) -> Float[Array, "N N"]:
    """Cycle-back logits of u -> v (-> via[0] -> ...) -> u, one row per step of u.

    Row i holds the scaled similarities of the final soft neighbour of u_i to every step of u
    (masked steps of u are not yet excluded: `cycle_loss` does that). `params` (default
    `TCCLoss()`; `changes`: fields of it replaced) sets similarity, temperature and
    normalize_embeddings.
    """
    params = loss_params(params, changes)
    seqs = [u, v, *via]
    for name, s in zip(["u", "v"] + [f"via[{k}]" for k in range(len(via))], seqs, strict=True):
        if s.ndim != 2 or s.shape[-1] != u.shape[-1]:
            raise ValueError(f"{name}: expected [steps, {u.shape[-1]}], got shape {s.shape}")
    masks = _default_masks(seqs, [u_mask, v_mask, *(via_masks or [None] * len(via))])
    if params.normalize_embeddings:
        seqs = [_normalize(s) for s in seqs]
    return _direct_logits(seqs, masks, jnp.arange(u.shape[0]), similarity=params.similarity,
                          temperature=params.temperature)


def _default_masks(seqs, masks):
    if len(masks) != len(seqs):
        raise ValueError(f"via_masks: expected {len(seqs) - 2} masks, got {len(masks) - 2}")
    out = []
    for s, m in zip(seqs, masks, strict=True):
        if m is None:
            out.append(jnp.ones(s.shape[0], bool))
        elif m.shape != (s.shape[0],):
            raise ValueError(f"mask: expected shape ({s.shape[0]},), got {m.shape}")
        else:
            out.append(m.astype(bool))
    return out


def cycle_loss(
    u: Float[Array, "N D"],
    v: Float[Array, "M D"],
    params: TCCLoss | None = None,
    *,
    u_mask: Bool[Array, " N"] | None = None,
    v_mask: Bool[Array, " M"] | None = None,
    via: Sequence[Float[Array, "K D"]] = (),
    via_masks: Sequence[Bool[Array, " K"]] | None = None,
    **changes,
) -> Float[Array, ""]:
    """TCC loss of one cycle u -> v (-> via ...) -> u: mean over the valid steps of u.

    `params`: the loss's hyper-parameters (default `TCCLoss()`; `changes`: fields of it
    replaced, e.g. `loss_type="classification"`). Masked steps are never matched (probability
    0 in every softmax) nor counted.
    """
    params = loss_params(params, changes)
    logits = cycle_logits(u, v, params, via=via, u_mask=u_mask, v_mask=v_mask,
                          via_masks=via_masks)
    um = _default_masks([u], [u_mask])[0]
    terms = step_terms(logits, jnp.arange(u.shape[0]), um, **params.terms_kwargs())
    w = um.astype(terms.dtype)
    return jnp.sum(jnp.where(um, terms, 0.0)) / jnp.sum(w)


def _resolve_method(method: str, batch_size: int, cycles_shape: tuple[int, int],
                    has_starts: bool) -> str:
    """The formulation `method` names; "auto" as the module docstring says."""
    if method not in get_args(Method):
        raise ValueError(f"method: expected one of {get_args(Method)}, got {method!r}")
    p, length = cycles_shape
    if method == "pairs" and (length != 2 or has_starts):
        raise ValueError("method='pairs' needs 2-cycles ([P, 2] cycles) and starts=None, got "
                         f"cycles of shape {cycles_shape}, starts given: {has_starts}")
    if method != "auto":
        return method
    if length == 2 and not has_starts and 4 * p >= batch_size * batch_size:
        return "pairs"
    if p * length <= 2 * batch_size:
        # Sparse cycles (each sequence in about L of them, as the category sampler builds):
        # nothing to share through a Gram matrix; the direct form is the faster one at the
        # paper's batch (benchmarks/tcc_cost.py, "category" rows).
        return "direct"
    return "gram"


def _map(fn, xs, chunk: int | None, total: int):
    """vmap `fn` over the leading axis, or lax.map it `chunk` at a time with remat per chunk."""
    if chunk is None or chunk >= total:
        return jax.vmap(fn)(*xs)
    return jax.lax.map(jax.checkpoint(lambda a: fn(*a)), xs, batch_size=chunk)


class _Batch(NamedTuple):
    """A checked alignment batch: steps x [B, N, D] (normalised if asked), their squared norms
    sq [B, N], the valid steps mask [B, N] (`masked` False: all valid, no masking ops)."""

    x: Array
    sq: Array
    mask: Array
    masked: bool


def _batch(embs, cycles, mask, starts, chunk_size, time_axis, params: TCCLoss):
    embs = steps_major(embs, time_axis=time_axis)
    b, n, _ = embs.shape
    cycles = jnp.asarray(cycles)
    if cycles.ndim != 2 or cycles.shape[1] < 2 or not jnp.issubdtype(cycles.dtype, jnp.integer):
        raise ValueError(f"cycles: expected an integer [P, L] array with L >= 2, got "
                         f"{cycles.dtype} {cycles.shape}")
    p = cycles.shape[0]
    # Without a mask nothing is masked: the masking ops are left out of the program entirely.
    masked = mask is not None
    if not masked:
        mask = jnp.ones((b, n), bool)
    elif mask.shape != (b, n):
        raise ValueError(f"mask: expected shape {(b, n)} (batch, steps), got {mask.shape}")
    if starts is not None and starts.shape != (p,):
        raise ValueError(f"starts: expected shape ({p},) (one start step per cycle), "
                         f"got {starts.shape}")
    if chunk_size is not None and chunk_size < 1:
        raise ValueError(f"chunk_size: expected None or >= 1, got {chunk_size!r}")
    x = _normalize(embs) if params.normalize_embeddings else embs
    return _Batch(x, jnp.sum(x * x, axis=-1), mask.astype(bool), masked), cycles


def alignment_loss(
    embs: Float[Array, "B N D"],
    cycles: Int[ArrayLike, "P L"],
    params: TCCLoss | None = None,
    *,
    mask: Bool[Array, "B N"] | None = None,
    starts: Int[Array, " P"] | None = None,
    time_axis: Literal[1, 2] = 1,
    method: Method = "auto",
    chunk_size: int | None = None,
    label_dtype: DTypeLike | None = None,
    **changes,
) -> Float[Array, ""]:
    """Mean TCC loss of P cycles over a batch; cycle p visits sequences ``cycles[p, 0..L-1]``.

    `embs` is ``[B, N, D]`` (time on `time_axis`, see `steps_major`); `mask` ``[B, N]`` marks
    valid steps (every sequence needs at least one). Every valid step of ``cycles[p, 0]``
    starts a cycle, or only ``starts[p]`` when `starts` ``[P]`` is given (the stochastic path:
    one start step per cycle). Returns the mean of the per-step losses over all counted start
    steps. `params`: the loss's hyper-parameters (default `TCCLoss()`, e.g. a `TCCConfig`;
    `changes`: fields of it replaced). `method` picks the formulation (module docstring);
    `chunk_size` evaluates the cycles (for "pairs": ~chunk_size pairs, whole rows of B) a chunk
    at a time with `lax.map`, each chunk rematerialised in the backward pass, to bound memory.
    `label_dtype`: see `tcc_terms.step_terms` (`jnp.float32` reproduces the official float64
    numbers).
    """
    params = loss_params(params, changes)
    batch, cycles = _batch(embs, cycles, mask, starts, chunk_size, time_axis, params)
    b = batch.x.shape[0]
    method = _resolve_method(method, b, cycles.shape, starts is not None)
    terms = functools.partial(step_terms, **params.terms_kwargs(), label_dtype=label_dtype)
    if method == "pairs":
        return _pairs_loss(batch, cycles, terms, params, chunk_size)
    logits = _CYCLE_LOGITS[method](batch, cycles.shape[1], params)
    return _cycles_loss(batch, cycles, starts, logits, terms, chunk_size)


# ----------------------------------------------------------------------------- formulations

def _pairs_loss(batch: _Batch, cycles, terms, params: TCCLoss, chunk_size):
    """The "pairs" formulation: the Gram formulation for all B^2 ordered pairs, weighted by
    how often `cycles` holds each."""
    x, sq, mask, masked = batch
    b, n, d = x.shape
    similarity, temperature = params.similarity, params.temperature
    steps = jnp.arange(n)
    gram = batch_gram(x)  # [B, B, N, N]
    selfg = jnp.einsum("and,amd->anm", x, x)  # [B, N, N]
    row_terms = jax.vmap(lambda lg, m: terms(lg, steps, m), in_axes=(0, None))

    def row(g_i, sq_i, m_i):
        """Pairs (i, j), j = 0..B-1, written on [B, N, N] arrays (explicit j axis, no
        gathers): g_i[j] = X_i X_j^T. Same math as `_gram_logits` for L = 2."""
        s1 = g_i if similarity == "cosine" else -jnp.maximum(
            sq_i[None, :, None] + sq[:, None, :] - 2.0 * g_i, 0.0)
        s1 = s1 / d / temperature
        if masked:
            s1 = jnp.where(mask[:, None, :], s1, -jnp.inf)
        w = jax.nn.softmax(s1, axis=-1)  # [j, a, b]: weights of u_i[a] over v_j's steps
        qc = jnp.einsum("jab,jkb->jak", w, g_i)  # (w X_j) . X_i[k]
        if similarity == "cosine":
            s2 = qc
        else:
            qq = jnp.sum(jnp.einsum("jab,jbc->jac", w, selfg) * w, axis=-1)  # |w X_j|^2
            s2 = -jnp.maximum(qq[..., None] + sq_i[None, None, :] - 2.0 * qc, 0.0)
        per_step = row_terms(s2 / d / temperature, m_i if masked else None)  # [j, a]
        if not masked:
            return jnp.sum(per_step, -1), jnp.full(per_step.shape[:1], n, per_step.dtype)
        valid = m_i.astype(per_step.dtype)
        return (jnp.sum(jnp.where(m_i[None, :], per_step, 0.0), -1),
                jnp.broadcast_to(jnp.sum(valid), per_step.shape[:1]))

    rows = None if chunk_size is None else max(1, chunk_size // b)
    sums, counts = _map(row, (gram, sq, mask), rows, b)  # [B, B] each
    weight = jnp.zeros((b, b), sums.dtype).at[cycles[:, 0], cycles[:, 1]].add(1.0)
    return jnp.sum(jnp.where(weight > 0, sums * weight, 0.0)) / jnp.sum(counts * weight)


def _cycles_loss(batch: _Batch, cycles, starts, logits_fn, terms, chunk_size):
    """Per-cycle formulations: `logits_fn(cycle [L], start [R], masks)` -> logits [R, N] for
    each cycle (vmapped, or chunked), reduced to the mean over counted start steps."""
    x, _, mask, masked = batch
    p, length = cycles.shape
    n = x.shape[1]

    def one_cycle(cycle: Int[Array, " L"], start: Int[Array, " R"]) -> tuple[Array, Array]:
        m = mask[cycle]  # [L, N]
        logits = logits_fn(cycle, start, list(m) if masked else [None] * length)
        if not masked:
            per_step = terms(logits, start, None)
            return jnp.sum(per_step), jnp.asarray(start.shape[0], per_step.dtype)
        per_step = terms(logits, start, m[0])
        valid = m[0][start]
        return jnp.sum(jnp.where(valid, per_step, 0.0)), jnp.sum(valid.astype(per_step.dtype))

    all_starts = (jnp.broadcast_to(jnp.arange(n), (p, n)) if starts is None
                  else starts.astype(jnp.int32)[:, None])
    sums, counts = _map(one_cycle, (cycles, all_starts), chunk_size, p)
    return jnp.sum(sums) / jnp.sum(counts)


def _direct(batch: _Batch, length: int, params: TCCLoss):
    """The "direct" formulation: every soft neighbour formed, per cycle."""
    kw = dict(similarity=params.similarity, temperature=params.temperature)
    return lambda cycle, start, ms: _direct_logits(list(batch.x[cycle]), ms, start, **kw)


def _gram(batch: _Batch, length: int, params: TCCLoss):
    """The "gram" formulation: the batch's Gram matrix once, its blocks gathered per cycle."""
    gram = batch_gram(batch.x)
    nxt = (np.arange(length) + 1) % length
    kw = dict(similarity=params.similarity, temperature=params.temperature, dim=batch.x.shape[2])

    def logits(cycle, start, ms):
        cross, selfg = gram[cycle, cycle[nxt]], gram[cycle, cycle]
        return _gram_logits(list(cross), list(selfg), list(batch.sq[cycle]), ms, start, **kw)

    return logits


_CYCLE_LOGITS = {"direct": _direct, "gram": _gram}


def stochastic_alignment_loss(
    key: PRNGKeyArray,
    embs: Float[Array, "B N D"],
    *,
    num_cycles: int,
    cycle_length: int = 2,
    mask: Bool[Array, "B N"] | None = None,
    official: bool = False,
    **loss_kwargs,
) -> Float[Array, ""]:
    """Stochastic TCC: `num_cycles` random cycles, each from one random valid start step.

    `official=True` reproduces the official stochastic path: every cycle is [0, ..., L-1]
    (`official_stochastic_cycles`), one start frame per cycle; otherwise cycles are random
    distinct sequences (`sample_cycles`). `loss_kwargs` go to `alignment_loss`.
    """
    embs = steps_major(embs, time_axis=loss_kwargs.pop("time_axis", 1))
    b, n = embs.shape[:2]
    k_cycles, k_starts = jax.random.split(key)
    if official:
        cycles = jnp.asarray(official_stochastic_cycles(num_cycles, cycle_length))
    else:
        cycles = sample_cycles(k_cycles, b, num_cycles=num_cycles, cycle_length=cycle_length)
    start_mask = jnp.ones((num_cycles, n), bool) if mask is None else mask[cycles[:, 0]]
    starts = sample_starts(k_starts, start_mask)
    return alignment_loss(embs, cycles, mask=mask, starts=starts, **loss_kwargs)
