"""A stage's `final/` directory: the trained module alone, written atomically, read with clear
errors.

    write_final(final, write)             fill `final/` through a temporary sibling, then rename
    save_final_state(path, tree)          one orbax checkpoint of host arrays (`final/state`)
    restore_final(path, like, stage=, fix=) -> tree   (CheckpointError naming stage, file, fix)
    starts_from_final(stage_dir) -> bool  a stage with `final/` and no checkpoints fine-tunes it

Only `store/run_dir.py` (the run-directory format) and `train/checkpoint.py` (the shared error
type) use this module.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

# What orbax raises for a checkpoint it cannot read into the given structure (damaged files,
# another tree layout, a missing item).
RESTORE_ERRORS = (ValueError, KeyError, OSError)


class CheckpointError(ValueError):
    """A checkpoint that cannot be restored into the requested state."""


def first_line(err: BaseException, limit: int = 300) -> str:
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    line = text.strip().splitlines()[0] if text.strip() else type(err).__name__
    return line if len(line) <= limit else line[:limit] + "..."


def write_final(final: str | Path, write: Callable[[Path], None]) -> Path:
    """Fill a stage's `final/` directory atomically: `write(tmp)` fills the empty sibling
    `final.tmp/`, which then replaces `final/`. Killed before, the old `final/` (if any) is
    intact; killed within the two renames, there is none, and `load` says so."""
    final = Path(final).absolute()
    tmp, old = final.with_name(final.name + ".tmp"), final.with_name(final.name + ".old")
    primary = jax.process_index() == 0  # multi-host: every process runs `write` (orbax saves
    if primary:                         # are collective), only process 0 moves folders
        for leftover in (tmp, old):
            shutil.rmtree(leftover, ignore_errors=True)
        tmp.mkdir(parents=True)
    _sync(f"write_final:{final}:start")
    write(tmp)
    _sync(f"write_final:{final}:written")
    if primary:
        if final.exists():
            final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    _sync(f"write_final:{final}:done")
    return final


def _sync(name: str) -> None:
    """A barrier of all processes of a multi-host run (nothing with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def save_final_state(path: str | Path, tree: Any) -> None:
    """Write the pytree of host arrays `tree` as the orbax checkpoint `path` (in `final/`)."""
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(Path(path).absolute(), tree, force=True)


def restore_final(path: str | Path, like: Any, *, stage: str, fix: str) -> Any:
    """The orbax checkpoint `path` (a stage's `final/state`) restored into the structure of
    `like`; a `CheckpointError` naming the stage, the file and `fix` (what to do) otherwise."""
    path = Path(path).absolute()
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
        with ocp.StandardCheckpointer() as ckptr:
            return ckptr.restore(path, abstract)
    except RESTORE_ERRORS as err:
        raise CheckpointError(
            f"{stage} stage: {path} does not restore: its files are damaged, or they do not "
            f"match {path.parent / 'config.json'} (edited?); {fix}. Orbax: {first_line(err)}"
        ) from None


def starts_from_final(stage_dir: str | Path) -> bool:
    """Whether a stage fine-tunes its exported module: it has a `final/` (e.g. written by
    `tcat2m import-official`) and no checkpoints yet, so training starts from that module
    (with a fresh optimizer) instead of a random initialisation."""
    stage_dir = Path(stage_dir)
    return (stage_dir / "final").is_dir() and not (stage_dir / "checkpoints").exists()
