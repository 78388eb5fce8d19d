"""Contract tests of `tcat2m_jax.ops.losses` (smooth-L1 reconstruction terms).

Expected values: the formula of `torch.nn.SmoothL1Loss` (PyTorch 2.x documentation, beta 1,
reduction mean), computed independently in float64 numpy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tcat2m_jax.ops.losses import reconstruction_loss, ric_slice, root_drift, smooth_l1


def _np_smooth_l1(d, beta=1.0):
    d = np.abs(d)
    return np.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta)


def test_smooth_l1_matches_formula_and_gradients():
    x = jax.random.normal(jax.random.key(0), (2, 5, 263)) * 2
    y = jax.random.normal(jax.random.key(1), (2, 5, 263))
    with jax.enable_x64(True):
        ref = _np_smooth_l1(np.asarray(x, np.float64) - np.asarray(y, np.float64), 0.5)
        np.testing.assert_allclose(smooth_l1(x, y, beta=0.5), ref, rtol=1e-6, atol=1e-7)
        # Smooth away from the kink |d| = beta: gradients against finite differences.
        a = jnp.asarray([0.1, -0.3, 2.0, -1.7], jnp.float64)
        check_grads(lambda a: jnp.sum(smooth_l1(a, jnp.zeros_like(a), beta=1.0)), (a,),
                    order=2, modes=("rev",))


def test_reconstruction_loss_terms():
    x = jax.random.normal(jax.random.key(2), (2, 4, 263))
    y = jax.random.normal(jax.random.key(3), (2, 4, 263))
    out = jax.jit(lambda x, y: reconstruction_loss(x, y, joints_num=22))(x, y)
    per = _np_smooth_l1(np.asarray(x, np.float64) - np.asarray(y, np.float64))
    np.testing.assert_allclose(out["recon"], per.mean(), rtol=1e-5)
    np.testing.assert_allclose(out["ric"], per[..., 4:67].mean(), rtol=1e-5)
    np.testing.assert_allclose(out["total"], per.mean() + 0.5 * per[..., 4:67].mean(), rtol=1e-5)
    assert ric_slice(21) == slice(4, 64)
    # Changing features outside the ric slice leaves the ric term unchanged.
    x2 = x.at[..., 100:].add(3.0)
    np.testing.assert_allclose(reconstruction_loss(x2, y, joints_num=22)["ric"], out["ric"],
                               rtol=1e-6)


def test_mask_ignores_padded_frames():
    x = jax.random.normal(jax.random.key(4), (2, 4, 251))
    y = jax.random.normal(jax.random.key(5), (2, 4, 251))
    mask = jnp.array([[True, True, True, False], [True, False, False, False]])
    a = reconstruction_loss(x, y, joints_num=21, mask=mask)
    b = reconstruction_loss(x.at[0, 3].add(9.0).at[1, 1:].add(5.0), y, joints_num=21, mask=mask)
    np.testing.assert_allclose(a["total"], b["total"], rtol=1e-6)
    per = _np_smooth_l1(np.asarray(x) - np.asarray(y))
    np.testing.assert_allclose(a["recon"], per[np.asarray(mask)].mean(), rtol=1e-5)


def test_root_drift_is_the_error_of_the_running_sums():
    x = jax.random.normal(jax.random.key(6), (2, 6, 263))
    y = jax.random.normal(jax.random.key(7), (2, 6, 263))
    d = np.cumsum(np.asarray(x, np.float64)[..., :3] - np.asarray(y, np.float64)[..., :3], 1)
    np.testing.assert_allclose(jax.jit(root_drift)(x, y), _np_smooth_l1(d).mean(), rtol=1e-5)
    # A constant bias b on the rotation velocity drifts b * t: what a per-frame loss weighs
    # the same as zero-mean noise of the same size weighs more with every frame.
    bias = y.at[..., 0].add(0.1)
    t = np.arange(1, 7)
    np.testing.assert_allclose(root_drift(bias, y), _np_smooth_l1(0.1 * t).sum() / 18, rtol=1e-5)
    flip = y.at[..., 0].add(0.1 * (-1.0) ** jnp.arange(6)[None, :])
    assert root_drift(flip, y) < root_drift(bias, y) / 5
    # Only channels 0:3 count; padded frames add nothing to the sums.
    np.testing.assert_allclose(root_drift(x.at[..., 3:].add(5.0), x), 0.0, atol=1e-7)
    mask = jnp.array([[True] * 4 + [False] * 2, [True] * 6])
    np.testing.assert_allclose(root_drift(x.at[0, 4:].add(7.0), y, mask=mask),
                               root_drift(x, y, mask=mask), rtol=1e-6)
    with jax.enable_x64(True):
        a = jax.random.normal(jax.random.key(8), (1, 5, 263), jnp.float64) * 0.2
        check_grads(lambda a: root_drift(a, jnp.zeros_like(a)), (a,), order=2, modes=("rev",))
    out = reconstruction_loss(x, y, joints_num=22, root_weight=0.3)
    np.testing.assert_allclose(out["total"], out["recon"] + 0.5 * out["ric"] + 0.3 * out["root"],
                               rtol=1e-6)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_input_messages():
    with pytest.raises(ValueError, match="pred/target: expected equal shapes"):
        smooth_l1(jnp.zeros((2, 3)), jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="beta: expected > 0"):
        smooth_l1(jnp.zeros(2), jnp.zeros(2), beta=0.0)
    with pytest.raises(ValueError, match=r"pred: expected \[B, T, 263\] for joints_num=22"):
        reconstruction_loss(jnp.zeros((1, 2, 251)), jnp.zeros((1, 2, 251)), joints_num=22)
    with pytest.raises(ValueError, match=r"mask: expected \[B, T\] = \(1, 2\)"):
        reconstruction_loss(jnp.zeros((1, 2, 263)), jnp.zeros((1, 2, 263)), joints_num=22,
                            mask=jnp.ones((2, 1), bool))
    with pytest.raises(ValueError, match=r"mask: expected \[B, T\] = \(1, 2\)"):
        root_drift(jnp.zeros((1, 2, 263)), jnp.zeros((1, 2, 263)), mask=jnp.ones((2, 1), bool))
