"""Foot clean-up: sliding stance feet pinned (the skating ratio falls), legs keep their lengths,
the body above the hips moves only with the root on the ground plane (not at all with
`keep_root`), a figure gliding on planted feet stands still, real clips barely move, no contact
means no change, clear errors."""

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


def _upper(joints):
    return joints[:, [j for j in range(22) if j not in (4, 5, 7, 8, 10, 11)]]


def _glide(joints, speed: float):
    """`joints` carried over the floor at `speed` m per frame (x, with a sway in z)."""
    t = np.arange(len(joints))
    out = joints.copy()
    out[..., 0] += speed * t[:, None]
    out[..., 2] += 0.05 * np.sin(t / 10.0)[:, None]
    return out


@pytest.mark.parametrize("keep_root", [False, True])
def test_sliding_stance_feet_are_pinned(keep_root):
    before, after, in_contact = [], [], []
    for seed, category in enumerate(("walk", "run", "turn", "walk")):
        feats, joints = _skating_motion(seed, category, 0.02)
        contacts = contacts_from_features(feats, HUMANML3D)
        cleaned = clean_feet(joints, contacts, HUMANML3D, keep_root=keep_root)
        before.append(float(foot_skating_ratio(joints)))
        after.append(float(foot_skating_ratio(cleaned)))
        in_contact.append((_contact_skating(joints, contacts), _contact_skating(cleaned, contacts)))
        # Legs keep their bone lengths; the body above the hips is untouched, or (the root
        # following the feet) moved as one on the ground plane.
        np.testing.assert_allclose(_bones(cleaned), _bones(joints), atol=1e-9)
        moved = _upper(cleaned) - _upper(joints)
        if keep_root:
            assert np.array_equal(moved, np.zeros_like(moved))
        else:
            np.testing.assert_allclose(moved, np.broadcast_to(moved[:, :1], moved.shape),
                                       atol=1e-12)
            assert np.array_equal(_upper(cleaned)[..., 1], _upper(joints)[..., 1])
            assert np.abs(moved[:, 0, [0, 2]]).max() > 0.05
    # Where the channels say "contact" the slides are gone; what stays is the swing foot
    # skimming the floor just before it lands (the metric counts it too).
    assert all(b > 0.1 for b, _ in in_contact) and all(a < 0.02 for _, a in in_contact), in_contact
    assert np.mean(before) > 0.3 and np.mean(after) < 0.5 * np.mean(before), (before, after)


def test_a_figure_gliding_on_planted_feet_stands_still():
    # A standing figure whose channels say both feet are down, carried 3.5 cm per frame over
    # the floor (how the tiny demo model's generations move).
    joints = generate_clip(np.random.default_rng(0), "wave").joints.astype(np.float64)
    contacts = contacts_from_features(np.array(_features(jnp.asarray(joints))), HUMANML3D)
    assert (contacts > 0.5).all()
    joints = joints[:-1]
    glide = _glide(joints, 0.035)
    cleaned = clean_feet(glide, contacts, HUMANML3D, keep_root=False)
    toes = cleaned[:, [10, 11]][..., [0, 2]]
    assert np.linalg.norm(np.diff(toes, axis=0), axis=-1).max() < 0.005
    before, after = float(foot_skating_ratio(glide)), float(foot_skating_ratio(cleaned))
    assert before > 0.9 and after < before / 3, (before, after)
    # The glide is taken out of the root's path; above the hips, heights and the pose are kept.
    np.testing.assert_allclose(cleaned[:, 0, [0, 2]], joints[:, 0, [0, 2]], atol=0.01)
    assert np.array_equal(_upper(cleaned)[..., 1], _upper(glide)[..., 1])
    np.testing.assert_allclose(_upper(cleaned) - cleaned[:, :1], _upper(glide) - glide[:, :1],
                               atol=1e-12)
    # keep_root (the default) leaves the glide as it is: no pin the legs could reach.
    np.testing.assert_array_equal(clean_feet(glide, contacts, HUMANML3D), glide)


def test_no_contact_or_gliding_with_keep_root_leaves_the_motion_alone():
    feats, joints = _skating_motion(0, "walk", 0.02)
    for keep_root in (False, True):
        np.testing.assert_array_equal(
            clean_feet(joints, np.zeros((len(joints), 4)), HUMANML3D, keep_root=keep_root),
            joints)
    # A figure gliding over the floor without steps, all channels on: no reachable pin.
    glide = np.repeat(joints[:1], 80, axis=0)
    glide[:, :, 0] += np.linspace(0.0, 4.0, 80)[:, None]
    np.testing.assert_array_equal(clean_feet(glide, np.ones((80, 4)), HUMANML3D, keep_root=True),
                                  glide)


def test_real_clips_barely_move(shared_data):
    # Ground truth: the root follows only the mocap's own creep of the planted feet.
    base = shared_data / "humanml3d"
    for path in sorted((base / "new_joints").glob("*.npy")):
        joints = np.load(path).astype(np.float64)
        contacts = contacts_from_features(np.load(base / "new_joint_vecs" / path.name), HUMANML3D)
        cleaned = clean_feet(joints, contacts, HUMANML3D, keep_root=False)
        kept = clean_feet(joints, contacts, HUMANML3D)
        root = cleaned[:, 0] - kept[:, 0]
        assert np.linalg.norm(np.diff(root, axis=0), axis=-1).max() < 0.015, path.name
        travel = [np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=-1).sum()
                  for j in (joints, cleaned)]
        assert abs(travel[1] - travel[0]) <= 0.1 * travel[0], (path.name, travel)
        assert foot_skating_ratio(cleaned) <= foot_skating_ratio(kept) + 0.03, path.name
        assert np.array_equal(cleaned[:, 0, 1], joints[:, 0, 1])


def _path(joints: np.ndarray) -> tuple[float, np.ndarray]:
    """The root's ground-plane path length and its end point (relative to its start)."""
    ground = joints[:, 0, [0, 2]]
    return float(np.linalg.norm(np.diff(ground, axis=0), axis=-1).sum()), ground[-1] - ground[0]


def test_the_default_clean_up_keeps_the_travel_of_real_clips(shared_data):
    # Ground truth walks (and every other real clip): the root path after the default clean-up
    # is within 5% of the original's length and end point, while the feet are still pinned.
    base = shared_data / "humanml3d"
    walked = 0
    for path in sorted((base / "new_joint_vecs").glob("*.npy")):
        feats = np.load(path).astype(np.float32)
        joints = np.asarray(recover_from_ric(feats, 22), np.float64)
        cleaned = clean_feet(joints, contacts_from_features(feats, HUMANML3D), HUMANML3D)
        (length, end), (length2, end2) = _path(joints), _path(cleaned)
        walked += length > 1.0
        assert abs(length2 - length) <= 0.05 * length, (path.name, length, length2)
        assert np.linalg.norm(end2 - end) <= 0.05 * max(length, 1e-6), (path.name, end, end2)
        assert not np.array_equal(cleaned, joints), path.name  # the legs were cleaned
    assert walked >= 5  # clips that travel more than a metre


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
