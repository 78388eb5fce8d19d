"""Data parallelism: 8 (forced host) devices give the loss and update of 1 device."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tcat2m_jax.train.sharding import check_batch_divisible, data_mesh

HERE = Path(__file__).parent
ROOT = HERE.parents[1]

SCRIPT = r"""
import sys
sys.path.insert(0, sys.argv[1])
import chex
chex.set_n_cpu_devices(8)  # before JAX starts its backend
import jax, numpy as np
from _micro import micro_config, random_batch
from tcat2m_jax.train.sharding import data_mesh, replicate, replicated, shard_batch
from tcat2m_jax.nn.build import build_tokenizer
from tcat2m_jax.train.vq_step import init_vq_state, make_vq_step
assert len(jax.devices()) == 8, jax.devices()
config = micro_config()
out = {}
for n in (1, 8):
    mesh = data_mesh(jax.devices()[:n])
    model_def, state = init_vq_state(build_tokenizer(config), config)
    state = replicate(state, mesh)
    batch = random_batch(config)
    batch = {"motion": shard_batch(batch["motion"], mesh),
             "cycles": jax.device_put(batch["cycles"], replicated(mesh))}
    assert len(batch["motion"].sharding.device_set) == n
    step = make_vq_step(model_def, config, mesh=mesh, donate=False)
    before = [np.asarray(x) for x in jax.tree.leaves(state.params)]
    new, metrics = step(state, batch)
    out[f"loss{n}"] = np.asarray(metrics["loss"])
    out[f"lr{n}"] = np.asarray(metrics["lr"])
    out[f"codebook{n}"] = np.asarray(new.extras["codebooks"].codebook)
    for i, (x, x0) in enumerate(zip(jax.tree.leaves(new.params), before, strict=True)):
        out[f"update{n}_{i}"] = np.asarray(x) - x0
np.savez(sys.argv[2], **out)
"""


@pytest.mark.slow  # child processes
def test_eight_devices_match_one(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_backend_optimization_level=0",  # 3x faster compiles
               JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    out = tmp_path / "out.npz"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(HERE), str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = np.load(out)
    np.testing.assert_allclose(r["loss8"], r["loss1"], rtol=1e-5)
    np.testing.assert_allclose(r["codebook8"], r["codebook1"], rtol=1e-5, atol=1e-6)
    n = len([k for k in r.files if k.startswith("update1_")])
    assert n > 4
    lr = float(r["lr1"])
    for i in range(n):
        # Only the order of the batch reductions differs. Adam's first step is ~lr * sign(g),
        # so where |g| is at the eps scale a last-bit change of g moves the update by a
        # fraction of lr: compare the updates to 1% of one step.
        u1, u8 = r[f"update1_{i}"], r[f"update8_{i}"]
        assert np.abs(u1).max() > 0.1 * lr  # the step did move the parameters
        np.testing.assert_allclose(u8, u1, rtol=1e-3, atol=1e-2 * lr)


def test_batch_must_divide_over_devices():
    import jax

    mesh = data_mesh(jax.devices()[:1])
    check_batch_divisible(5, mesh)  # one device: anything goes
    fake = type("M", (), {"shape": {"data": 8}})()
    try:
        check_batch_divisible(12, fake)
    except ValueError as e:
        assert "batch_size: expected a multiple of the 8 devices" in str(e)
    else:
        raise AssertionError("no error for 12 rows over 8 devices")
