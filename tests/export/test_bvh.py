"""The T-pose BVH: read by an independent parser (bvhio), its FK against ours and the input, the
rest pose shared by every file, knees bending about one axis, the rig names, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from tcat2m_jax.data.synth_motions import generate_clip
from tcat2m_jax.export.bone_names import JOINT_NAMES, bone_map, humanml3d_index
from tcat2m_jax.export.bvh import write_bvh
from tcat2m_jax.formats.bvh import bvh_forward_kinematics, euler_zyx, read_bvh
from tcat2m_jax.motion.joint_ik import global_rotations, local_rotations
from tcat2m_jax.motion.rest_pose import hinge_joints, rest_offsets, tpose_directions
from tcat2m_jax.motion.skeleton import HUMANML3D, KIT

FK_TOL = 1e-5  # 6 decimals in the file (metres, degrees)


def _reorder(bvh: dict, names) -> list[int]:
    return [bvh["names"].index(n) for n in names]


def _bvhio_positions(path) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions `[T, J, 3]` of every frame, as bvhio computes them."""
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    frames = []
    for t in range(len(root.Keyframes)):
        root.loadPose(t)
        frames.append([list(j.PositionWorld) for j, _, _ in layout])
    return [j.Name for j, _, _ in layout], np.asarray(frames)


def _real(shared_data, clip="012314", frames=60):
    return np.load(shared_data / "humanml3d" / "new_joints" / f"{clip}.npy")[:frames]


def test_independent_parser_agrees_with_our_fk_and_the_input(shared_data, tmp_path):
    # Real HumanML3D joints are SMPL's (rigid bones and pelvis): with the motion's own branch
    # shape the T-pose file reproduces them.
    joints = _real(shared_data).astype(np.float64)
    path = write_bvh(joints, tmp_path / "real.bvh", branches="fit")
    names, theirs = _bvhio_positions(path)
    ours = bvh_forward_kinematics(read_bvh(path))
    np.testing.assert_allclose(theirs, ours, atol=FK_TOL)
    idx = [names.index(n) for n in JOINT_NAMES["humanml3d"]]
    np.testing.assert_allclose(theirs[:, idx], joints, atol=FK_TOL)


def test_fixed_rest_pose_on_real_clips_is_within_a_centimetre(shared_data, tmp_path):
    for clip in ("000000", "007005", "012314", "M010968"):
        joints = _real(shared_data, clip, 100).astype(np.float64)
        path = write_bvh(joints, tmp_path / f"{clip}.bvh")
        names, theirs = _bvhio_positions(path)
        err = np.linalg.norm(theirs[:, [names.index(n) for n in JOINT_NAMES["humanml3d"]]]
                             - joints, axis=-1)
        assert err.mean() < 0.01, (clip, err.mean())
        # Bone directions are kept exactly; only the branch shape differs from the subject's.
        assert err[:, [4, 7, 18, 20]].std() < 0.01


def test_rest_pose_is_the_same_t_pose_in_every_file(tmp_path):
    a = generate_clip(np.random.default_rng(1), "walk").joints
    b = generate_clip(np.random.default_rng(2), "jump").joints
    heads = []
    for name, joints in (("a", a), ("b", b)):
        text = write_bvh(joints, tmp_path / f"{name}.bvh", lengths="reference").read_text()
        heads.append(text.split("MOTION")[0])
    assert heads[0] == heads[1]
    fa = read_bvh(write_bvh(a, tmp_path / "fa.bvh"))["offsets"][1:]
    fb = read_bvh(write_bvh(b, tmp_path / "fb.bvh"))["offsets"][1:]
    unit = lambda o: o / np.linalg.norm(o, axis=-1, keepdims=True)
    np.testing.assert_allclose(unit(fa), unit(fb), atol=1e-5)  # lengths fitted, shape shared
    d = tpose_directions(HUMANML3D)
    np.testing.assert_allclose(d[[16, 18, 20]], [[1, 0, 0]] * 3)  # left arm out to +x
    np.testing.assert_allclose(d[[17, 19, 21]], [[-1, 0, 0]] * 3)
    np.testing.assert_allclose(d[[4, 5, 7, 8]], [[0, -1, 0]] * 4)  # legs down
    np.testing.assert_allclose(d[15], [0, 1, 0])  # head up
    k = tpose_directions(KIT)
    np.testing.assert_allclose(k[[6, 7]], [k[5]] * 2)  # KIT arms straight out too


def test_fitted_lengths_are_the_mean_bone_lengths(tmp_path):
    joints = generate_clip(np.random.default_rng(3), "run").joints.astype(np.float64)
    rng = np.random.default_rng(0)
    stretched = joints.copy()
    stretched[:, 18:] += rng.normal(0, 0.01, stretched[:, 18:].shape)  # forearms vary in length
    offsets = read_bvh(write_bvh(stretched, tmp_path / "s.bvh"))["offsets"]
    idx = _reorder(read_bvh(tmp_path / "s.bvh"), JOINT_NAMES["humanml3d"])
    parents = np.maximum(np.asarray(HUMANML3D.parents), 0)
    lengths = np.linalg.norm(stretched - stretched[:, parents], axis=-1).mean(0)
    # The symmetric T-pose (default): a left and a right bone share the mean of their lengths.
    mirrored = lengths.copy()
    for left, right in HUMANML3D.mirror_pairs:
        mirrored[[left, right]] = 0.5 * (lengths[left] + lengths[right])
    np.testing.assert_allclose(np.linalg.norm(offsets[idx], axis=-1)[1:], mirrored[1:],
                               atol=2e-6)
    # The motion's own shape: its own length per bone.
    own = read_bvh(write_bvh(stretched, tmp_path / "o.bvh", branches="fit"))["offsets"]
    np.testing.assert_allclose(np.linalg.norm(own[idx], axis=-1)[1:], lengths[1:], atol=2e-6)


def _clips(shared_data):
    """`(id, features [T, 263], joints [T, 22, 3])` of the 8 real HumanML3D clips."""
    from tcat2m_jax.motion import recover_from_ric

    for path in sorted((shared_data / "humanml3d" / "new_joint_vecs").glob("*.npy")):
        feats = np.load(path).astype(np.float32)
        yield path.stem, feats, np.asarray(recover_from_ric(feats, 22), np.float64)


FEET = [7, 8, 10, 11]  # ankles and toes


def test_feet_stand_on_the_floor_of_real_clips(shared_data, tmp_path):
    # The fixed symmetric rest is not the subject's skeleton: the floor is re-fitted, so the
    # lowest foot joint over the clip, as the independent reader computes it, is on y = 0
    # (where HumanML3D puts it), with either rest shape and in centimetres.
    for clip, _, joints in _clips(shared_data):
        assert abs(joints[:, FEET, 1].min()) < 1e-6, clip
        for kw in ({}, {"branches": "fit"}, {"scale": 100.0}):
            path = write_bvh(joints, tmp_path / f"{clip}.bvh", **kw)
            names, theirs = _bvhio_positions(path)
            feet = theirs[:, [names.index(JOINT_NAMES["humanml3d"][j]) for j in FEET]]
            lowest = feet[..., 1].min() / kw.get("scale", 1.0)
            assert abs(lowest) < 0.01, (clip, kw, lowest)
            assert abs(lowest) < 1e-4, (clip, kw, lowest)  # re-fitted: exactly, to rounding


def test_rotation_channels_are_continuous(shared_data, tmp_path):
    # No channel jumps by more than 180 degrees between frames (the raw Z-Y-X angles wrap by
    # 360 on these clips), and the continuous angles are the same rotations.
    wraps = 0
    for clip, _, joints in _clips(shared_data):
        bvh = read_bvh(write_bvh(joints, tmp_path / f"{clip}.bvh"))
        rotations = np.concatenate([bvh["motion"][:, 3:6], bvh["motion"][:, 6:]], axis=1)
        assert np.abs(np.diff(rotations, axis=0)).max() <= 180.0, clip
        names, theirs = _bvhio_positions(tmp_path / f"{clip}.bvh")
        ours = bvh_forward_kinematics(bvh)
        np.testing.assert_allclose(theirs, ours, atol=FK_TOL)
        glob = global_rotations(joints, HUMANML3D.parents,
                                rest_offsets(HUMANML3D, joints), hinges=hinge_joints(HUMANML3D))
        raw = euler_zyx(local_rotations(glob, HUMANML3D.parents))
        wraps += int((np.abs(np.diff(raw, axis=0)) > 180.0).sum())
    assert wraps > 0  # the check above would have failed on the raw angles


def test_rest_pose_is_symmetric():
    offsets = rest_offsets(HUMANML3D, generate_clip(np.random.default_rng(4), "walk").joints)
    rest = np.zeros_like(offsets)
    for j, p in enumerate(HUMANML3D.parents):
        rest[j] = rest[p] + offsets[j] if p >= 0 else 0.0
    flip = np.array([-1.0, 1.0, 1.0])
    for left, right in HUMANML3D.mirror_pairs:
        np.testing.assert_allclose(rest[left], rest[right] * flip, atol=1e-12)
    np.testing.assert_allclose(rest[[0, 3, 6, 9, 12, 15], 0], 0.0, atol=1e-12)  # the spine


def test_knees_and_elbows_bend_about_one_axis(shared_data):
    joints = _real(shared_data, "000000", 120).astype(np.float64)
    rest = rest_offsets(HUMANML3D, joints, branches="fit")
    for hinges, planar in ((hinge_joints(HUMANML3D), True), ((), False)):
        local = local_rotations(global_rotations(joints, HUMANML3D.parents, rest,
                                                 hinges=hinges), HUMANML3D.parents)
        for c, g in ((4, 7), (5, 8), (18, 20), (19, 21)):
            # The next bone seen from the hip (shoulder): local rotation of the knee (elbow)
            # applied to its rest bone. It must stay in the limb's rest bending plane, whose
            # normal is x for the straight-down T-pose leg (bending backwards) and y for the
            # straight-out arm (bending forwards), wherever the limb is bent.
            nxt = np.einsum("tij,j->ti", local[:, c], rest[g] / np.linalg.norm(rest[g]))
            bone = rest[c] / np.linalg.norm(rest[c])
            bend = np.array([0, 0, -1.0]) if bone[1] < -0.5 else np.array([0, 0, 1.0])
            normal = np.cross(bone, bone + bend)
            normal /= np.linalg.norm(normal)
            bent = np.linalg.norm(np.cross(bone, nxt), axis=-1) > np.sin(np.radians(25))
            out_of_plane = np.abs(nxt @ normal)[bent]
            assert bent.sum() > 5
            if planar:
                assert out_of_plane.max() < 1e-6, (c, out_of_plane.max())
            else:
                assert out_of_plane.max() > 1e-2, (c, out_of_plane.max())


def test_rig_names_and_map(tmp_path):
    joints = generate_clip(np.random.default_rng(0), "wave").joints[:5]
    bvh = read_bvh(write_bvh(joints, tmp_path / "m.bvh", names="mixamo", scale=100.0))
    assert bvh["names"][0] == "mixamorig:Hips" and "mixamorig:LeftForeArm" in bvh["names"]
    root = bvh["motion"][:, :3] - joints[:, 0] * 100  # centimetres
    assert np.abs(root[:, [0, 2]]).max() < 1e-3  # the height moves to the re-fitted floor
    np.testing.assert_allclose(root[:, 1], root[0, 1], atol=1e-3)
    assert abs(root[0, 1]) < 1.0
    rigs = bone_map()
    assert rigs["smpl"] == JOINT_NAMES["humanml3d"]
    for rig in ("mixamo", "rigify"):
        assert len(set(rigs[rig])) == 22
        assert [humanml3d_index(n) for n in rigs[rig]] == list(range(22))
    assert humanml3d_index("LeftUpLeg") == 1 and humanml3d_index("Spine1") == 6
    assert humanml3d_index("tail") is None


@pytest.mark.usefixtures("unchecked_shapes")  # the functions' own ValueErrors
def test_bad_arguments_and_files_give_clear_errors(tmp_path):
    joints = generate_clip(np.random.default_rng(0), "walk").joints[:5]
    with pytest.raises(ValueError, match="rest: expected 'tpose' or 'frame0'"):
        write_bvh(joints, tmp_path / "x.bvh", rest="apose")
    with pytest.raises(ValueError, match="lengths: expected 'fit' or 'reference'"):
        write_bvh(joints, tmp_path / "x.bvh", lengths="auto")
    with pytest.raises(ValueError, match="names: expected 'smpl' or one of"):
        write_bvh(joints, tmp_path / "x.bvh", names="maya")
    with pytest.raises(ValueError, match="kit skeleton has no reference|has no reference"):
        write_bvh(np.zeros((3, 21, 3)) + np.arange(21)[:, None], tmp_path / "k.bvh",
                  skeleton="kit", lengths="reference")
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Wrot\n}\n"
                   "MOTION\nFrames: 1\nFrame Time: 0.05\n0 0 0\n")
    with pytest.raises(ValueError, match="unknown channel 'Wrot'"):
        read_bvh(bad)
    bad.write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0")
    with pytest.raises(ValueError, match="malformed BVH"):
        read_bvh(bad)
