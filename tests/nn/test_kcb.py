"""Contract tests of `tcat2m_jax.nn.kcb` (contact features and the kinematic constraint block).

Golden fixtures rvqvae_rcond_t2m / rvqvae_rcond_kit: the official `RVQVAE.get_rcond` (Giat995/
TCA-T2M @ 2afa644, torch 2.13.0 CPU) on (2, 64, C) features whose foot heights straddle the
official thresholds. The full KCB forward is checked against rvqvae_frb in test_rvq_vae.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.nn.kcb import (
    OFFICIAL_THRESHOLDS,
    KinematicConstraintBlock,
    blend_weights,
    contact_features,
    physical_thresholds,
    window_starts,
)

TOL = 1e-5


@pytest.mark.parametrize("name,joints", [("rvqvae_rcond_t2m", 22), ("rvqvae_rcond_kit", 21)])
def test_contact_features_match_official_get_rcond(golden, name, joints):
    # Fixtures: rvqvae_rcond_t2m (J=22) and rvqvae_rcond_kit (J=21), official get_rcond.
    g = golden(name)
    out = jax.jit(lambda x: contact_features(x, joints, thresholds=OFFICIAL_THRESHOLDS))(
        jnp.asarray(g["in/x"]))
    ref = g["out/r_cond"]
    assert 0 < ref[..., :12].mean() < 1  # the fixture exercises both label values
    np.testing.assert_array_equal(out[..., :12], ref[..., :12])
    np.testing.assert_allclose(out, ref, atol=TOL, rtol=TOL)


def _tiny(**kw):
    return KinematicConstraintBlock(263, 22, 16, num_layers=1, num_heads=2, ff_dim=32,
                                    dropout=0.0, rngs=nnx.Rngs(0), **kw)


def test_paper_mode_denormalises_and_uses_physical_floor(shared_data):
    kcb = _tiny()
    mean = jnp.asarray(np.load(shared_data / "humanml3d" / "Mean.npy"), jnp.float32)
    std = jnp.asarray(np.load(shared_data / "humanml3d" / "Std.npy"), jnp.float32)
    raw = np.load(shared_data / "humanml3d" / "new_joint_vecs" / "012314.npy")[:64]
    x = (jnp.asarray(raw, jnp.float32) - mean[None]) / std[None]
    cond = jax.jit(lambda x: kcb.conditions(x, mean, std))(x[None])
    direct = contact_features(jnp.asarray(raw, jnp.float32)[None], 22,
                              thresholds=physical_thresholds("humanml3d", 20.0))
    np.testing.assert_allclose(cond, direct, atol=1e-4)
    joints = np.load(shared_data / "humanml3d" / "new_joints" / "012314.npy")[:64]
    np.testing.assert_allclose(cond[0, :, 24:36], joints[:, [7, 8, 10, 11]].reshape(64, 12),
                               atol=1e-4)  # positions are the real foot joints
    toe_contact = np.asarray(cond[0, :, 6:12:3])  # toe labels of a walking clip
    assert 0.05 < toe_contact.mean() < 0.95


def test_batch_attention_switch():
    x = jax.random.normal(jax.random.key(0), (3, 8, 263)) * 0.3
    perm = jnp.array([2, 0, 1])
    for official in (False, True):
        kcb = _tiny(official_batch_attention=official, official_normalized=True)
        kcb.eval()
        fn = nnx.jit(lambda m, x: m(x))
        y, y_perm, y0 = fn(kcb, x), fn(kcb, x[perm]), None
        np.testing.assert_allclose(y_perm, y[perm], atol=1e-5)  # equivariant either way
        y0 = nnx.jit(lambda m, x: m(x))(kcb, x[:1])
        # Within-clip attention: a clip's output does not depend on the rest of the batch;
        # official batch-axis attention: it does.
        assert np.allclose(y0[0], y[0], atol=1e-5) == (not official)


def test_window_starts_cover_the_clip_half_a_window_apart():
    assert window_starts(196, 64) == (0, 32, 64, 96, 128, 132)
    assert window_starts(96, 64) == (0, 32)
    assert window_starts(65, 64) == (0, 1)
    for t in (65, 100, 196):
        covered = np.zeros(t, int)
        for s in window_starts(t, 64):
            covered[s:s + 64] += 1
        assert covered.min() >= 1 and window_starts(t, 64)[-1] == t - 64
    with pytest.raises(ValueError, match=r"window: expected in \[1, 64\) frames, got 64"):
        window_starts(64, 64)
    w = blend_weights(8)
    assert w.tolist() == [1, 2, 3, 4, 4, 3, 2, 1]


def test_windowed_block_blends_the_windows_it_trains_on():
    x = jax.random.normal(jax.random.key(1), (2, 40, 263)) * 0.3
    whole = _tiny()
    whole.eval()
    windowed = _tiny(window=16)
    windowed.eval()
    fn = nnx.jit(lambda m, x: m(x))
    # No longer than the window: the whole clip at once, as in training.
    np.testing.assert_allclose(fn(windowed, x[:, :16]), fn(whole, x[:, :16]), atol=1e-6)
    # Longer: the blend of the block on each window alone (an independent reference).
    starts = window_starts(40, 16)
    w = np.asarray(blend_weights(16), np.float64)
    num, den = np.zeros((2, 40, 263)), np.zeros(40)
    for s in starts:
        num[:, s:s + 16] += np.asarray(fn(whole, x[:, s:s + 16]), np.float64) * w[None, :, None]
        den[s:s + 16] += w
    y = np.asarray(fn(windowed, x))
    np.testing.assert_allclose(y, num / den[None, :, None], atol=1e-5)
    # Local: the first frames do not see the end of the clip; whole-clip attention does.
    x2 = x.at[:, 32:].add(1.0)
    np.testing.assert_allclose(fn(windowed, x2)[:, :8], y[:, :8], atol=1e-6)
    assert not np.allclose(fn(whole, x2)[:, :8], fn(whole, x)[:, :8], atol=1e-4)
    # The official batch-axis attention has no time window.
    assert _tiny(window=16, official_batch_attention=True).window is None


def test_bad_input():
    with pytest.raises(ValueError, match="feature_dim: expected 12\\*joints_num-1 = 263"):
        KinematicConstraintBlock(262, 22, 16, num_layers=1, num_heads=2, rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match=r"motion: expected \[B, T, 263\]"):
        _tiny()(jnp.zeros((1, 4, 251)))
