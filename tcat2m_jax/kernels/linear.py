"""Dense maps: the plain expressions, or with weight gradients laid out for XLA:CPU's fast dot.

    linear(x [..., I], kernel [I, O], bias [O] | None) -> [..., O]    x @ kernel + bias
    linear_t(x [..., I], weight [O, I], bias [O] | None) -> [..., O]  x @ weight.T + bias
    row_contract(a [N, P], b [N, Q]) -> [P, Q]                         a^T b

Pure. Under the "plain" kernels (`tcat2m_jax.kernels`) `linear` and `linear_t` are the plain
expressions. The CPU forms have their values and gradients (same math, float rounding aside);
only the weight gradient's dot is arranged differently. A weight gradient contracts the N = batch x
frames rows of the input and of the output gradient. XLA:CPU runs that dot markedly slower when
its output has more rows than columns. `row_contract` therefore computes the wider orientation
and transposes the (small) result, behind an optimisation barrier so that XLA cannot fold the
transpose back into the dot. The transposed result still costs in the optimizer, whose
elementwise updates XLA fuses the transpose into (strided reads); layers that narrow therefore
store their weight in the gradient's orientation (`nn.linear.LinearT`), and then no transpose
is left.

The CPU forms' gradients are custom reverse-mode rules (`jax.custom_vjp`): `jax.grad`/`vjp`/
`vmap` work, forward-mode (`jvp`, `jacfwd`) does not.

Measured effect: docs/performance.md (What made the difference; Per kernel).
"""

from __future__ import annotations

import jax
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from tcat2m_jax.kernels import cpu_kernels

__all__ = ["linear", "linear_t", "row_contract"]

_ROWS = (((0,), (0,)), ((), ()))  # contract the leading axis of both operands


def row_contract(a: Float[ArrayLike, "N P"], b: Float[ArrayLike, "N Q"]
                 ) -> Float[Array, "P Q"]:
    """a^T b, computed as (b^T a)^T when P > Q (see the module docstring)."""
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"row_contract: expected operands with the same rows, got shapes "
                         f"{a.shape} and {b.shape}")
    if a.shape[1] > b.shape[1]:
        return jax.lax.optimization_barrier(jax.lax.dot_general(b, a, _ROWS)).T
    return jax.lax.dot_general(a, b, _ROWS)


def _add_bias(y, bias):
    if bias is None:
        return y
    return y + bias.reshape((1,) * (y.ndim - 1) + (-1,))


def _bias_grad(dy2, bias):
    return None if bias is None else dy2.sum(axis=0).astype(bias.dtype)


def linear(x: Float[ArrayLike, "*B I"], kernel: Float[ArrayLike, "I O"],
           bias: Float[ArrayLike, " O"] | None) -> Float[Array | np.ndarray, "*B O"]:
    """x @ kernel + bias (`nnx.Linear` layout: kernel [in, out]). The plain form of numpy
    operands is a numpy array (`check_grads` passes them)."""
    if cpu_kernels():
        return _cpu_linear(x, kernel, bias)
    return _add_bias(x @ kernel, bias)


@jax.custom_vjp
def _cpu_linear(x, kernel, bias):
    return _add_bias(x @ kernel, bias)


def _linear_fwd(x, kernel, bias):
    return _cpu_linear(x, kernel, bias), (x, kernel, bias)


def _linear_bwd(res, dy):
    x, kernel, bias = res
    x2, dy2 = x.reshape(-1, kernel.shape[0]), dy.reshape(-1, kernel.shape[1])
    return dy @ kernel.T, row_contract(x2, dy2), _bias_grad(dy2, bias)


_cpu_linear.defvjp(_linear_fwd, _linear_bwd)


def linear_t(x: Float[ArrayLike, "*B I"], weight: Float[ArrayLike, "O I"],
             bias: Float[ArrayLike, " O"] | None) -> Float[Array | np.ndarray, "*B O"]:
    """x @ weight.T + bias (torch layout: weight [out, in]); numpy operands as in `linear`."""
    if cpu_kernels():
        return _cpu_linear_t(x, weight, bias)
    return _add_bias(x @ weight.T, bias)


@jax.custom_vjp
def _cpu_linear_t(x, weight, bias):
    return _add_bias(x @ weight.T, bias)


def _linear_t_fwd(x, weight, bias):
    return _cpu_linear_t(x, weight, bias), (x, weight, bias)


def _linear_t_bwd(res, dy):
    x, weight, bias = res
    x2, dy2 = x.reshape(-1, weight.shape[1]), dy.reshape(-1, weight.shape[0])
    return dy @ weight, row_contract(dy2, x2), _bias_grad(dy2, bias)


_cpu_linear_t.defvjp(_linear_t_fwd, _linear_t_bwd)
