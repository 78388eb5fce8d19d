"""tcat2m-jax: TCA-T2M text-to-motion in JAX/Flax.

    import tcat2m_jax
    pipe = tcat2m_jax.load("runs/demo/run")
    motions = pipe.generate(["a person walks forward"], lengths=[120])
"""

from __future__ import annotations

from tcat2m_jax import moved
from tcat2m_jax.runtime.malloc import tune_malloc, tune_malloc_if_requested

moved.install()  # release 0.1's import paths, for one release (tcat2m_jax/moved.py)

__version__ = "0.1.0"

__all__ = ["Motions", "Pipeline", "__version__", "enable_compilation_cache", "load",
           "tune_malloc"]

# Only with TCAT2M_JAX_MALLOC=tuned: glibc malloc kept from re-mapping XLA:CPU's per-step
# buffers (see `tcat2m_jax.runtime.malloc`; the training commands apply it by default). It has
# to come before any JAX computation, hence here. A bad value warns here; the CLI and
# `tune_malloc()` stop on it.
try:
    tune_malloc_if_requested(default=False)
except ValueError as _error:
    import warnings

    warnings.warn(f"{_error}; glibc defaults kept", stacklevel=2)
    del _error


def load(run_dir, **kwargs):
    """A `Pipeline` for a trained run directory (see `tcat2m_jax.pipeline.load`)."""
    from tcat2m_jax.pipeline import load as _load

    return _load(run_dir, **kwargs)


def enable_compilation_cache(path=None):
    """Keep compiled programs on disk for later processes (what the CLI does by default; see
    `tcat2m_jax.runtime.compile_cache`). Returns the cache directory, or None when disabled."""
    from tcat2m_jax.runtime.compile_cache import enable_compilation_cache as _enable

    return _enable(path)


def __getattr__(name):  # lazy: `import tcat2m_jax` stays cheap
    if name in ("Pipeline", "Motions"):
        from tcat2m_jax import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'tcat2m_jax' has no attribute {name!r}")
