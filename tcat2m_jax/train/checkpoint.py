"""Orbax checkpoints of a training state: periodic, atomic, last-N kept, exact restore.

A checkpoint holds one pytree (the `TrainState`) and a small JSON `meta` dict. Orbax writes each
step into a temporary directory and renames it when complete, so a run killed mid-save leaves the
previous checkpoint as the latest one; `restore_latest` never sees a partial write.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp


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
        """Checkpoint `step` restored into the structure, dtypes and shardings of `like`."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        try:
            out = self._manager.restore(
                int(step),
                args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                        meta=ocp.args.JsonRestore()),
            )
        except ValueError as err:  # orbax: tree structure or shape mismatch
            raise ValueError(
                f"checkpoint {self.directory / str(step)}: its arrays do not match the state "
                f"this model and config build: a checkpoint of another config, or one written "
                f"before the parameter layout changed (feed-forward `linear2.weight` [out, in], "
                f"attention `in_proj_kernel` [D, 3D], December 2026). Orbax: {err}") from err
        return out["state"], dict(out["meta"] or {})

    def restore_latest(self, like: Any) -> tuple[int | None, Any, dict[str, Any]]:
        """`(step, state, meta)` of the newest complete checkpoint, or `(None, like, {})`."""
        step = self.latest_step()
        if step is None:
            return None, like, {}
        state, meta = self.restore(step, like)
        return step, state, meta

    def wait(self) -> None:
        self._manager.wait_until_finished()

    def close(self) -> None:
        self._manager.wait_until_finished()
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
