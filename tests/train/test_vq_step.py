"""The tokenizer train step: one compilation, the loss of docs/design.md section 3, EMA
codebooks."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.nn.build import build_tokenizer
from tcat2m_jax.train.schedules import learning_rate_schedule
from tcat2m_jax.train.vq_step import init_vq_state, make_vq_step

sys.path.insert(0, str(Path(__file__).parent))
from _micro import micro_config, random_batch  # noqa: E402


@pytest.fixture(scope="module")
def two_steps():
    config = micro_config(use_kcb=False, root_weight=0.05)  # every term of the loss on
    model_def, state = init_vq_state(build_tokenizer(config), config)
    params0 = jax.tree.map(np.asarray, state.params)
    step = make_vq_step(model_def, config)
    state, m1 = step(state, random_batch(config, 0))
    state, m2 = step(state, random_batch(config, 1))  # new data, same shapes
    return config, params0, state, jax.device_get(m1), jax.device_get(m2), step


def test_second_step_does_not_recompile(two_steps):
    *_, step = two_steps
    assert step._cache_size() == 1


def test_loss_is_the_weighted_sum_of_its_terms(two_steps):
    config, _, _, m1, m2, _ = two_steps
    tr = config.vq_train
    for m in (m1, m2):
        want = (tr.recon_weight * m["recon"] + tr.ric_weight * m["ric"]
                + tr.root_weight * m["root"]
                + tr.commit_weight * m["commit"] + tr.tcc_weight * m["tcc"])
        np.testing.assert_allclose(m["loss"], want, rtol=1e-5)
        assert all(np.isfinite(v) for v in m.values())
        assert m["tcc"] > 0 and m["recon"] > 0 and m["root"] > 0
        assert 1 <= m["num_active"] <= config.vq.num_quantizers


def test_state_advances(two_steps):
    config, params0, state, m1, m2, _ = two_steps
    assert int(state.step) == 2
    assert bool(jnp.all(state.extras["codebooks"].initialized))  # filled by step 1's batch
    assert float(jnp.abs(state.extras["codebooks"].codebook).sum()) > 0
    moved = [not np.array_equal(a, np.asarray(b))
             for a, b in zip(jax.tree.leaves(params0), jax.tree.leaves(state.params),
                             strict=True)]
    assert all(moved)
    sched = learning_rate_schedule(config.vq_train)
    np.testing.assert_allclose([m1["lr"], m2["lr"]], [sched(0), sched(1)], rtol=1e-6)


def test_bad_batch_shape_message(two_steps):
    config, *_ = two_steps
    model_def, state = init_vq_state(build_tokenizer(config), config)
    step = make_vq_step(model_def, config, donate=False)
    batch = random_batch(config)
    batch["motion"] = batch["motion"][..., :100]
    with pytest.raises(ValueError, match=r"x: expected \[B, T, 263\]"):
        step(state, batch)


def test_two_tokenizers_get_their_own_step_and_evaluation():
    """Equal loss settings, another graph (the KCB off / on): another compiled step and
    evaluation for each (the compile caches are keyed by the model's graph, `vq_model_key`)."""
    from tcat2m_jax.train.step_builder import eval_hook
    from tcat2m_jax.train.vq_step import vq_batch_metrics, vq_model_key

    base = micro_config(use_kcb=False)
    motion = random_batch(base)["motion"][:2]
    steps = []
    for config in (base, micro_config(use_kcb=True)):
        model_def, state = init_vq_state(build_tokenizer(config), config)
        steps.append(make_vq_step(model_def, config, donate=False))
        evaluate = eval_hook(vq_batch_metrics, [motion], model_def=model_def,
                             model_key=vq_model_key(config),
                             static={"joints_num": config.data.joints_num})
        assert np.isfinite(evaluate(state, 0)["mpjpe_mm"])
    assert steps[0] is not steps[1]
    assert make_vq_step(model_def, config.replace(vq_train={"num_steps": 99}),
                        donate=False) is steps[1]  # a loop-only field: the same step
