"""A generic training loop: resume, checkpoints, logging, progress, NaN guard, interrupts.

Shared by the tokenizer and the transformer trainers. The caller supplies

- `state`: a freshly initialised training-state pytree (the template checkpoints restore into),
- `step_fn(state, batch) -> (state, metrics)`: jitted once, state donated; `metrics` is a dict of
  scalars that holds at least the guarded keys (default `"loss"`),
- `batch_fn(step) -> batch`: a pure function of the step (and the run's seed), so that a resumed
  run sees exactly the batches an uninterrupted one would have seen,
- optionally `eval_fn(state, step) -> dict` for periodic validation.

Resume is exact: the checkpoint of step `s` holds the state after `s` updates, and steps
`s, s+1, ...` only depend on that state and on `batch_fn`; a damaged newest checkpoint is
skipped for the newest intact one (`Checkpointer.restore_latest`). One process at a time
trains in a workdir: the loop holds its exclusive lock (`workdir_lock.py`). SIGINT and SIGTERM
are turned into a flag checked between steps (never inside one, where the donated state is
being consumed); the loop then saves a checkpoint and returns with `interrupted=True`. A
non-finite guarded metric stops the run with `NonFiniteLossError` and no checkpoint is written
after it, so the newest checkpoint on disk is the last good state. A checkpoint the disk cannot
hold stops the run at that save with one `CheckpointWriteError` naming the folder and its free
space (`Checkpointer.check`, asked between steps, notices a failed background write); the older
checkpoints are kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tcat2m_jax.runtime.progress import Progress
from tcat2m_jax.train.checkpoint import Checkpointer, CheckpointWriteError
from tcat2m_jax.train.logging import MetricsLogger
from tcat2m_jax.train.workdir_lock import stage_lock


class NonFiniteLossError(FloatingPointError):
    """A guarded training metric became NaN or infinite."""


@dataclass(frozen=True, kw_only=True)
class LoopOptions:
    """How often the loop logs, validates and checkpoints (steps)."""

    num_steps: int
    log_every: int = 50
    checkpoint_every: int = 1000
    eval_every: int = 1000
    keep_checkpoints: int = 3
    guard_keys: tuple[str, ...] = ("loss",)
    progress: bool = True
    async_checkpoints: bool = True

    def __post_init__(self):
        for name in ("num_steps", "log_every", "checkpoint_every", "eval_every",
                     "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ValueError(f"loop option {name}: expected >= 1, got {getattr(self, name)!r}")


# ---------------------------------------------------------------------------------------------
# interrupts


@contextlib.contextmanager
def _interrupt_flag():
    """Within the block, SIGINT/SIGTERM set `flag["signal"]` instead of raising."""
    flag: dict[str, int | None] = {"signal": None}
    if threading.current_thread() is not threading.main_thread():
        yield flag  # signal handlers can only be installed from the main thread
        return

    def handler(signum, frame):
        flag["signal"] = signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# ---------------------------------------------------------------------------------------------
# the loop


def train_loop(*, state: Any, step_fn: Callable[[Any, Any], tuple[Any, dict[str, Any]]],
               batch_fn: Callable[[int], Any], workdir: str | Path, options: LoopOptions,
               eval_fn: Callable[[Any, int], dict[str, Any]] | None = None,
               on_exit: Callable[[Any, int], None] | None = None) -> tuple[Any, dict[str, Any]]:
    """Run (or resume) training in `workdir` (`checkpoints/`, `metrics.jsonl`, `tensorboard/`).

    Returns `(state, summary)`; `summary` has `start_step`, `final_step`, `interrupted`,
    `steps_per_s` (steady state, over the steps after the first of this process), the last logged
    `train` metrics, the last `eval` metrics and `skipped_checkpoints` (damaged ones passed over
    on resume). `WorkdirLockedError` when another process trains in `workdir`.
    """
    workdir = Path(workdir)
    with stage_lock(workdir, enabled=jax.process_index() == 0):
        return _locked_loop(state, step_fn, batch_fn, workdir, options, eval_fn, on_exit)


def _locked_loop(state, step_fn, batch_fn, workdir, options, eval_fn, on_exit):
    ckpt = Checkpointer(workdir / "checkpoints", keep=options.keep_checkpoints,
                        async_save=options.async_checkpoints)
    try:
        start, state, _ = ckpt.restore_latest(state)
        start = 0 if start is None else int(start)
        if jax.process_index() == 0:
            logger = MetricsLogger(workdir, resume_step=start if start > 0 else None)
        else:  # multi-host: one process writes the logs
            logger = _NullLogger()
            options = dataclasses.replace(options, progress=False)
        try:
            out = _run(state, step_fn, batch_fn, options, eval_fn, ckpt, logger, start, on_exit)
        except BaseException:
            with contextlib.suppress(OSError):  # e.g. a full disk: the run's own error matters
                logger.close()
            raise
        logger.close()
    except BaseException:
        with contextlib.suppress(OSError):
            ckpt.close()
        raise
    ckpt.close()
    return out


def _run(state, step_fn, batch_fn, options, eval_fn, ckpt, logger, start, on_exit):
    total = options.num_steps
    progress = Progress(total, start=start) if options.progress else None
    pending: list[tuple[int, dict[str, Any]]] = []
    summary: dict[str, Any] = {"start_step": start, "final_step": start, "interrupted": False,
                               "train": {}, "eval": {}, "steps_per_s": None,
                               "num_steps": total, "skipped_checkpoints": list(ckpt.skipped)}
    timer = {"t": None, "steps": 0}
    last_saved = ckpt.latest_step()

    def check() -> list[dict[str, Any]]:
        """Fetch the pending metrics and raise on a non-finite guarded value."""
        fetched = jax.device_get([m for _, m in pending])
        for (s, _), m in zip(pending, fetched, strict=True):
            for k in options.guard_keys:
                v = float(np.asarray(m[k]))
                if not math.isfinite(v):
                    pending.clear()
                    raise NonFiniteLossError(
                        f"training stopped: {k} = {v} at step {s + 1}; no checkpoint was written "
                        f"after it, the last good checkpoint is step {ckpt.latest_step()} in "
                        f"{ckpt.directory}")
        return fetched

    def flush(step: int) -> dict[str, float] | None:
        """Check the pending metrics and log their mean at `step`."""
        if not pending:
            return None
        fetched = check()
        means = {k: float(np.mean([np.asarray(m[k], np.float64) for m in fetched]))
                 for k in fetched[-1]}
        pending.clear()
        if timer["t"] is not None and timer["steps"] > 0:
            means["steps_per_s"] = timer["steps"] / (time.perf_counter() - timer["t"])
        logger.write(step, means, prefix="train/")
        summary["train"] = means
        return means

    def save(step: int) -> None:
        nonlocal last_saved
        check()  # never checkpoint a state whose metrics were not checked
        if last_saved != step:
            ckpt.save(step, state, {"step": step, "time": time.time()})
            last_saved = step

    step = start
    with _interrupt_flag() as flag:
        try:
            while step < total:
                batch = batch_fn(step)
                state, metrics = step_fn(state, batch)
                pending.append((step, metrics))
                step += 1
                if timer["t"] is None:  # start timing after the first (compiling) step
                    jax.block_until_ready(metrics)
                    timer["t"] = time.perf_counter()
                    if progress is not None:
                        progress.restart_clock(step)
                else:
                    timer["steps"] += 1
                if step % options.log_every == 0 or step == total:
                    means = flush(step)
                    if progress is not None and means:
                        progress.update(step, f"loss {means.get('loss', float('nan')):.4g}",
                                        force=True)
                elif progress is not None:
                    progress.update(step)
                if eval_fn is not None and (step % options.eval_every == 0 or step == total):
                    check()
                    summary["eval"] = {k: float(v) for k, v in eval_fn(state, step).items()}
                    logger.write(step, summary["eval"], prefix="val/")
                if step % options.checkpoint_every == 0:
                    save(step)
                ckpt.check()  # a background write that failed stops the run here
                if flag["signal"] is not None:
                    summary["interrupted"] = True
                    summary["signal"] = signal.Signals(flag["signal"]).name
                    flush(step)
                    break
        except (NonFiniteLossError, CheckpointWriteError):
            if progress is not None:
                progress.close()
            raise
        except BaseException:
            # A failure between steps leaves `state` consistent (after `step` updates): keep it.
            # A failure inside the step may have consumed the donated buffers: nothing to save.
            if not _is_deleted(state):
                try:
                    save(step)
                except Exception as e:  # the original error matters more
                    print(f"warning: could not checkpoint step {step} on failure: {e}")
            raise
        save(step)
    if progress is not None:
        progress.update(step, "done" if not summary["interrupted"] else "interrupted", force=True)
        progress.close()
    if timer["t"] is not None and timer["steps"] > 0:
        summary["steps_per_s"] = timer["steps"] / (time.perf_counter() - timer["t"])
    summary["final_step"] = step
    summary["checkpoint_dir"] = str(ckpt.directory)
    if on_exit is not None:
        on_exit(state, step)
    return state, summary


class _NullLogger:
    def write(self, *args, **kwargs) -> None:
        pass

    def close(self) -> None:
        pass


def _is_deleted(tree: Any) -> bool:
    return any(getattr(x, "is_deleted", lambda: False)() for x in jax.tree.leaves(tree))


def options_from(train_config: Any, **overrides: Any) -> LoopOptions:
    """`LoopOptions` from a `VQTrainConfig` / `TransformerTrainConfig` (same field names)."""
    fields = {f.name for f in dataclasses.fields(LoopOptions)}
    values = {k: getattr(train_config, k) for k in fields if hasattr(train_config, k)}
    values.update(overrides)
    return LoopOptions(**values)
