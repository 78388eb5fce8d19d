"""Orbax checkpoints of a training state: periodic, atomic, last-N kept, exact restore.

A checkpoint holds one pytree (the `TrainState`) and a small JSON `meta` dict. Orbax writes each
step into a temporary directory and renames it when complete, so a run killed mid-save leaves the
previous checkpoint as the latest one. A checkpoint damaged after it was written (a truncated or
lost file) is skipped by `restore_latest`: it falls back to the newest one that restores, moves
the damaged ones aside to `damaged-<step>/` (so that the resumed run writes that step anew) and
says which it skipped.

A stage's `final/` directory (the trained module alone) is the run directory's
(`io/final_dir.py`, `io/run_dir.py`).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from tcat2m_jax.io.final_dir import RESTORE_ERRORS, CheckpointError, first_line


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

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict[str, Any] | None = None,
             *, force: bool = True) -> None:
        """Write `state` (any pytree of arrays) and a JSON-able `meta` as checkpoint `step`."""
        if step in self._manager.all_steps():
            return
        self._manager.save(
            int(step),
            args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                    meta=ocp.args.JsonSave(dict(meta or {}))),
            force=force,
        )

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
        self._manager.wait_until_finished()

    def close(self) -> None:
        self._manager.wait_until_finished()
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
