"""The root's ground-plane shift that holds the planted feet: a glide on planted feet is undone,
one planted foot is followed, the standing foot outweighs a creeping one, no planted foot (or
the up axis) gets no shift, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.motion.root_follow import root_follow_shift


def _feet(frames: int, velocity) -> np.ndarray:
    """`[T, 2, 2, 3]` heel and toe of two feet, each foot moving by its `velocity [2, 3]`."""
    rest = np.array([[[0.1, 0.06, 0.0], [0.1, 0.0, 0.15]], [[-0.1, 0.06, 0.0], [-0.1, 0.0, 0.15]]])
    t = np.arange(frames)[:, None, None, None]
    return rest + t * np.asarray(velocity, np.float64)[None, :, None, :]


def test_a_glide_on_planted_feet_is_undone():
    v = np.array([0.04, 0.02, -0.01])  # the up axis (y) part is left alone
    feet = _feet(30, [v, v])
    shift = root_follow_shift(feet, np.ones((30, 2, 2), bool), blend=0)
    np.testing.assert_allclose(shift, -np.arange(30)[:, None] * (v * [1, 0, 1]), atol=1e-12)
    # Eased: the same total away from the ends (a constant velocity is kept by the average).
    eased = root_follow_shift(feet, np.ones((30, 2, 2), bool), blend=4)
    np.testing.assert_allclose(eased, shift, atol=1e-12)


def test_one_planted_foot_is_followed_and_no_planted_foot_gives_no_shift():
    feet = _feet(20, [[0.03, 0.0, 0.0], [0.0, 0.0, 0.05]])
    planted = np.zeros((20, 2, 2), bool)
    planted[5:12, 1] = True  # the right foot only, frames 5..11 (steps 5..10)
    shift = root_follow_shift(feet, planted, blend=0)
    expected = np.zeros((20, 3))
    expected[6:12, 2] = -0.05 * np.arange(1, 7)
    expected[12:, 2] = -0.05 * 6
    np.testing.assert_allclose(shift, expected, atol=1e-12)
    assert np.array_equal(root_follow_shift(feet, np.zeros((20, 2, 2), bool)), np.zeros((20, 3)))
    # Eased, the correction is spread over neighbouring steps, its total the same.
    eased = root_follow_shift(feet, planted, blend=3)
    np.testing.assert_allclose(eased[-1], expected[-1], atol=1e-12)
    assert np.abs(np.diff(eased[:, 2])).max() < 0.05 - 1e-3


def test_the_standing_foot_outweighs_a_creeping_one():
    # Left foot still, right foot creeping 2 cm per frame, both "planted": the body stays.
    feet = _feet(10, [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])
    shift = root_follow_shift(feet, np.ones((10, 2, 2), bool), blend=0, still=0.005)
    creep = 0.02 * 0.005**2 / (0.005**2 + 0.025**2)  # weights 1 / (|drift| + still)^2
    np.testing.assert_allclose(shift[:, 0], -creep * np.arange(10), atol=1e-12)
    assert np.abs(shift).max() < 0.1 * 0.02 * 9


@pytest.mark.parametrize("kwargs, message", [
    ({"feet": np.zeros((5, 2, 3))}, r"feet: expected shape \[T >= 2, 2, K, 3\], got \(5, 2, 3\)"),
    ({"feet": np.zeros((1, 2, 2, 3)), "planted": np.ones((1, 2, 2), bool)},
     r"feet: expected shape \[T >= 2"),
    ({"planted": np.ones((5, 2, 2))}, r"planted: expected a bool array of shape \(5, 2, 2\), got "
                                      r"float64"),
    ({"planted": np.ones((5, 2, 1), bool)}, r"planted: expected .* got bool \(5, 2, 1\)"),
    ({"blend": -1}, r"blend >= 0, still > 0 and up_axis in \(0, 1, 2\) expected, got -1"),
    ({"still": 0.0}, r"still > 0"),
    ({"up_axis": 3}, r"up_axis in \(0, 1, 2\)"),
])
def test_bad_arguments_give_clear_errors(kwargs, message):
    args = {"feet": np.zeros((5, 2, 2, 3)), "planted": np.ones((5, 2, 2), bool)}
    args.update(kwargs)
    feet, planted = args.pop("feet"), args.pop("planted")
    with pytest.raises(ValueError, match=message):
        root_follow_shift(feet, planted, **args)
