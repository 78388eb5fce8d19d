"""kernels.gelu: torch's exact GELU with a reuse-the-CDF backward."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from tcat2m_jax.kernels.gelu import gelu


def test_values_match_jax_exact_gelu():
    x = jnp.linspace(-9.0, 9.0, 2001)
    np.testing.assert_allclose(jax.jit(gelu)(x), jax.nn.gelu(x, approximate=False), atol=6e-7,
                               rtol=0)
    with jax.enable_x64(True):
        x64 = jnp.linspace(-9.0, 9.0, 2001, dtype=jnp.float64)
        np.testing.assert_allclose(gelu(x64), jax.nn.gelu(x64, approximate=False), atol=1e-15,
                                   rtol=1e-12)


def test_gradient_matches_autodiff_and_check_grads():
    with jax.enable_x64(True):
        x = jax.random.normal(jax.random.key(0), (3, 7), jnp.float64) * 3
        f = jax.jit(jax.grad(lambda x: jnp.sum(jnp.sin(gelu(x)))))
        ref = jax.grad(lambda x: jnp.sum(jnp.sin(jax.nn.gelu(x, approximate=False))))
        np.testing.assert_allclose(f(x), ref(x), rtol=1e-12, atol=1e-14)
        check_grads(lambda x: jnp.sum(jnp.sin(gelu(x))), (x,), order=2, modes=("rev",))
