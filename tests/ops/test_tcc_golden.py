"""Parity of `tcat2m_jax.ops.tcc` with the official PyTorch TCC loss on the golden fixtures.

Expected values: `tests/fixtures/golden/tcc_*.npz`, produced by running the official TCA-T2M code
(Giat995/TCA-T2M @ 2afa644, torch 2.13.0+cpu; see the golden README, section "TCC"):
`compute_alignment_loss` (deterministic all-pairs path), its stochastic path with the recorded
start frames `in/n_idx`, and `align_pair_of_sequences`. Loss and autograd gradient, float32 and
float64 (the official float64 path forms labels / normalised steps in float32: reproduced with
`label_dtype=jnp.float32`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.ops import tcc

DETERMINISTIC = [
    f"tcc_{lt}_{sim}_{shape}"
    for shape in ("B4N8D16", "B3N12D5")
    for lt in ("classification", "regression_mse", "regression_mse_var", "regression_huber")
    for sim in ("l2", "cosine")
] + ["tcc_classification_l2_B4N8D16_normemb", "tcc_regression_mse_cosine_B4N8D16_normemb"]

STOCHASTIC = [
    "tcc_stochastic_classification_l2_cl2",
    "tcc_stochastic_regression_mse_l2_cl2",
    "tcc_stochastic_regression_mse_var_cosine_cl3",
]


def _cfg(g):
    def s(k):
        return str(g[f"cfg/{k}"])
    return dict(loss_type=s("loss_type"), similarity=s("similarity_type"),
                temperature=float(s("temperature")), label_smoothing=float(s("label_smoothing")),
                variance_lambda=float(s("variance_lambda")), huber_delta=float(s("huber_delta")),
                normalize_indices=s("normalize_indices") == "True")


def _loss_and_grad(embs, cycles, **kw):
    return jax.jit(jax.value_and_grad(lambda x: tcc.alignment_loss(x, cycles, **kw)))(embs)


def _assert_grad_close(got, want, rtol):
    # Gradient entries span orders of magnitude; compare relative to the largest one.
    np.testing.assert_allclose(got, want, rtol=0, atol=rtol * np.abs(want).max())


@functools.cache
def _official_group(golden_dir: str, shape: str, normemb: bool, f64: bool):
    """Loss and grad of every fixture of one shape in ONE jitted program (compiles are the cost
    of this file: one per group instead of one per fixture). Returns {name: (loss, grad)}."""
    suffix = "_normemb" if normemb else ""
    names = [k for k in DETERMINISTIC if k.endswith(f"{shape}{suffix}")]
    data = {k: dict(np.load(f"{golden_dir}/{k}.npz")) for k in names}
    embs = data[names[0]][f"in/embs{'_f64' if f64 else ''}"]
    for k in names:  # every fixture of a group has the same input (same seed)
        np.testing.assert_array_equal(data[k]["in/embs"], data[names[0]]["in/embs"])
    cycles = tcc.all_ordered_pairs(embs.shape[0])
    extra = dict(label_dtype=jnp.float32) if f64 else {}

    def all_losses(x):
        return {k: jax.value_and_grad(lambda x, k=k: tcc.alignment_loss(
            x, cycles, normalize_embeddings=normemb, **_cfg(data[k]), **extra))(x)
            for k in names}

    with jax.enable_x64(f64):
        return jax.tree.map(np.asarray, jax.jit(all_losses)(jnp.asarray(embs)))


def _official(golden, name, f64):
    golden(name)  # skips when the fixture is absent
    from tests.conftest import GOLDEN
    normemb = name.endswith("normemb")
    shape = name.split("_")[-2] if normemb else name.split("_")[-1]
    return _official_group(str(GOLDEN), shape, normemb, f64)[name]


@pytest.mark.parametrize("name", DETERMINISTIC)
def test_all_pairs_matches_official_f32(golden, name):
    g = golden(name)
    loss, grad = _official(golden, name, f64=False)
    assert loss.dtype == np.float32
    # docs/design.md section 9: 1e-5 in float32.
    np.testing.assert_allclose(loss, g["out/loss"], rtol=1e-5)
    _assert_grad_close(grad, g["out/grad_embs"], 1e-5)


@pytest.mark.parametrize("name", DETERMINISTIC)
def test_all_pairs_matches_official_f64(golden, name):
    g = golden(name)
    assert g["in/embs_f64"].dtype == np.float64
    loss, grad = _official(golden, name, f64=True)
    assert loss.dtype == np.float64
    np.testing.assert_allclose(loss, g["out/loss_f64"], rtol=1e-12)
    # Huber f64 grads: the harness cast the float32 target to float64 (README note), the same
    # numbers as `label_dtype=float32` here.
    _assert_grad_close(grad, g["out/grad_embs_f64"], 1e-12)


@pytest.mark.parametrize("method", ["gram", "direct"])
def test_other_formulations_match_official(golden, method):
    g = golden("tcc_regression_mse_var_l2_B4N8D16")
    embs = jnp.asarray(g["in/embs"])
    loss, grad = _loss_and_grad(embs, tcc.all_ordered_pairs(4), method=method, **_cfg(g))
    np.testing.assert_allclose(loss, g["out/loss"], rtol=1e-5)
    _assert_grad_close(grad, g["out/grad_embs"], 1e-5)


@pytest.mark.parametrize("name", STOCHASTIC)
def test_stochastic_path_matches_official(golden, name):
    g = golden(name)
    num_cycles, length = int(g["cfg/num_cycles"]), int(g["cfg/cycle_length"])
    cycles = tcc.official_stochastic_cycles(num_cycles, length)
    # The official cycles are the recorded ones without the closing index (README semantics).
    np.testing.assert_array_equal(cycles, g["aux/cycles"][:, :-1])
    embs = jnp.asarray(g["in/embs"])
    loss, grad = _loss_and_grad(embs, cycles, starts=jnp.asarray(g["in/n_idx"], jnp.int32),
                                **_cfg(g))
    np.testing.assert_allclose(loss, g["out/loss"], rtol=1e-5)
    _assert_grad_close(grad, g["out/grad_embs"], 1e-5)


def test_pair_logits_match_official(golden):
    g = golden("tcc_align_pair")
    for suffix, dtype in (("", jnp.float32), ("_f64", jnp.float64)):
        with jax.enable_x64(dtype == jnp.float64):
            embs = jnp.asarray(g[f"in/embs{suffix}"])
            assert embs.dtype == dtype
            rtol = 1e-5 if dtype == jnp.float32 else 1e-12
            for sim, key in (("l2", "pair01_logits"), ("cosine", "pair01_logits_cosine")):
                got = tcc.cycle_logits(embs[0], embs[1], similarity=sim, temperature=0.1)
                want = g[f"out/{key}{suffix}"]
                np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.abs(want).max())
            # All-pairs rows, pair (i, j) row-major: `efficient_align_pair_of_sequences`.
            pairs = tcc.all_ordered_pairs(embs.shape[0])
            got = jax.vmap(tcc.cycle_logits)(embs[pairs[:, 0]], embs[pairs[:, 1]])
            want = g[f"out/allpairs_logits{suffix}"]
            np.testing.assert_allclose(got.reshape(want.shape), want, rtol=rtol,
                                       atol=rtol * np.abs(want).max())
            labels = np.tile(np.eye(embs.shape[1]), (len(pairs), 1))
            np.testing.assert_array_equal(g[f"out/allpairs_labels{suffix}"], labels)
