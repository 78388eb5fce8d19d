"""CPU kernels beside the plain JAX expressions they replace, chosen in one place.

Each module of this package holds one computation twice: the plain JAX expression (what the
paper's math says, what XLA runs well on GPU/TPU, forward- and reverse-mode differentiable) and
a form tuned for XLA:CPU on 2 cores (custom reverse-mode rules, re-oriented dots, folds; see each
module and docs/performance.md). The public function of a module dispatches on `cpu_kernels()`:

    kernels.conv      conv1d                 kernels.linear     linear, linear_t
    kernels.upsample  upsample_conv          kernels.layer_norm layer_norm
    kernels.gelu      gelu                   kernels.argmax     argmax_last
    kernels.random    bernoulli, gumbel      kernels.attention  the KCB's folded contact memory
    kernels.embed     the masked transformer's input Linear applied to the embedding table

The setting, read here and nowhere else: `set_kernels(name)` if called, else the environment
variable `TCAT2M_KERNELS`, else "auto". Names:
- "auto": "cpu" when `jax.default_backend()` is "cpu", "plain" on GPU/TPU (the CPU forms were
  measured on XLA:CPU only);
- "cpu": the CPU forms. Reverse mode only (`jax.grad`/`vjp`/`vmap`), not `jax.jvp`/`jacfwd`;
- "plain": the plain expressions. Same values and gradients as "cpu" up to float rounding,
  except random bits: "plain" draws dropout masks and Gumbel noise with `jax.random` (the same
  distributions, other streams than the counter hash of "cpu").

The setting is read when a function is traced: choose it before the first call (a jitted
function already traced keeps the forms it was traced with).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import jax

__all__ = ["ENV_VAR", "SETTINGS", "cpu_kernels", "kernels_setting", "set_kernels", "using"]

ENV_VAR = "TCAT2M_KERNELS"
SETTINGS = ("auto", "cpu", "plain")

_override: str | None = None


def _check(name: str, where: str) -> str:
    if name not in SETTINGS:
        raise ValueError(f"{where}: expected one of {', '.join(SETTINGS)}, got {name!r}")
    return name


def set_kernels(name: str | None) -> None:
    """Choose the kernels ("auto", "cpu", "plain"); None returns to `TCAT2M_KERNELS` / "auto"."""
    global _override
    _override = None if name is None else _check(name, "kernels")


def kernels_setting() -> str:
    """The setting in force, "auto" resolved by backend: "cpu" or "plain"."""
    if _override is not None:
        name = _override
    else:
        name = _check(os.environ.get(ENV_VAR, "auto").strip().lower() or "auto", ENV_VAR)
    if name == "auto":
        return "cpu" if jax.default_backend() == "cpu" else "plain"
    return name


def cpu_kernels() -> bool:
    """Whether the CPU forms run (read at trace time)."""
    return kernels_setting() == "cpu"


@contextlib.contextmanager
def using(name: str) -> Iterator[None]:
    """`with using("plain"): ...` traces the enclosed code with that setting, then restores."""
    global _override
    previous = _override
    set_kernels(name)
    try:
        yield
    finally:
        _override = previous
