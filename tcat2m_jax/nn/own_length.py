"""Run a sequence function on each row of a padded batch at that row's own length.

    map_at_lengths(fn, x [B, S, ...], lengths [B], *, ratio, fill) -> y [B, S * ratio, ...]

The tokenizer's convolutions and the KCB's attention see every step of their input: a motion
padded to the batch's longest (zeros or the mean pose past its length) is encoded, decoded and
refined differently from the same motion alone, and the difference is not confined to the
padding (measured on the small config's 24 validation clips: 20.5 mm root-aligned MPJPE at
their own lengths, 37.4 mm mean-padded to 196 frames, 87.8 mm zero-padded; docs/quality.md).
The tokenizer trains on unpadded windows, so a padded batch is an input it never saw.

`map_at_lengths` groups the rows by length and calls `fn` on chunks of `chunk` rows cut to
their length (the last chunk of a group filled up with copies of its first row, whose outputs
are dropped), so a jitted `fn` compiles once per distinct length, not per row count. Each
row's output is what `fn` gives for that row alone, up to the batch's floating-point order.
`fn` must treat rows independently: true of the tokenizer unless the official batch-axis KCB
attention (`vq.official_kcb_batch_attention`) is on, where each frame attends to the same frame
of the other clips; `independent_rows(vq_config)` says which, and with `rows_independent=False`
the batch runs whole, padding included, as the official code does.
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction

import numpy as np

CHUNK = 8


def independent_rows(vq_config) -> bool:
    """Whether the tokenizer of `vq_config` (a `VQConfig`) decodes each row on its own."""
    return not (vq_config.use_kcb and vq_config.official_kcb_batch_attention)


def map_at_lengths(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, lengths, *,
                   ratio: Fraction | int = 1, fill: float = 0.0, chunk: int = CHUNK,
                   rows_independent: bool = True) -> np.ndarray:
    """`fn(x[rows, :L]) -> [C, L * ratio, ...]` per group of rows of length L; returns
    [B, S * ratio, ...] with `fill` past each row's `lengths * ratio` steps.

    x: [B, S, ...] host array; lengths: [B] ints in 1..S (steps of x); `ratio`: output steps
    per input step (e.g. 1/4 from frames to tokens, 4 from tokens to frames), each length
    times `ratio` an integer. `rows_independent=False`: one call on the whole padded batch.
    """
    x = np.asarray(x)
    lengths = np.asarray(lengths).astype(np.int64).reshape(-1)
    ratio = Fraction(ratio)
    if x.ndim < 2 or lengths.shape[0] != x.shape[0]:
        raise ValueError(f"lengths: expected one length per row of x {x.shape}, got "
                         f"{lengths.shape[0]}")
    if len(lengths) == 0 or np.any(lengths < 1) or np.any(lengths > x.shape[1]):
        raise ValueError(f"lengths: expected values in 1..{x.shape[1]}, got {lengths.tolist()}")
    if chunk < 1:
        raise ValueError(f"chunk: expected >= 1, got {chunk}")

    def steps(n: int) -> int:
        out = n * ratio
        if out.denominator != 1:
            raise ValueError(f"lengths: {n} steps times ratio {ratio} is not an integer")
        return int(out)

    out = None

    def put(rows: np.ndarray, batch: np.ndarray) -> None:
        """fn(batch) into `out`: its row k is row rows[k] of the result (extra rows dropped)."""
        nonlocal out
        y = np.asarray(fn(batch))
        if y.shape[1] != steps(batch.shape[1]):
            raise ValueError(f"fn: returned {y.shape[1]} steps for {batch.shape[1]} input "
                             f"steps, expected {steps(batch.shape[1])} (ratio {ratio})")
        if out is None:
            out = np.full((x.shape[0], steps(x.shape[1]), *y.shape[2:]), fill, y.dtype)
        for r, y_r in zip(rows, y[:len(rows)], strict=True):
            n = steps(int(lengths[r]))
            out[r, :n] = y_r[:n]

    if not rows_independent:
        put(np.arange(len(lengths)), x)
        return out
    chunk = min(chunk, x.shape[0])
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        for start in range(0, len(rows), chunk):
            part = rows[start:start + chunk]
            put(part, x[np.concatenate([part, np.full(chunk - len(part), part[0])]), :length])
    return out
