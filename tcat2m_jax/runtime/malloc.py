"""glibc malloc settings that keep XLA:CPU's per-run buffers mapped from one step to the next.

XLA:CPU allocates the temporaries of every executable run with `malloc` and frees them when
the run ends. glibc serves blocks above its mmap threshold (32 MiB at most) with a fresh
`mmap` and gives them back with `munmap`, so each training step faults its whole working set
in again, page by page, and the kernel zeroes every page. With one malloc arena, mmap off and
heap trimming off, freed blocks stay in the heap and later runs reuse them: once the heap has
grown to fit (the first few steps), a step faults no page at all.

    tune_malloc() -> MallocTuning          apply now (unless $TCAT2M_JAX_MALLOC is system/off)
    tune_malloc_if_requested(*, default)   the same if $TCAT2M_JAX_MALLOC=tuned, or if it is
        -> MallocTuning                    unset and `default` is True
    status() -> MallocTuning | None        what the last of these calls did

Who applies it: the training commands (`tcat2m train-*`) and the benchmarks, before any JAX
computation. `import tcat2m_jax` applies it only when `TCAT2M_JAX_MALLOC=tuned`;
`TCAT2M_JAX_MALLOC=system` (or `off`) keeps glibc's defaults everywhere. It is not the
default everywhere because of what it costs:
- compilation: XLA's code generation threads then share one arena and contend for it, so
  compiling takes longer (the single arena is the cause; mmap and trimming off alone cost
  almost nothing). Programs compiled once and run for thousands of steps win; a short
  generation process would lose.
- memory: freed memory is never returned to the system, and the heap holds fragments besides
  the blocks in use, so a long process that runs several programs keeps a heap well above
  what it uses.
The arena setting only reaches threads that had not allocated yet, so it has to come before
JAX starts its backend. Other platforms and C libraries are left alone.

Measured effect (page faults, step times, compile time, heap size): docs/performance.md
(glibc malloc settings).
"""

from __future__ import annotations

import ctypes
import os
import sys
from typing import NamedTuple

__all__ = ["ENV", "MallocTuning", "status", "tune_malloc", "tune_malloc_if_requested"]

ENV = "TCAT2M_JAX_MALLOC"
_CHOICES = ("tuned", "system", "off")  # "off": the same as "system"

# mallopt parameters (glibc <malloc.h>)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8
_SETTINGS = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, -1))  # -1: SIZE_MAX, never


class MallocTuning(NamedTuple):
    applied: bool
    reason: str  # what was done, or why nothing was


_last: MallocTuning | None = None  # what the last tune_malloc* call did


def _backend_started() -> bool:
    if "jax" not in sys.modules:  # not imported yet: nothing can have started
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else False


def _requested() -> str | None:
    value = os.environ.get(ENV)
    if value is None or not value.strip():
        return None
    choice = value.strip().lower()
    if choice not in _CHOICES:
        raise ValueError(f"${ENV}: expected one of {_CHOICES}, got {value!r}")
    return "system" if choice == "off" else choice


def status() -> MallocTuning | None:
    """What the last `tune_malloc*` call in this process did (None: none was made)."""
    return _last


def tune_malloc_if_requested(*, default: bool) -> MallocTuning:
    """`tune_malloc()` if `$TCAT2M_JAX_MALLOC` is `tuned`, or if it is unset and `default`."""
    global _last
    choice = _requested()
    if choice is None and not default:
        _last = MallocTuning(False, f"glibc defaults kept (not requested; ${ENV}=tuned would)")
    else:
        _last = _tune(choice)
    return _last


def tune_malloc() -> MallocTuning:
    """Apply the settings above through glibc's `mallopt` unless `$TCAT2M_JAX_MALLOC` is
    `system` or `off`, the platform is not Linux or the C library is not glibc."""
    global _last
    _last = _tune(_requested())
    return _last


def _tune(choice: str | None) -> MallocTuning:
    if choice == "system":
        return MallocTuning(False, f"${ENV}={os.environ[ENV].strip().lower()}: glibc defaults kept")
    if not sys.platform.startswith("linux"):
        return MallocTuning(False, f"not Linux ({sys.platform})")
    try:
        libc = ctypes.CDLL(None)
        mallopt, version = libc.mallopt, libc.gnu_get_libc_version
    except (OSError, AttributeError):
        return MallocTuning(False, "the C library is not glibc")
    version.restype = ctypes.c_char_p
    failed = [param for param, value in _SETTINGS if mallopt(param, value) != 1]
    if failed:
        return MallocTuning(False, f"glibc {version().decode()} refused mallopt {failed}")
    late = " (after JAX's backend had started: its threads keep their arenas)" \
        if _backend_started() else ""
    return MallocTuning(True, f"glibc {version().decode()}: one arena, no mmap, no trim{late}")
