"""The two kernel settings on the whole models: the tokenizer (encoder, quantizer, decoder, KCB)
and both transformers give the same values and parameter gradients with the "cpu" and the
"plain" kernels (jitted, each setting traced on its own), forward-mode autodiff works under
"plain" (and is refused by the CPU forms' custom VJPs), and the setting resolves as documented.

Eval mode (no dropout, nearest codes): random bits are the one thing the settings draw
differently (`kernels.random`), so the plain Dropout is checked against `nnx.Dropout` instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax import kernels
from tcat2m_jax.config import DataConfig, TransformerConfig, VQConfig
from tcat2m_jax.nn.dropout import Dropout
from tcat2m_jax.nn.mask_transformer import MaskTransformer
from tcat2m_jax.nn.residual_transformer import ResidualTransformer

B, N, K, TEXT = 2, 6, 16, 24
# KCB heads of 64 dims: the 48-dim contact memory takes the narrow-memory fold under "cpu".
VQ = VQConfig(width=32, code_dim=64, num_codes=K, num_quantizers=3, depth=2, kcb_layers=2,
              kcb_heads=1, kcb_ff_dim=32)
TRANSFORMER = TransformerConfig(latent_dim=32, num_layers=2, num_heads=2, ff_dim=48)


def _tokenizer():
    from tcat2m_jax.nn.rvq_vae import RVQVAE
    data = DataConfig()
    model = RVQVAE(VQ, data, rngs=nnx.Rngs(0))
    r = np.random.default_rng(0)
    x = jnp.asarray(r.normal(size=(B, 4 * N, data.feature_dim)), jnp.float32)
    books = jnp.asarray(r.normal(size=(VQ.num_quantizers, K, VQ.code_dim)) * 0.3, jnp.float32)
    w = jnp.asarray(r.normal(size=(B, 4 * N, data.feature_dim)), jnp.float32)

    def loss(m):
        out = m(x, books)
        return jnp.sum(w * out["recon"]) + out["commit_loss"] + jnp.sum(out["z_e"] ** 2) * 1e-3

    return model, loss


def _padding():
    return jnp.zeros((B, N), bool).at[0, -2:].set(True)


def _mask_transformer():
    model = MaskTransformer(TRANSFORMER, num_codes=K, code_dim=20, text_dim=TEXT,
                            rngs=nnx.Rngs(1))
    r = np.random.default_rng(1)
    ids = jnp.asarray(r.integers(0, K + 2, size=(B, N)), jnp.int32)
    cond = jnp.asarray(r.normal(size=(B, TEXT)), jnp.float32)
    w = jnp.asarray(r.normal(size=(B, N, K)), jnp.float32)
    return model, lambda m: jnp.sum(w * m.logits(ids, cond, _padding()))


def _residual_transformer():
    model = ResidualTransformer(TRANSFORMER, num_codes=K, code_dim=20, text_dim=TEXT,
                                num_quantizers=3, rngs=nnx.Rngs(2))
    r = np.random.default_rng(2)
    codes = jnp.asarray(r.integers(0, K, size=(B, N, 3)), jnp.int32)
    q = jnp.asarray([1, 2], jnp.int32)
    cond = jnp.asarray(r.normal(size=(B, TEXT)), jnp.float32)
    w = jnp.asarray(r.normal(size=(B, N, K + 1)), jnp.float32)
    return model, lambda m: jnp.sum(w * m.logits(codes, q, cond, _padding()))


MODELS = {"tokenizer": _tokenizer, "mask_transformer": _mask_transformer,
          "residual_transformer": _residual_transformer}


def _split(name):
    model, loss = MODELS[name]()
    model.eval()
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)
    return params, lambda p: loss(nnx.merge(graphdef, p, rest))


def _value_and_grad(f, params, setting):
    with kernels.using(setting):  # a fresh jit: traced under this setting
        return jax.jit(jax.value_and_grad(f))(params)


@pytest.fixture(scope="module", params=sorted(MODELS))
def model_case(request):
    params, f = _split(request.param)
    return request.param, params, f, _value_and_grad(f, params, "cpu")


def test_cpu_and_plain_kernels_give_the_same_values_and_gradients(model_case):
    name, params, f, (v_cpu, g_cpu) = model_case
    v_plain, g_plain = _value_and_grad(f, params, "plain")
    np.testing.assert_allclose(v_plain, v_cpu, rtol=1e-5, err_msg=name)
    leaves_cpu, leaves_plain = jax.tree.leaves(g_cpu), jax.tree.leaves(g_plain)
    assert len(leaves_cpu) == len(leaves_plain) > 10
    for path_leaf, a, b in zip(jax.tree_util.tree_leaves_with_path(g_cpu), leaves_plain,
                               leaves_cpu, strict=True):
        scale = max(float(np.abs(b).max()), 1e-6)
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * scale,
                                   err_msg=f"{name} {jax.tree_util.keystr(path_leaf[0])}")
    assert sum(float(np.abs(leaf).sum()) for leaf in leaves_cpu) > 0


def test_plain_kernels_support_forward_mode_autodiff(model_case):
    """jax.jvp under "plain" gives the directional derivative grad . t; the CPU forms' custom
    VJPs refuse forward mode."""
    name, params, f, (_, grad) = model_case
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(7), len(leaves))
    tangent = jax.tree.unflatten(treedef, [jax.random.normal(k, x.shape, x.dtype)
                                           for k, x in zip(keys, leaves, strict=True)])
    with kernels.using("plain"):
        _, derivative = jax.jit(lambda p, t: jax.jvp(f, (p,), (t,)))(params, tangent)
    expected = sum(jnp.vdot(g, t) for g, t in zip(jax.tree.leaves(grad), jax.tree.leaves(tangent),
                                                  strict=True))
    np.testing.assert_allclose(derivative, expected, rtol=1e-4, err_msg=name)
    with kernels.using("cpu"), pytest.raises(TypeError, match="forward-mode"):
        jax.jit(lambda p, t: jax.jvp(f, (p,), (t,)))(params, tangent)


def test_plain_dropout_is_nnx_dropout():
    x = jnp.ones((4, 64), jnp.float32)
    ours, theirs = Dropout(0.3, rngs=nnx.Rngs(5)), nnx.Dropout(0.3, rngs=nnx.Rngs(5))
    with kernels.using("plain"):
        a = nnx.jit(lambda m, x: m(x))(ours, x)
    np.testing.assert_array_equal(a, nnx.jit(lambda m, x: m(x))(theirs, x))
    with kernels.using("cpu"):
        c = nnx.jit(lambda m, x: m(x))(Dropout(0.3, rngs=nnx.Rngs(5)), x)
    assert not np.array_equal(a, c)  # the counter hash: another stream of the same key


def test_setting_resolves_by_override_then_environment_then_backend(monkeypatch):
    monkeypatch.delenv(kernels.ENV_VAR, raising=False)
    kernels.set_kernels(None)  # drop this directory's "cpu" pin (its fixture restores it)
    backend = "cpu" if jax.default_backend() == "cpu" else "plain"
    with kernels.using("auto"):
        assert kernels.kernels_setting() == backend
    monkeypatch.setenv(kernels.ENV_VAR, "plain")
    assert kernels.kernels_setting() == "plain" and not kernels.cpu_kernels()
    with kernels.using("cpu"):
        assert kernels.cpu_kernels()
    assert kernels.kernels_setting() == "plain"
    monkeypatch.setenv(kernels.ENV_VAR, "fast")
    with pytest.raises(ValueError, match="TCAT2M_KERNELS: expected one of auto, cpu, plain"):
        kernels.kernels_setting()
    with pytest.raises(ValueError, match="kernels: expected one of auto, cpu, plain, got 'gpu'"):
        kernels.set_kernels("gpu")
