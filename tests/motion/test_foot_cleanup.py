"""Foot clean-up: sliding stance feet pinned (the skating ratio falls), legs keep their lengths,
nothing above the hips moves, no contact means no change, clear errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.data.synth_motions import generate_clip
from tcat2m_jax.eval.physics import foot_skating_ratio
from tcat2m_jax.motion import extract_features, gaussian_smooth, recover_from_ric
from tcat2m_jax.motion.foot_cleanup import clean_feet, contacts_from_features, leg_chains
from tcat2m_jax.motion.skeleton import HUMANML3D, KIT

_features = jax.jit(lambda j: extract_features(j, HUMANML3D))
_recover = jax.jit(lambda f: recover_from_ric(f, 22))


def _skating_motion(seed: int, category: str, drift: float):
    """Features of a synthetic clip whose root velocity carries a smooth error of `drift` m per
    frame (what makes a generated motion's planted feet slide), and the joints they give."""
    joints = generate_clip(np.random.default_rng(seed), category).joints
    feats = np.array(_features(jnp.asarray(joints)))
    rng = np.random.default_rng(seed + 100)
    noise = np.array(gaussian_smooth(rng.normal(0.0, 1.0, (len(feats), 2)), 5.0))
    feats[:, 1:3] += noise * (drift / noise.std())
    return feats, np.asarray(_recover(jnp.asarray(feats)), np.float64)


def _bones(joints):
    return np.linalg.norm(joints - joints[:, np.maximum(np.asarray(HUMANML3D.parents), 0)], axis=-1)


def _contact_skating(joints, contacts) -> float:
    """Fraction of the transitions with both toes' channels on in which a toe slides > 2.5 cm."""
    toes = joints[:, [10, 11]][..., [0, 2]]
    slide = np.linalg.norm(np.diff(toes, axis=0), axis=-1)  # [T-1, 2]
    on = contacts[:, [1, 3]] > 0.5
    both = on[1:] & on[:-1]
    return float((both & (slide > 0.025)).sum() / max(both.sum(), 1))


def test_sliding_stance_feet_are_pinned():
    before, after, in_contact = [], [], []
    for seed, category in enumerate(("walk", "run", "turn", "walk")):
        feats, joints = _skating_motion(seed, category, 0.02)
        contacts = contacts_from_features(feats, HUMANML3D)
        cleaned = clean_feet(joints, contacts, HUMANML3D)
        before.append(float(foot_skating_ratio(joints)))
        after.append(float(foot_skating_ratio(cleaned)))
        in_contact.append((_contact_skating(joints, contacts), _contact_skating(cleaned, contacts)))
        # Legs keep their bone lengths; the body above the hips is untouched.
        np.testing.assert_allclose(_bones(cleaned), _bones(joints), atol=1e-9)
        upper = [j for j in range(22) if j not in (4, 5, 7, 8, 10, 11)]
        np.testing.assert_array_equal(cleaned[:, upper], joints[:, upper])
    # Where the channels say "contact" the slides are gone; what stays is the swing foot
    # skimming the floor just before it lands (the metric counts it too).
    assert all(b > 0.1 for b, _ in in_contact) and all(a < 0.02 for _, a in in_contact), in_contact
    assert np.mean(before) > 0.3 and np.mean(after) < 0.5 * np.mean(before), (before, after)


def test_no_contact_or_gliding_leaves_the_motion_alone():
    feats, joints = _skating_motion(0, "walk", 0.02)
    np.testing.assert_array_equal(clean_feet(joints, np.zeros((len(joints), 4)), HUMANML3D),
                                  joints)
    # A figure gliding over the floor without steps, all channels on: no reachable pin.
    glide = np.repeat(joints[:1], 80, axis=0)
    glide[:, :, 0] += np.linspace(0.0, 4.0, 80)[:, None]
    np.testing.assert_array_equal(clean_feet(glide, np.ones((80, 4)), HUMANML3D), glide)


def test_contacts_of_features_minus_one_frame_and_kit():
    feats, joints = _skating_motion(1, "walk", 0.0)
    c = contacts_from_features(feats, HUMANML3D)
    assert c.shape == (len(feats), 4)
    out = clean_feet(joints, c[:-1], HUMANML3D)  # [T-1, 4] as extract_features gives
    assert out.shape == joints.shape and np.isfinite(out).all()
    assert [leg[:3] for leg in leg_chains(KIT)] == [(16, 17, 18), (11, 12, 13)]


def test_bad_input_gives_clear_errors():
    joints = generate_clip(np.random.default_rng(0), "walk").joints[:10]
    with pytest.raises(ValueError, match=r"contacts: expected shape \[T, 4\]"):
        clean_feet(joints, np.zeros((10, 3)), HUMANML3D)
    with pytest.raises(ValueError, match=r"joints: expected shape \[T >= 2, 22, 3\]"):
        clean_feet(joints[:, :21], np.zeros((10, 4)), HUMANML3D)
    with pytest.raises(ValueError, match=r"features: expected shape \[T, 263\]"):
        contacts_from_features(np.zeros((5, 251)), HUMANML3D)
