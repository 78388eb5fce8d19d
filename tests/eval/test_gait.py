"""The gait and jump checks on real synthetic clips: ground-truth walks, runs and jumps pass,
frozen legs, a glide, a stutter and a crouch fail (`tcat2m_jax/eval/gait.py`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcat2m_jax.data.synthetic import write_synthetic_dataset
from tcat2m_jax.eval import gait

LEGS = (1, 2, 4, 5, 7, 8, 10, 11)  # hips, knees, ankles, toes (HumanML3D)


def _clips(path, seed):
    write_synthetic_dataset(path, clips_per_category=24, seed=seed,
                            categories=("walk", "run", "jump", "squat"))
    cats = json.loads((path / "synth_categories.json").read_text())
    return [(c, np.load(path / "new_joints" / f"{i}.npy")) for i, c in sorted(cats.items())]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("gait")
    reference = gait.category_references(_clips(root / "ref", 0), fps=20.0)
    return reference, _clips(root / "test", 1)


def _rate(reference, motions):
    checks = gait.MotionChecks(reference, fps=20.0)
    for category, joints in motions:
        checks.add(category, joints)
    return checks.summary()


def test_ground_truth_walks_runs_and_jumps_pass(data):
    reference, clips = data
    summary = _rate(reference, clips)
    # Another seed's clips against the first seed's bands: 24 of each; measured 1.000 for walk
    # and run (and 0.996 / 1.000 over 240 clips each of a 300-per-action split).
    assert summary["walk"]["samples"] == summary["run"]["samples"] == 24
    assert summary["walk"]["pass_rate"] >= 0.9 and summary["run"]["pass_rate"] >= 0.9
    # The jump check compares with the ground truth's *mean* apex: low hops fall short of it
    # by design (about 3/4 of the ground-truth jumps pass), but most clear it.
    assert summary["jump"]["pass_rate"] >= 0.5
    assert "squat" not in summary  # not a checked category
    # The measure means are the measures' (a stride frequency in Hz, not a pass rate).
    walks = [j for c, j in clips if c == "walk"]
    hz = np.mean([gait.gait_measures(j, fps=20.0).stride_hz for j in walks])
    assert summary["walk"]["stride_hz_mean"] == pytest.approx(hz)


def _frozen_legs(joints):
    """The legs held in their first pose relative to the root: the body glides."""
    out = joints.copy()
    rel = joints[0, LEGS] - joints[0, 0]
    out[:, LEGS] = joints[:, :1] + rel[None]
    return out


def _on_the_spot(joints):
    """The root's horizontal travel removed: the legs step on the spot."""
    out = joints.copy()
    out[..., [0, 2]] -= (joints[:, :1, [0, 2]] - joints[:1, :1, [0, 2]])
    return out


def test_frozen_legs_and_stepping_on_the_spot_fail(data):
    reference, clips = data
    walks = [(c, j) for c, j in clips if c in ("walk", "run")]
    frozen = _rate(reference, [(c, _frozen_legs(j)) for c, j in walks])
    assert frozen["walk"]["pass_rate"] == 0.0 and frozen["run"]["pass_rate"] == 0.0
    assert frozen["walk"]["lifts_feet_rate"] == 0.0
    spot = _rate(reference, [(c, _on_the_spot(j)) for c, j in walks])
    assert spot["walk"]["stride_m_rate"] <= 0.1 and spot["walk"]["pass_rate"] <= 0.1


def test_a_stutter_fails_on_its_unsteady_rhythm(data):
    """Walks and runs replayed slower and faster in turn keep alternating feet and a dominant
    frequency, but not a steady stride period; the originals are steady."""
    reference, clips = data
    long = [(c, j) for c, j in clips if c in ("walk", "run") and len(j) >= 120]
    assert len(long) >= 12
    steady = _rate(reference, long)
    stutter = _rate(reference, [(c, gait.stuttered(j, fps=20.0)) for c, j in long])
    for category in ("walk", "run"):
        assert steady[category]["steady_rate"] == 1.0
        assert stutter[category]["alternates_rate"] == 1.0
        assert stutter[category]["steady_rate"] <= 0.2, (category, stutter[category])
        assert stutter[category]["period_cv_mean"] > 3 * steady[category]["period_cv_mean"]
    for ref in reference["gait"].values():
        assert ref.max_period_cv >= gait.STEADY_FLOOR


def test_stride_periods_count_crossings_once():
    """A 1 Hz oscillation with a small fast wobble on top: one period per second, the wobble
    below the hysteresis ignored; a constant signal has none."""
    t = np.arange(200) / 20.0
    d = np.sin(2 * np.pi * t) + 0.05 * np.sin(2 * np.pi * 7 * t)
    periods = gait.stride_periods(d, fps=20.0)
    np.testing.assert_allclose(periods, 1.0, atol=0.051)
    assert len(periods) == 8  # crossings at t = 1..9 s (the one at 0 s is not armed yet)
    assert len(gait.stride_periods(np.zeros(50), fps=20.0)) == 0


def _crouch(joints):
    """A jump whose flights are cut off: the root never rises above its standing height."""
    out = joints.copy()
    height = joints[:, 0, 1]
    lift = np.maximum(height - np.median(height), 0.0)
    out[..., 1] -= lift[:, None]
    return out


def test_a_crouch_fails_the_jump_check(data):
    reference, clips = data
    jumps = [(c, j) for c, j in clips if c == "jump"]
    crouched = _rate(reference, [(c, _crouch(j)) for c, j in jumps])
    assert crouched["jump"]["pass_rate"] == 0.0
    assert gait.jump_apex(_crouch(jumps[0][1])) < 1e-6
    with pytest.raises(ValueError, match="reference_apex"):
        gait.jump_passes(0.3, 0.0)


def test_measures_of_a_constructed_alternating_gait():
    """Two feet lifting in turn at 1 stride/s while the root walks 1.2 m/s: the measures
    recover the frequency, the stride length and perfect anti-phase."""
    fps, t = 20.0, np.arange(200) / 20.0
    joints = np.zeros((200, 22, 3))
    joints[:, 0, 2] = 1.2 * t
    joints[:, 0, 1] = 0.9
    for (ankle, toe), shift in zip(gait.HUMANML3D_FEET, (0.0, np.pi), strict=True):
        h = 0.1 * np.maximum(np.sin(2 * np.pi * t + shift), 0.0)
        joints[:, ankle, 1] = 0.08 + h
        joints[:, toe, 1] = 0.02 + h
    m = gait.gait_measures(joints, fps=fps)
    assert m.stride_hz == pytest.approx(1.0, abs=0.02)
    assert m.stride_m == pytest.approx(1.2, rel=0.03)
    assert m.anti_phase < -0.4 and m.lift > 0.05
    assert m.period_cv < 0.02
    with pytest.raises(ValueError, match=r"joints: expected \[T, J, 3\]"):
        gait.gait_measures(joints[0], fps=fps)
