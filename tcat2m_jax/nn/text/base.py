"""What every text encoder shares: input checks, shape buckets, batching, weight checks.

    check_texts(texts, who=) -> list[str]     a batch of captions, validated
    bucket(n, minimum=, maximum=) -> int      the power-of-two shape bucket of n
    file_digest(path) -> str                  SHA-256 prefix of a weights file (identity)
    check_loaded(model, source)               every parameter filled after a weights import
    run_batched(forward, ids, mask, max_batch=) -> (tokens, pooled)
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np


def check_texts(texts: Sequence[str], *, who: str) -> list[str]:
    """Validate a batch of captions; returns them as a list.

    Raises a `TypeError` for a bare string or a non-string item, and a `ValueError` for an empty
    batch or an empty (or whitespace-only) caption, naming its index.
    """
    if isinstance(texts, str | bytes):
        raise TypeError(f"{who}.encode(texts): expected a sequence of strings, got a single "
                        f"{type(texts).__name__}; wrap one caption in a list: [text]")
    texts = list(texts)
    if not texts:
        raise ValueError(f"{who}.encode(texts): texts is empty; expected at least one caption")
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            raise TypeError(f"{who}.encode(texts): texts[{i}] is {type(text).__name__}, "
                            "expected str")
        if not text.strip():
            raise ValueError(f"{who}.encode(texts): texts[{i}] is an empty caption ({text!r}); "
                             "every caption needs at least one non-space character")
    return texts


def bucket(n: int, *, minimum: int, maximum: int) -> int:
    """The smallest power of two >= n, clipped to [minimum, maximum] (bounds the jit cache)."""
    size = max(minimum, 1 << max(0, int(n) - 1).bit_length())
    return min(size, maximum)


def file_digest(path: str | Path, *, length: int = 16) -> str:
    """Hex SHA-256 prefix of a file's bytes (part of an encoder's identity)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:length]


def check_loaded(model: Any, source: str) -> None:
    """Raise if a module built with `nnx.eval_shape` still has parameters no weight filled."""
    from flax import nnx

    state = nnx.state(model)
    missing = [jax.tree_util.keystr(path) for path, leaf in
               jax.tree_util.tree_flatten_with_path(state)[0]
               if isinstance(leaf, jax.ShapeDtypeStruct)]
    if missing:
        raise ValueError(f"{source}: no weights for parameters {missing[:5]}")


def run_batched(forward: Callable[[np.ndarray, np.ndarray], tuple[Any, Any]],
                ids: np.ndarray, mask: np.ndarray, *, max_batch: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Run a jitted `forward(ids [b, S], mask [b, S]) -> (tokens [b, S, E], pooled [b, E])`.

    Rows go in chunks of `max_batch`; the last chunk is padded to a power of two so that only
    O(log max_batch) batch shapes are ever compiled. Padding rows hold one valid token (so no
    attention row is empty) and are dropped from the result.
    """
    n, s = ids.shape
    tokens_out, pooled_out = [], []
    for start in range(0, n, max_batch):
        chunk_ids, chunk_mask = ids[start:start + max_batch], mask[start:start + max_batch]
        b = chunk_ids.shape[0]
        size = bucket(b, minimum=1, maximum=max_batch)
        if size > b:
            pad_ids = np.zeros((size - b, s), ids.dtype)
            pad_ids[:, 0] = chunk_ids[0, 0]
            pad_mask = np.zeros((size - b, s), bool)
            pad_mask[:, 0] = True
            chunk_ids = np.concatenate([chunk_ids, pad_ids])
            chunk_mask = np.concatenate([chunk_mask, pad_mask])
        tokens, pooled = forward(chunk_ids, chunk_mask)
        tokens_out.append(np.asarray(tokens)[:b])
        pooled_out.append(np.asarray(pooled)[:b])
    return np.concatenate(tokens_out), np.concatenate(pooled_out)
