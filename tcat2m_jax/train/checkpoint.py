"""Orbax checkpoints of a training state: periodic, atomic, last-N kept, exact restore.

A checkpoint holds one pytree (the `TrainState`) and a small JSON `meta` dict. Orbax writes each
step into a temporary directory and renames it when complete, so a run killed mid-save leaves the
previous checkpoint as the latest one. A checkpoint damaged after it was written (a truncated or
lost file) is skipped by `restore_latest`: it falls back to the newest one that restores, moves
the damaged ones aside to `damaged-<step>/` (so that the resumed run writes that step anew) and
says which it skipped.

A save the disk cannot hold stops with one `CheckpointWriteError` (an OSError, ENOSPC when the
disk is full) naming the folder and its free space: refused before writing when the free space
is below the state's bytes, and otherwise noticed when orbax's background write fails
(`check`, called by the loop between steps, and every later `save`, `wait`, `close`). The
partial `*.orbax-checkpoint-tmp` folder is removed and the older checkpoints are kept; orbax's
own tracebacks of that failure are held back (the error is raised once, here).

A stage's `final/` directory (the trained module alone) is the run directory's
(`store/final.py`, `store/run_dir.py`).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from tcat2m_jax import fs
from tcat2m_jax.store.final import RESTORE_ERRORS, CheckpointError, first_line

_TMP_SUFFIX = ".orbax-checkpoint-tmp"


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (errno ENOSPC when the disk is full); the older
    checkpoints are kept and the partial one removed."""


def state_bytes(tree: Any) -> int:
    """Bytes of the arrays of `tree`: a lower bound of what its checkpoint takes on disk."""
    return sum(int(getattr(x, "nbytes", 0)) for x in jax.tree.leaves(tree))


def _join_orbax_threads(timeout: float = 120.0) -> None:
    """Wait (at most `timeout` s) for orbax's background write threads of this process. Orbax's
    future threads re-raise their write's error from `join`: that error is the caller's to
    report (`Checkpointer._fail`, `check`), so waiting never raises it a second time."""
    deadline = time.monotonic() + timeout
    for thread in threading.enumerate():
        if thread is not threading.current_thread() and \
                type(thread).__module__.startswith("orbax."):
            with contextlib.suppress(Exception):
                thread.join(max(0.0, deadline - time.monotonic()))


def _quiet_closed_loops() -> None:
    """From the first checkpointer on, drop the 'Event loop is closed' RuntimeErrors that
    TensorStore's callbacks raise (as unraisable exceptions) when orbax has already closed the
    event loop of a write (a failed one, or its own shutdown); every other unraisable exception
    goes to the previous hook. Installed once."""
    previous = sys.unraisablehook
    if getattr(previous, "_tcat2m_quiet", False):
        return

    def hook(unraisable):
        if not (isinstance(unraisable.exc_value, RuntimeError)
                and str(unraisable.exc_value) == "Event loop is closed"):
            previous(unraisable)

    hook._tcat2m_quiet = True
    sys.unraisablehook = hook


class _ReportedDiskFull(logging.Filter):
    """On the `asyncio` logger: drops 'Future exception was never retrieved' records of a
    full disk once a checkpoint write has failed on it (the failure is reported, once, by
    `Checkpointer`); anything else passes."""

    reported = False

    def filter(self, record: logging.LogRecord) -> bool:
        return not (self.reported and record.exc_info and fs.disk_full(record.exc_info[1]))


_REPORTED = _ReportedDiskFull()
logging.getLogger("asyncio").addFilter(_REPORTED)


class _HeldErrors(logging.Filter):
    """Holds back the records with a traceback that orbax logs from its background save threads
    (and keeps their errors), so that a failed save is reported once, by `Checkpointer`."""

    def __init__(self):
        super().__init__()
        self.errors: list[BaseException] = []
        self.active = False

    def filter(self, record: logging.LogRecord) -> bool:
        if not self.active or not record.exc_info or "orbax" not in record.pathname:
            return True
        self.errors.append(record.exc_info[1])
        return False


class Checkpointer:
    """Saves and restores `(state, meta)` pairs under `directory/<step>/`.

    Args:
      directory: created if missing.
      keep: how many of the most recent checkpoints to keep.
      async_save: write in a background thread (call `wait` or `close` before reading).
    """

    def __init__(self, directory: str | Path, *, keep: int = 3, async_save: bool = True):
        if keep < 1:
            raise ValueError(f"keep: expected >= 1 checkpoints, got {keep!r}")
        self.directory = Path(directory).absolute()
        self.skipped: list[int] = []  # damaged checkpoints `restore_latest` moved aside
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep, create=True, enable_async_checkpointing=async_save)
        self._manager = ocp.CheckpointManager(self.directory, options=options)
        self._pending: int | None = None  # the step whose background write is not confirmed
        self._failed: CheckpointWriteError | None = None
        self._held = _HeldErrors()
        logging.getLogger("absl").addFilter(self._held)
        _quiet_closed_loops()

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict[str, Any] | None = None,
             *, force: bool = True) -> None:
        """Write `state` (any pytree of arrays) and a JSON-able `meta` as checkpoint `step`.
        `CheckpointWriteError` when this or the previous (background) write failed."""
        if self._pending is not None:  # the previous write must have succeeded first
            try:
                self._manager.wait_until_finished()
            except Exception as err:  # noqa: BLE001
                self._fail(self._pending, err)
        self.check()
        if step in self._manager.all_steps():
            return
        self.check_space(state, step=step)
        self._held.active = True
        try:
            self._manager.save(
                int(step),
                args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                        meta=ocp.args.JsonSave(dict(meta or {}))),
                force=force,
            )
        except Exception as err:  # noqa: BLE001 - every failed write becomes one error
            self._fail(int(step), err)
        self._pending = int(step)
        self.check()

    def check_space(self, state: Any, *, step: int | str = "next") -> None:
        """`CheckpointWriteError` (ENOSPC) when the free space of the checkpoint folder is below
        the bytes of `state`'s arrays, before anything is written."""
        needed = state_bytes(state)
        free = shutil.disk_usage(self.directory).free
        if free < needed:
            raise CheckpointWriteError(
                errno.ENOSPC,
                f"checkpoint {step} not written: the disk is full ({fs.format_bytes(free)} free "
                f"on {self.directory}, the checkpoint needs at least {fs.format_bytes(needed)}); "
                f"{self._kept()}; free space or train in another --workdir",
                str(self.directory))

    def check(self) -> None:
        """Without blocking: `CheckpointWriteError` when the last background write has failed
        (once; its partial folder removed)."""
        if self._failed is not None:
            raise self._failed
        if self._pending is None:
            return
        if self._held.errors:
            self._fail(self._pending, self._held.errors[0])
        if self._manager.is_saving_in_progress():
            return
        step, self._pending = self._pending, None
        try:
            self._manager.check_for_errors()
        except Exception as err:  # noqa: BLE001
            self._fail(step, err)
        if self._held.errors:
            self._fail(step, self._held.errors[0])
        if not (self.directory / str(step)).is_dir():
            self._fail(step, None)
        self._held.active = False

    def _remove_partial(self) -> None:
        for tmp in self.directory.glob(f"*{_TMP_SUFFIX}"):
            shutil.rmtree(tmp, ignore_errors=True)

    def _kept(self) -> str:
        good = sorted(int(p.name) for p in self.directory.iterdir() if p.name.isdigit()
                      and p.is_dir())
        return (f"the last good checkpoint, step {good[-1]}, is kept" if good else
                "no earlier checkpoint was written")

    def _fail(self, step: int, err: BaseException | None) -> None:
        """Wait for orbax's threads, remove the partial folders, raise the one error."""
        with_errors = self._held.errors
        self._held.active = True  # the waits below may log the same failure again
        for settle in (self._manager.wait_until_finished, _join_orbax_threads,
                       self._manager.wait_until_finished):
            try:
                settle()  # a save that failed at once leaves its writers running
            except Exception:  # noqa: BLE001, S110 - the failure is already in hand
                pass
        self._remove_partial()
        with contextlib.suppress(Exception):
            self._manager.reload()
        err = err if err is not None else (with_errors[0] if with_errors else None)
        full = err is not None and fs.disk_full(err) or \
            shutil.disk_usage(self.directory).free == 0
        _REPORTED.reported = _REPORTED.reported or full
        cause = "the disk is full" if full else \
            f"orbax: {first_line(err) if err is not None else 'the write did not complete'}"
        self._pending = None
        self._failed = CheckpointWriteError(
            errno.ENOSPC if full else errno.EIO,
            f"checkpoint {step} not written: {cause} ({fs.free_space(self.directory)}); "
            f"its partial folder was removed, {self._kept()}; free space or train in another "
            "--workdir", str(self.directory))
        raise self._failed

    def restore(self, step: int, like: Any) -> tuple[Any, dict[str, Any]]:
        """Checkpoint `step` restored into the structure, dtypes and shardings of `like`;
        `CheckpointError` when it cannot be."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        try:
            out = self._manager.restore(
                int(step),
                args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                        meta=ocp.args.JsonRestore()),
            )
        except RESTORE_ERRORS as err:  # orbax: damaged files, tree structure or shape mismatch
            raise CheckpointError(
                f"checkpoint {self.directory / str(step)}: its arrays do not match the state "
                f"this model and config build, or its files are damaged: a checkpoint of "
                f"another config, one written before the parameter layout changed "
                f"(feed-forward `linear2.weight` [out, in], attention `in_proj_kernel` [D, 3D], "
                f"the one TrainState of every stage with its `extras`, "
                f"December 2026), or a truncated file. Orbax: {first_line(err)}") from err
        return out["state"], dict(out["meta"] or {})

    def restore_latest(self, like: Any) -> tuple[int | None, Any, dict[str, Any]]:
        """`(step, state, meta)` of the newest checkpoint that restores, or `(None, like, {})`
        when there is none. Newer ones that do not restore are moved aside to
        `damaged-<step>/` (listed in `self.skipped`, with a warning on stderr); when none
        restores, the newest one's `CheckpointError` is raised and nothing is moved."""
        failures: list[tuple[int, CheckpointError]] = []
        for step in sorted(self.all_steps(), reverse=True):
            try:
                state, meta = self.restore(step, like)
            except CheckpointError as err:
                failures.append((step, err))
                continue
            for bad, err in failures:
                aside = self.directory / f"damaged-{bad}"
                shutil.rmtree(aside, ignore_errors=True)
                try:
                    (self.directory / str(bad)).rename(aside)
                except FileNotFoundError:  # moved by another process of a multi-host run
                    pass
                self.skipped.append(bad)
                print(f"warning: skipped checkpoint {bad}, it does not restore (moved to "
                      f"{aside}); resuming from checkpoint {step}. {err}", file=sys.stderr)
            if failures:
                self._manager.reload()
            return step, state, meta
        if failures:
            raise failures[0][1]
        return None, like, {}

    def wait(self) -> None:
        if self._failed is None:
            self._manager.wait_until_finished()
            self.check()

    def close(self) -> None:
        """Wait for the last write; `CheckpointWriteError` when it failed (unless that was
        raised already)."""
        reported = self._failed is not None
        try:
            if not reported:
                try:
                    self._manager.wait_until_finished()
                except Exception:  # noqa: BLE001, S110 - `check` below says what failed
                    pass
                self.check()
        finally:
            with_errors_held = self._held
            try:
                self._manager.close()
            except Exception:  # noqa: BLE001
                if not reported and self._failed is None:
                    raise
            finally:
                if self._failed is not None:  # a writer that outlived `_fail` may have begun one
                    _join_orbax_threads()
                    self._remove_partial()
                logging.getLogger("absl").removeFilter(with_errors_held)

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
