"""Contracts of `tcat2m_jax.ops.tcc`: gradients, hand-computed cycles, exactness of the
formulations, invariances, masks, layouts, stochastic sampling, recompilation, errors."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.ops import tcc

LOSS_TYPES = ["classification", "regression_mse", "regression_mse_var", "regression_huber",
              "regression_huber_var"]


def _x(shape, seed=0, dtype=jnp.float32):
    return jax.random.normal(jax.random.key(seed), shape, dtype)


# ----------------------------------------------------------------------------- pairs

def test_all_ordered_pairs_row_major():
    pairs = tcc.all_ordered_pairs(4)
    assert pairs.dtype == np.int32 and pairs.shape == (12, 2)
    want = [(i, j) for i in range(4) for j in range(4) if i != j]
    assert [tuple(p) for p in pairs] == want
    with pytest.raises(ValueError, match="batch_size"):
        tcc.all_ordered_pairs(1)


# ----------------------------------------------------------------------------- gradients

@pytest.mark.parametrize("loss_type", LOSS_TYPES)
def test_check_grads(loss_type):
    # Huber is C1 only (second derivative jumps at |x| = delta): order 1 for the Huber losses.
    # Jitted: check_grads differentiates through the jit (few compiles instead of many eager
    # op dispatches).
    order = 1 if "huber" in loss_type else 2
    with jax.enable_x64(True):
        embs = _x((3, 4, 3), seed=1, dtype=jnp.float64)
        cycles = jnp.array([[0, 1], [2, 0], [1, 2]])
        mask = jnp.array([[1, 1, 1, 1], [1, 1, 1, 0], [1, 1, 0, 0]], bool)
        similarity = "cosine" if loss_type == "regression_mse" else "l2"

        @jax.jit
        def f(x):
            return tcc.alignment_loss(x, cycles, mask=mask, loss_type=loss_type,
                                      similarity=similarity, temperature=0.5)

        check_grads(f, (embs,), order=order, modes=("rev",), eps=1e-4)


def test_check_grads_three_cycle_cosine():
    with jax.enable_x64(True):
        embs = _x((3, 4, 3), seed=1, dtype=jnp.float64)

        @jax.jit
        def g(u, v):  # a 3-cycle through the single-cycle API
            return tcc.cycle_loss(u, v, via=[embs[2]], similarity="cosine", temperature=0.5)

        check_grads(g, (embs[0], embs[1]), order=2, modes=("rev",), eps=1e-4)


# ----------------------------------------------------------------------------- hand values

def test_identical_well_separated_sequences_cycle_perfectly():
    # Steps far apart (10 * one-hot): every soft neighbour is the step itself, so the cycle
    # returns to its start: classification accuracy 1, mu = i, sigma^2 ~ 0.
    n = 5
    u = 10.0 * jnp.eye(n, 8)
    logits = tcc.cycle_logits(u, u, temperature=0.1)
    np.testing.assert_array_equal(jnp.argmax(logits, -1), jnp.arange(n))
    beta = jax.nn.softmax(logits, -1)
    np.testing.assert_allclose(beta, jnp.eye(n), atol=1e-6)
    # regression_mse: (i/n - mu)^2 ~ 0; classification: the smoothed-target cross-entropy
    # -[(0.9 + 0.1/n) log 1 + (0.1/n) sum_{k != i} log beta_k] with log beta_k = -||u_k-u_i||^2/d/T
    mse = tcc.cycle_loss(u, u, loss_type="regression_mse")
    assert float(mse) < 1e-10
    ce = tcc.cycle_loss(u, u, loss_type="classification", label_smoothing=0.1)
    d2 = 200.0 / 8 / 0.1  # ||u_k - u_i||^2 / D / T for k != i
    np.testing.assert_allclose(ce, 0.1 / n * (n - 1) * d2, rtol=1e-5)


def test_shifted_sequence_regresses_to_the_shift():
    # v = u shifted by one step: the first hop matches u_i to v_{i-1}, the way back to u_i again.
    u = 10.0 * jnp.eye(6, 8)
    v = jnp.roll(u, 1, axis=0)
    logits = tcc.cycle_logits(u, v)
    np.testing.assert_array_equal(jnp.argmax(logits, -1), jnp.arange(6))


# ----------------------------------------------------------------------------- exactness

@pytest.mark.parametrize("similarity", ["l2", "cosine"])
def test_formulations_are_exact_rewritings(similarity):
    # float64: the Gram formulations ("pairs", "gram") equal the direct one (which
    # forms every soft neighbour) to rounding, for 2- and 3-cycles, with masks.
    with jax.enable_x64(True):
        embs = _x((4, 6, 5), seed=2, dtype=jnp.float64)
        mask = jnp.arange(6)[None, :] < jnp.array([6, 4, 5, 3])[:, None]
        pairs = jnp.asarray(tcc.all_ordered_pairs(4))
        tri = jnp.array([[0, 1, 2], [3, 1, 0], [2, 3, 1]])
        kw = dict(mask=mask, similarity=similarity, loss_type="regression_mse_var")

        def all_methods(x):
            out = {}
            methods = ("pairs", "gram", "direct") if similarity == "l2" else (
                "pairs", "direct")
            for m in methods:
                out[m] = jax.value_and_grad(lambda x, m=m: tcc.alignment_loss(
                    x, pairs, method=m, **kw))(x)
            for m in ("gram", "direct"):
                out[f"{m}3"] = jax.value_and_grad(lambda x, m=m: tcc.alignment_loss(
                    x, tri, method=m, **kw))(x)
            if similarity == "l2":
                out["pairs_chunked"] = jax.value_and_grad(lambda x: tcc.alignment_loss(
                    x, pairs, method="pairs", chunk_size=8, **kw))(x)
                out["gram_chunked3"] = jax.value_and_grad(lambda x: tcc.alignment_loss(
                    x, tri, method="gram", chunk_size=2, **kw))(x)
            return out

        out = jax.jit(all_methods)(embs)
        for name, (loss, grad) in out.items():
            ref_loss, ref_grad = out["direct3" if name.endswith("3") else "direct"]
            np.testing.assert_allclose(loss, ref_loss, rtol=1e-12, err_msg=name)
            np.testing.assert_allclose(grad, ref_grad, rtol=0,
                                       atol=1e-12 * np.abs(ref_grad).max(), err_msg=name)


class JitAndEagerAgree(chex.TestCase):
    """`cycle_loss` gives the same value and gradient jitted and eagerly (`alignment_loss` is
    its vmap over cycles; eagerly it is far slower to dispatch, so it is left out)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_cycle_loss(self):
        # float64, so that only a real difference (not float32 reassociation) shows.
        with jax.enable_x64(True):
            u, v = _x((6, 5), seed=11, dtype=jnp.float64), _x((4, 5), seed=12, dtype=jnp.float64)
            mask = jnp.arange(4) < 3
            cycle_fn = jax.value_and_grad(lambda u: tcc.cycle_loss(u, v, v_mask=mask))
            got = self.variant(cycle_fn)(u)
            chex.assert_trees_all_close(got, jax.jit(cycle_fn)(u), rtol=1e-10)
            chex.assert_shape(got[1], u.shape)


# ----------------------------------------------------------------------------- invariances

def test_invariances():
    embs = _x((4, 6, 5), seed=3)
    cycles = jnp.array([[0, 1, 2], [1, 3, 0], [2, 0, 3], [3, 2, 1]])
    perm = jnp.array([2, 0, 3, 1])

    @jax.jit
    def losses(x):
        return dict(
            base=tcc.alignment_loss(x, cycles),
            permuted=tcc.alignment_loss(x, cycles[perm]),
            translated=tcc.alignment_loss(x + 3.0, cycles),
            cos=tcc.alignment_loss(x, cycles, similarity="cosine", normalize_embeddings=True),
            cos_scaled=tcc.alignment_loss(2.5 * x, cycles, similarity="cosine",
                                          normalize_embeddings=True),
            cos_raw=tcc.alignment_loss(x, cycles, similarity="cosine"),
            cos_raw_scaled=tcc.alignment_loss(2.5 * x, cycles, similarity="cosine"),
        )

    out = losses(embs)
    np.testing.assert_allclose(out["permuted"], out["base"], rtol=1e-6)
    np.testing.assert_allclose(out["translated"], out["base"], rtol=1e-4)  # f32 cancellation
    np.testing.assert_allclose(out["cos_scaled"], out["cos"], rtol=1e-6)
    # The raw dot product (official `cosine` without normalize_embeddings) is not invariant.
    assert abs(float(out["cos_raw_scaled"]) - float(out["cos_raw"])) > 1e-3


def test_relabelling_the_batch_relabels_the_cycles():
    embs = _x((4, 6, 5), seed=4)
    perm = np.array([3, 0, 2, 1])  # new batch: embs[perm]; old index k is now inv[k]
    inv = np.argsort(perm)
    cycles = np.asarray(tcc.all_ordered_pairs(4))
    f = jax.jit(tcc.alignment_loss)
    np.testing.assert_allclose(f(embs, cycles), f(embs[perm], inv[cycles]), rtol=1e-6)


# ----------------------------------------------------------------------------- masks

@pytest.mark.parametrize("loss_type", ["classification"])
def test_padded_batch_equals_unpadded_sequences(loss_type):
    lengths = [6, 3, 5]
    embs = _x((3, 6, 4), seed=5)
    # Padding holds garbage that must not matter.
    mask = jnp.arange(6)[None, :] < jnp.array(lengths)[:, None]
    padded = jnp.where(mask[..., None], embs, 1e3)
    cycles = [[0, 1], [2, 0], [0, 2, 1]]

    @jax.jit
    def one_by_one(embs):
        out = []
        for c in cycles:
            seqs = [embs[k, : lengths[k]] for k in c]
            out.append(tcc.cycle_loss(seqs[0], seqs[1], via=seqs[2:], loss_type=loss_type))
        return out

    @jax.jit
    def batched(padded):
        return (tcc.alignment_loss(padded, jnp.array(cycles[:2]), mask=mask,
                                   loss_type=loss_type),
                tcc.alignment_loss(padded, jnp.array(cycles[2:]), mask=mask,
                                   loss_type=loss_type))

    counts = [lengths[c[0]] for c in cycles]
    total = sum(float(v) * k for v, k in zip(one_by_one(embs), counts, strict=True))
    got_pairs, got_tri = batched(padded)
    # The mean over valid start steps: the two calls combined by their step counts.
    got = float(got_pairs) * sum(counts[:2]) + float(got_tri) * counts[2]
    np.testing.assert_allclose(got / sum(counts), total / sum(counts), rtol=1e-5)


# ----------------------------------------------------------------------------- layouts

def test_time_axis_switch():
    z = _x((3, 5, 7), seed=6)  # encoder layout (B, C, T)
    cycles = tcc.all_ordered_pairs(3)

    @jax.jit
    def losses(z):
        return (tcc.alignment_loss(z, cycles, time_axis=1),  # aligns C "steps" of T dims
                tcc.alignment_loss(z, cycles, time_axis=2),  # aligns T steps of C dims
                tcc.alignment_loss(jnp.swapaxes(z, 1, 2), cycles), tcc.alignment_loss(z, cycles))

    official, paper, paper_ref, official_ref = losses(z)
    np.testing.assert_allclose(paper, paper_ref, rtol=1e-6)
    np.testing.assert_allclose(official, official_ref, rtol=1e-6)
    assert abs(float(paper) - float(official)) > 1e-4
    assert tcc.steps_major(z, time_axis=2).shape == (3, 7, 5)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_a_bad_time_axis_is_refused():
    with pytest.raises(ValueError, match="time_axis"):
        tcc.steps_major(jnp.zeros((3, 5, 7)), time_axis=0)


# ----------------------------------------------------------------------------- stochastic

def test_sampling():
    key = jax.random.key(7)
    cycles = tcc.sample_cycles(key, 6, num_cycles=50, cycle_length=3)
    assert cycles.shape == (50, 3) and cycles.dtype == jnp.int32
    assert all(len(set(map(int, c))) == 3 for c in cycles)  # distinct sequences per cycle
    assert len({tuple(map(int, c)) for c in cycles}) > 10  # not all the same cycle
    mask = jnp.arange(8)[None, :] < jnp.array([8, 2, 5])[:, None]
    starts = tcc.sample_starts(key, mask[jnp.zeros(300, int) + jnp.arange(300) % 3])
    lengths = np.array([8, 2, 5])[np.arange(300) % 3]
    assert (np.asarray(starts) < lengths).all() and int(starts.max()) == 7
    np.testing.assert_array_equal(tcc.official_stochastic_cycles(4, 3), [[0, 1, 2]] * 4)
    with pytest.raises(ValueError, match="cycle_length"):
        tcc.sample_cycles(key, 2, num_cycles=3, cycle_length=3)


def test_stochastic_loss_is_a_function_of_its_key():
    embs = _x((4, 6, 5), seed=8)
    f = jax.jit(lambda k, x: tcc.stochastic_alignment_loss(k, x, num_cycles=16, cycle_length=3))
    k1, k2 = jax.random.key(1), jax.random.key(2)
    assert float(f(k1, embs)) == float(f(k1, embs))
    assert float(f(k1, embs)) != float(f(k2, embs))
    # official=True: all cycles are [0, 1]; with the key's start frames it is alignment_loss.
    @jax.jit
    def official(key, embs):
        got = tcc.stochastic_alignment_loss(key, embs, num_cycles=5, official=True)
        starts = tcc.sample_starts(jax.random.split(key)[1], jnp.ones((5, 6), bool))
        return got, tcc.alignment_loss(embs, tcc.official_stochastic_cycles(5, 2),
                                       starts=starts)

    got, want = official(jax.random.key(3), embs)
    np.testing.assert_allclose(got, want, rtol=1e-6)


# ----------------------------------------------------------------------------- jit

def test_second_call_does_not_recompile():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(x, cycles):
        return jax.value_and_grad(lambda x: tcc.alignment_loss(x, cycles))(x)

    cycles = jnp.asarray(tcc.all_ordered_pairs(3))
    jax.block_until_ready(step(_x((3, 4, 5), seed=9), cycles))
    jax.block_until_ready(step(_x((3, 4, 5), seed=10), cycles[::-1]))


# ----------------------------------------------------------------------------- errors

@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_input_errors():
    embs = _x((3, 4, 5))
    cycles = tcc.all_ordered_pairs(3)
    with pytest.raises(ValueError, match="loss_type"):
        tcc.alignment_loss(embs, cycles, loss_type="regression")
    with pytest.raises(ValueError, match="similarity"):
        tcc.alignment_loss(embs, cycles, similarity="dot")
    with pytest.raises(ValueError, match="temperature"):
        tcc.alignment_loss(embs, cycles, temperature=0.0)
    with pytest.raises(ValueError, match=r"mask: expected shape \(3, 4\)"):
        tcc.alignment_loss(embs, cycles, mask=jnp.ones((3, 5), bool))
    with pytest.raises(ValueError, match=r"cycles: expected an integer \[P, L\]"):
        tcc.alignment_loss(embs, jnp.array([0, 1]))
    with pytest.raises(ValueError, match=r"starts: expected shape \(6,\)"):
        tcc.alignment_loss(embs, cycles, starts=jnp.zeros(3, int))
    with pytest.raises(ValueError, match="method='pairs' needs 2-cycles"):
        tcc.alignment_loss(embs, jnp.array([[0, 1, 2]]), method="pairs")
    with pytest.raises(ValueError, match="method"):
        tcc.alignment_loss(embs, cycles, method="fast")
    with pytest.raises(ValueError, match=r"embs: expected a 3-D"):
        tcc.alignment_loss(embs[0], cycles)
    with pytest.raises(ValueError, match=r"v: expected \[steps, 5\]"):
        tcc.cycle_loss(embs[0], embs[1, :, :2])


# ----------------------------------------------------------------------------- parameter object

def test_one_parameter_object_for_both_losses_and_the_config():
    """`TCCLoss` (or the `TCCConfig` that extends it) passed whole gives what its fields spelled
    as keywords give; keywords replace fields of a passed object; unknown names are refused."""
    from tcat2m_jax.config import TCCConfig

    embs, cycles = _x((3, 4, 5), seed=3), tcc.all_ordered_pairs(3)
    params = tcc.TCCLoss(loss_type="regression_huber_var", similarity="cosine", temperature=0.3,
                         huber_delta=0.2, normalize_embeddings=True)
    config = TCCConfig(loss_type="regression_huber_var", similarity="cosine", temperature=0.3,
                       huber_delta=0.2, normalize_embeddings=True, layout="all_pairs")
    assert isinstance(config, tcc.TCCLoss)
    spelled = dict(loss_type="regression_huber_var", similarity="cosine", temperature=0.3,
                   huber_delta=0.2, normalize_embeddings=True)

    @jax.jit
    def losses(x):
        return dict(params=tcc.alignment_loss(x, cycles, params),
                    config=tcc.alignment_loss(x, cycles, config),
                    spelled=tcc.alignment_loss(x, cycles, **spelled),
                    default=tcc.alignment_loss(x, cycles),
                    replaced=tcc.alignment_loss(x, cycles, params, temperature=0.1,
                                                loss_type="regression_mse_var", similarity="l2",
                                                huber_delta=0.1, normalize_embeddings=False),
                    cycle=tcc.cycle_loss(x[0], x[1], params),
                    cycle_spelled=tcc.cycle_loss(x[0], x[1], **spelled))

    out = losses(embs)
    assert float(out["params"]) == float(out["config"]) == float(out["spelled"])
    assert float(out["replaced"]) == float(out["default"]) != float(out["params"])
    assert float(out["cycle"]) == float(out["cycle_spelled"])
    with pytest.raises(ValueError, match=r"TCC loss: unknown parameters \['temprature'\]"):
        tcc.alignment_loss(embs, cycles, temprature=0.2)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_params_of_the_wrong_type_are_refused():
    embs = _x((3, 4, 5), seed=3)
    with pytest.raises(ValueError, match="params: expected a TCCLoss, got dict"):
        tcc.cycle_loss(embs[0], embs[1], {"temperature": 0.2})


# ----------------------------------------------------------------------------- variance eps

def test_variance_eps_bounds_a_peaked_wrong_neighbour():
    """The "_var" losses divide by the soft neighbour's variance plus `variance_eps`: a
    neighbour peaked (logits x 1000) on the wrong step costs ~resid^2 / 1e-8 at the official
    1e-8 (what sent the CPU quality config's tokenizer to NaN, docs/quality.md), resid^2 / eps
    with a larger eps; and the gradient that widens the neighbour stays (no clamp)."""
    from tcat2m_jax.ops.tcc_terms import step_terms

    kw = dict(loss_type="regression_mse_var", label_smoothing=0.0, variance_lambda=1e-3,
              huber_delta=0.1, normalize_indices=True, mask=None)
    starts = jnp.array([0])
    peaked = 1000.0 * jax.nn.one_hot(jnp.array([[3]]), 4)[0]   # all mass on step 3, start 0
    resid2 = (3 / 4) ** 2
    official = float(step_terms(peaked, starts, **kw)[0])
    bounded = float(step_terms(peaked, starts, **kw, variance_eps=1e-3)[0])
    assert official > 1e7
    assert bounded == pytest.approx(resid2 / 1e-3 + 1e-3 * np.log(1e-3), rel=1e-4)
    with jax.enable_x64(True):   # the widening gradient: d loss / d logits is nonzero
        logits = jnp.asarray(5.0 * jax.nn.one_hot(jnp.array([[3]]), 4)[0], jnp.float64)
        g = jax.grad(lambda x: step_terms(x, starts, **kw, variance_eps=1e-3).sum())(logits)
        assert float(jnp.abs(g).max()) > 1e-3
        check_grads(lambda x: step_terms(x, starts, **kw, variance_eps=1e-3).sum(), (logits,),
                    order=2, modes=("rev",), eps=1e-4)
    with pytest.raises(ValueError, match="variance_eps: expected > 0"):
        tcc.TCCLoss(variance_eps=0.0)
