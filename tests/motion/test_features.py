"""extract_features: round trips with the real HumanML3D files, invariants, KIT, mirroring.

Round-trip tolerances (measured on the 7 real clips, float32; see the report / docstrings):
the features of frame t depend, through the Gaussian (sigma 20, radius 80 frames) smoothing of the
facing direction, on frames up to t+80. `recover_from_ric` loses the clip's last frame, so the
re-extracted root rotation, and everything expressed in the smoothed root frame, differs in the
last 81 frames; before that ("interior") the features agree to float32 noise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcat2m_jax.motion import (
    HUMANML3D,
    KIT,
    extract_features,
    facing_direction,
    feature_slices,
    forward_kinematics,
    mirror_joints,
    qrot,
    recover_from_ric,
    yaw_to_face_z,
)

REAL_IDS = ("000000", "007005", "009548", "011673", "012314", "M010655", "M010968")
# The last frames influenced by the frame recover_from_ric drops (smoothing radius + 1).
EDGE = 81
# Interior tolerances per feature group (max abs error seen: root 6e-7, ric 1.4e-6, rot 7.6e-6,
# vel 1.9e-6; contacts exact).
INTERIOR_ATOL = {"root": 1e-5, "ric": 1e-5, "rot": 3e-5, "vel": 1e-5, "contacts": 0.0}
# Tail (last 81 frames) errors seen: root 1.9e-3, ric 1.0e-2, rot 3.1e-2, vel 6.3e-3.
TAIL_ATOL = {"root": 5e-3, "ric": 2e-2, "rot": 5e-2, "vel": 1e-2, "contacts": 0.0}

# Compile-dominated in tests (one compile per clip length, microseconds to run): the lowest XLA
# backend optimisation level halves the compile time on the shared CPU. Test-only choice.
_extract = jax.jit(
    extract_features,
    static_argnames=("skeleton", "feet_threshold", "do_retarget", "smooth_sigma"),
    compiler_options={"xla_backend_optimization_level": 0},
)
_recover = jax.jit(recover_from_ric, static_argnums=1)
_fk = jax.jit(forward_kinematics, static_argnums=3)
_mirror = jax.jit(mirror_joints, static_argnums=1)


@jax.jit
def _normalise_kit(joints):
    """Floor, origin, frame 0 facing +z, written out independently of extract_features."""
    floor = jnp.min(joints[..., 1])
    shift = jnp.stack([joints[0, 0, 0], floor, joints[0, 0, 2]])
    moved = joints - shift[None, None, :]
    face = yaw_to_face_z(facing_direction(moved[0], KIT))
    return qrot(jnp.broadcast_to(face, (*joints.shape[:-1], 4)), moved)


# Every real clip is edge-padded to this length so that they all share one compile (padding with
# copies of the last frame leaves the original frames' features unchanged: see the test below).
PAD_TO = 200


def _pad(joints, length=PAD_TO):
    joints = np.asarray(joints)
    return np.concatenate([joints, np.repeat(joints[-1:], length - len(joints), axis=0)])


def _extract_padded(joints, length=PAD_TO):
    return np.asarray(_extract(_pad(joints, length)))[: len(joints) - 1]


def _load(shared_data, clip):
    feats = np.load(shared_data / "humanml3d" / "new_joint_vecs" / f"{clip}.npy")
    joints = np.load(shared_data / "humanml3d" / "new_joints" / f"{clip}.npy")
    return feats.astype(np.float32), joints


@pytest.mark.parametrize("clip", REAL_IDS)
def test_extract_of_recovered_reproduces_real_features(shared_data, clip):
    # Expected values: the released new_joint_vecs/ID.npy (HumanML3D's own pipeline).
    feats, _ = _load(shared_data, clip)
    out = _extract_padded(_recover(feats, 22))
    t = len(out)
    assert out.shape == (len(feats) - 1, 263)
    ref = feats[:t]
    edge = max(t - EDGE, 0)
    for group, s in feature_slices(22).items():
        err = np.abs(out[:, s] - ref[:, s])
        if edge:
            assert err[:edge].max() <= INTERIOR_ATOL[group], (group, err[:edge].max())
        assert err[edge:].max() <= TAIL_ATOL[group], (group, err[edge:].max())
    # What the smoothing cannot change, everywhere: root height, ric heights and distances from
    # the root axis, speeds.
    ric = feature_slices(22)["ric"]
    o, r = out[:, ric].reshape(t, 21, 3), ref[:, ric].reshape(t, 21, 3)
    np.testing.assert_allclose(o[..., 1], r[..., 1], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(o[..., [0, 2]], axis=-1),
                               np.linalg.norm(r[..., [0, 2]], axis=-1), atol=1e-5)
    np.testing.assert_allclose(out[:, 3], ref[:, 3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out[:, 1:3], axis=-1),
                               np.linalg.norm(ref[:, 1:3], axis=-1), atol=1e-6)


@pytest.mark.parametrize("clip", ("000000", "012314", "M010968"))
def test_recover_of_extracted_reproduces_real_joints(shared_data, clip):
    # new_joints are already on the reference skeleton, on the floor, at the origin and facing +z
    # in frame 0, so extraction changes nothing but dropping the last frame.
    _, joints = _load(shared_data, clip)
    back = np.asarray(_recover(_extract_padded(joints), 22))
    np.testing.assert_allclose(back, joints[:-1], atol=1e-5)


def test_padding_with_the_last_frame_changes_nothing(shared_data):
    _, joints = _load(shared_data, "M010968")
    # Equal up to float32 rounding (two compiled programs; 1.6e-6 seen on the rotations).
    np.testing.assert_allclose(_extract_padded(joints), np.asarray(_extract(joints)), atol=1e-5)


def test_invariant_to_translation_yaw_and_scale_and_no_recompile(shared_data):
    _, joints = _load(shared_data, "M010968")
    joints = _pad(joints)
    ref = np.asarray(_extract(joints))
    before = _extract._cache_size()
    c, s_ = np.cos(2.0), np.sin(2.0)
    yaw = np.asarray([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
    moved = 1.3 * joints @ yaw.T + np.asarray([0.5, 0.2, -3.0])
    out = np.asarray(_extract(moved.astype(np.float32)))
    assert _extract._cache_size() == before
    s = feature_slices(22)
    for group in ("root", "ric", "rot", "vel"):
        np.testing.assert_allclose(out[:, s[group]], ref[:, s[group]], atol=2e-5, err_msg=group)
    # Contacts compare squared displacements with a threshold: only near-ties may flip.
    assert np.mean(out[:, s["contacts"]] != ref[:, s["contacts"]]) < 0.01


# A KIT clip made by FK (no KIT motion files are public): symmetric bone lengths in millimetres.
def _kit_clip(t=12):
    lengths = np.linspace(60.0, 320.0, 21)
    for a, b in KIT.mirror_pairs:
        lengths[b] = lengths[a]
    offsets = KIT.raw_offsets_array * lengths[:, None]
    rng = np.random.default_rng(0)
    q = np.concatenate([np.ones((t, 21, 1)), 0.2 * rng.normal(size=(t, 21, 3))], -1)
    root = np.cumsum(rng.normal(size=(t, 3)) * 20.0, axis=0) + np.asarray([0.0, 1000.0, 0.0])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    joints = _fk(q.astype(np.float32), root.astype(np.float32), offsets, KIT)
    return np.asarray(joints)


def test_kit_round_trip_and_mirror():
    joints = _kit_clip()
    feats = np.asarray(_extract(joints, KIT))
    assert feats.shape == (len(joints) - 1, KIT.feature_dim) == (11, 251)
    expected = np.asarray(_normalise_kit(joints))
    back = np.asarray(_recover(feats, KIT))
    np.testing.assert_allclose(back, expected[:-1], atol=1e-5 * np.abs(joints).max())

    # Mirroring (symmetric bones, so retargeting commutes with it): yaw rate and lateral
    # velocity flip sign, joints swap sides, left and right contacts swap.
    mirrored = np.asarray(_extract(_mirror(joints, KIT), KIT))
    s = feature_slices(KIT)
    tol = 1e-5 * np.abs(joints).max()
    np.testing.assert_allclose(mirrored[:, 0], -feats[:, 0], atol=1e-5)
    np.testing.assert_allclose(mirrored[:, 1], -feats[:, 1], atol=tol)
    np.testing.assert_allclose(mirrored[:, 2:4], feats[:, 2:4], atol=tol)
    np.testing.assert_allclose(_recover(mirrored, KIT), _mirror(back, KIT), atol=tol)
    swapped = feats[:, s["contacts"]][:, [2, 3, 0, 1]]
    np.testing.assert_array_equal(mirrored[:, s["contacts"]], swapped)


@pytest.mark.usefixtures("unchecked_shapes")  # the function's own ValueErrors
def test_bad_input_messages():
    with pytest.raises(ValueError, match=r"joints: expected shape \[T>=2, 22, 3\].*\(5, 21, 3\)"):
        extract_features(np.zeros((5, 21, 3), np.float32))
    with pytest.raises(ValueError, match=r"joints: expected shape \[T>=2, 21, 3\]"):
        extract_features(np.zeros((1, 21, 3), np.float32), KIT)
    with pytest.raises(ValueError, match="skeleton: expected a Skeleton"):
        extract_features(np.zeros((5, 22, 3), np.float32), "humanml3d")


def test_raw_clip_000021_end_to_end(shared_data):
    # A raw (pre-processing) clip: after extraction and recovery it stands on the reference
    # skeleton, on the floor, starts at the origin facing +z (HumanML3D's normalisation).
    raw = np.load(shared_data / "humanml3d" / "joints" / "000021.npy")[:, :22].astype(np.float32)
    feats = _extract_padded(raw)
    assert feats.shape == (len(raw) - 1, 263) and np.isfinite(feats).all()
    joints = np.asarray(_recover(feats, 22))
    parents = np.maximum(np.asarray(HUMANML3D.parents), 0)
    lengths = np.linalg.norm(joints - joints[:, parents], axis=-1)[:, 1:]
    ref = np.linalg.norm(HUMANML3D.reference_offsets, axis=-1)[1:]
    np.testing.assert_allclose(lengths, np.broadcast_to(ref, lengths.shape), atol=1e-5)
    assert abs(joints[..., 1].min()) < 1e-2  # the dropped last frame may hold the lowest point
    np.testing.assert_allclose(joints[0, 0, [0, 2]], 0.0, atol=1e-7)
    np.testing.assert_allclose(facing_direction(joints[0], HUMANML3D), [0.0, 0.0, 1.0],
                               atol=1e-5)
    # 000021 is HumanML3D's reference clip: retargeting it is (almost) the identity.
    np.testing.assert_allclose(feats[:, 3], raw[:-1, 0, 1] - raw[..., 1].min(), atol=1e-5)
