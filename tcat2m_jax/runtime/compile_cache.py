"""Persistent XLA compilation cache for the command line.

Every `tcat2m` invocation would otherwise recompile its jitted programs (one per generation
length bucket, one per training step), which on CPU takes seconds each. With JAX's persistent
cache the compiled executables are stored on disk, keyed by the program, the jax/jaxlib
versions and the backend, and reused by the next run.

    enable_compilation_cache(path=None) -> Path | None

Location: `$TCAT2M_COMPILATION_CACHE` if set (`off` disables it), else
`$XDG_CACHE_HOME/tcat2m_jax/xla` (default `~/.cache/tcat2m_jax/xla`). The cache only ever
skips work: a missing or unwritable directory disables it with a warning on stderr.

Measured effect: docs/performance.md (Memory and compilation).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV = "TCAT2M_COMPILATION_CACHE"
_OFF = ("off", "0", "false", "no", "none")


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tcat2m_jax" / "xla"


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at `path` (or the environment's / default
    location); returns the directory, or None when disabled."""
    setting = str(path) if path is not None else os.environ.get(ENV)
    if setting is not None and setting.strip().lower() in _OFF:
        return None
    directory = Path(setting).expanduser() if setting else default_cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        if not os.access(directory, os.W_OK):
            raise PermissionError(f"not writable: {directory}")
    except OSError as e:
        print(f"tcat2m: warning: compilation cache disabled ({ENV}={directory}: {e})",
              file=sys.stderr)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return directory
