"""Every export format of a motion: the AMASS-style .npz, .obj frames and the animated .glb of a
synthetic SMPL-layout body (read back by pygltflib), the fitted body's joint error, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tcat2m_jax.export import export_files, export_motion, parse_formats
from tcat2m_jax.export.smpl_npz import read_smpl_npz
from tcat2m_jax.motion.body_model import load_body_model
from tests.motion._synthetic_body import write_synthetic_body

FEET = [7, 8, 10, 11]  # ankles and toes


def _real_joints(shared_data, frames=24):
    return np.load(shared_data / "humanml3d" / "new_joints" / "012314.npy")[:frames]


def _read_obj(path):
    v = [line for line in path.read_text().splitlines() if line.startswith("v ")]
    f = [line for line in path.read_text().splitlines() if line.startswith("f ")]
    return np.array([[float(x) for x in line.split()[1:]] for line in v]), len(f)


def _accessor(gltf, index):
    """An accessor's data as a numpy array, decoded with pygltflib's own buffer access."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    blob = gltf.binary_blob()
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[acc.componentType]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    start = view.byteOffset + (acc.byteOffset or 0)
    return np.frombuffer(blob, dtype, acc.count * width, start).reshape(acc.count, width)


def test_smpl_npz_without_a_model(shared_data, tmp_path):
    joints = _real_joints(shared_data)
    entry = export_motion(tmp_path / "m", joints=joints, formats="smpl,npy", fps=20.0)
    doc = read_smpl_npz(entry["smpl"])
    assert doc["mocap_framerate"] == 20.0 and doc["gender"] == "neutral"
    assert np.abs(doc["poses"][:, 66:]).max() == 0.0
    # The keys and shapes of an AMASS SMPL-H file (e.g. CMU/01/01_01_poses.npz: poses [T, 156],
    # trans [T, 3], betas [16], dmpls [T, 8], mocap_framerate, gender), read by numpy alone.
    with np.load(entry["smpl"], allow_pickle=False) as f:  # numbers and a string, no pickles
        assert set(f.files) == {"poses", "trans", "betas", "dmpls", "mocap_framerate", "gender"}
        shapes = {k: f[k].shape for k in f.files}
        assert shapes == {"poses": (24, 156), "trans": (24, 3), "betas": (16,),
                          "dmpls": (24, 8), "mocap_framerate": (), "gender": ()}
        assert f["gender"].dtype.kind == "U" and f["poses"].dtype == np.float64


def _up(rotvec: np.ndarray) -> np.ndarray:
    """`[T, 3]` the body's rest up (+y of SMPL's template) turned by the root rotations."""
    return Rotation.from_rotvec(rotvec).apply([0.0, 1.0, 0.0])


def test_smpl_npz_is_z_up_by_default(shared_data, tmp_path):
    joints = _real_joints(shared_data, 80)
    files = {up: np.load(export_motion(tmp_path / up, joints=joints, formats="smpl",
                                       up=up)["smpl"]) for up in ("z", "y")}
    z, y = files["z"], files["y"]
    assert _up(z["poses"][:, :3])[:, 2].min() > 0.8  # the figure stands along +z
    assert _up(y["poses"][:, :3])[:, 1].min() > 0.8
    # Without a body model the rest pelvis is the origin: trans is the pelvis, turned y -> z.
    np.testing.assert_allclose(z["trans"], y["trans"][:, [0, 2, 1]] * [1, -1, 1], atol=1e-9)
    assert 0.7 < np.median(z["trans"][:, 2]) < 1.2  # the pelvis height
    np.testing.assert_allclose(z["poses"][:, 3:], y["poses"][:, 3:])


def _gltf_joints(gltf) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions `[T, J, 3]` from a `.glb`'s nodes and animation."""
    skin = gltf.skins[0].joints
    anim = gltf.animations[0]
    rot, trans = {}, None
    for ch in anim.channels:
        out = _accessor(gltf, anim.samplers[ch.sampler].output)
        if ch.target.path == "rotation":
            rot[ch.target.node] = Rotation.from_quat(out)
        else:
            trans = out
    parent = {k: j for j in skin for k in (gltf.nodes[j].children or [])}
    pos, glob = {}, {}
    for j in skin:  # parents come first
        if j not in parent:
            pos[j], glob[j] = trans.astype(np.float64), rot[j]
        else:
            p = parent[j]
            pos[j] = pos[p] + glob[p].apply(gltf.nodes[j].translation)
            glob[j] = glob[p] * rot[j]
    return [gltf.nodes[j].name for j in skin], np.stack([pos[j] for j in skin], axis=1)


def test_meshes_of_a_synthetic_body(shared_data, tmp_path):
    pygltflib = pytest.importorskip("pygltflib")
    model = load_body_model(write_synthetic_body(tmp_path / "body.npz"))
    joints = _real_joints(shared_data, 10)
    entry = export_motion(tmp_path / "m", joints=joints, formats=("smpl", "mesh"),
                          body_model=model)
    # The fitted body's joints: SMPL joints of the same kinematic tree, the bone lengths from
    # its fitted betas (the synthetic body cannot match every HumanML3D bone exactly).
    assert 0.0 < entry["body_joint_error_m"] < 0.03
    objs = sorted((tmp_path / "m_mesh").glob("frame_*.obj"))
    assert len(objs) == 10
    verts, n_faces = _read_obj(objs[3])
    assert verts.shape == (24 * 12, 3) and n_faces == len(model.faces)
    assert np.isfinite(verts).all()

    gltf = pygltflib.GLTF2().load(entry["glb"])
    prim = gltf.meshes[0].primitives[0]
    positions = _accessor(gltf, prim.attributes.POSITION)
    assert positions.shape == (24 * 12, 3) and np.isfinite(positions).all()
    assert _accessor(gltf, prim.indices).size == 3 * len(model.faces)
    assert len(gltf.skins[0].joints) == 24
    anim = gltf.animations[0]
    assert len(anim.channels) == 25  # 24 rotations and the root translation
    times = _accessor(gltf, anim.samplers[0].input)
    np.testing.assert_allclose(times[:, 0], np.arange(10) / 20.0, atol=1e-6)
    smpl = read_smpl_npz(entry["smpl"])
    rots = _accessor(gltf, anim.samplers[4].output)  # joint 4: the left knee
    want = Rotation.from_rotvec(smpl["poses"][:, 12:15]).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(rots * want, axis=-1)), 1.0, atol=1e-5)


def test_formats_and_errors(shared_data, tmp_path):
    assert parse_formats("bvh, smpl,bvh") == ("bvh", "smpl")
    with pytest.raises(ValueError, match="export format 'fbx'"):
        parse_formats("bvh,fbx")
    assert [p.name for p in export_files(tmp_path / "s", ("npy", "mesh"))] == [
        "s.npy", "s_joints.npy", "frame_0000.obj", "s.glb"]
    with pytest.raises(ValueError, match="'mesh': needs an SMPL"):
        export_motion(tmp_path / "m", joints=_real_joints(shared_data), formats="mesh")
    with pytest.raises(ValueError, match="needs HumanML3D"):
        export_motion(tmp_path / "k", joints=np.zeros((4, 21, 3)), formats="smpl",
                      skeleton="kit")


def test_foot_clean_up_keeps_the_root_unless_told(shared_data, tmp_path):
    from tcat2m_jax.motion import recover_from_ric

    feats = np.load(shared_data / "humanml3d" / "new_joint_vecs" / "012314.npy")[:60]
    feats = feats.astype(np.float32)
    glide = np.asarray(recover_from_ric(feats, 22), np.float64)
    glide[..., 0] += 0.03 * np.arange(60)[:, None]  # carried over the floor on planted feet
    trans = {}
    for name, kw in (("raw", {"clean_feet": False}), ("keep", {}),
                     ("follow", {"keep_root": False})):
        entry = export_motion(tmp_path / name, joints=glide, features=feats, formats="smpl",
                              up="y", **kw)
        assert entry.get("root_follows_feet") == {"raw": None, "keep": False,
                                                  "follow": True}[name]
        trans[name] = read_smpl_npz(entry["smpl"])["trans"]
    # The root's own path on the ground; the heights up to the one move that puts the (cleaned)
    # lowest foot on the floor.
    np.testing.assert_allclose(trans["keep"][:, [0, 2]], trans["raw"][:, [0, 2]], atol=1e-6)
    for name in ("keep", "follow"):
        rise = trans[name][:, 1] - trans["raw"][:, 1]
        np.testing.assert_allclose(rise, rise[0], atol=1e-6)
        assert abs(rise[0]) < 0.02
    travel = {k: np.linalg.norm(np.diff(v[:, [0, 2]], axis=0), axis=-1).sum()
              for k, v in trans.items()}
    assert travel["follow"] < 0.7 * travel["raw"], travel


def test_glb_bones_have_smpl_names_and_feet_on_the_floor(shared_data, tmp_path):
    pygltflib = pytest.importorskip("pygltflib")
    from tcat2m_jax.export.bone_names import JOINT_NAMES
    from tcat2m_jax.motion.body_model import body_forward

    model = load_body_model(write_synthetic_body(tmp_path / "body.npz"))
    joints = np.load(shared_data / "humanml3d" / "new_joints" / "007005.npy")[:60]
    floor = joints[:, FEET, 1].min()
    entry = export_motion(tmp_path / "m", joints=joints, formats=("smpl", "mesh"),
                          body_model=model, up="y")
    names, world = _gltf_joints(pygltflib.GLTF2().load(entry["glb"]))
    assert names == list(JOINT_NAMES["humanml3d"]) + ["left_hand", "right_hand"]
    # The fitted body's bones are not the clip's: the floor is re-fitted, in the glTF skeleton
    # (as pygltflib reads it) and in the SMPL parameters (driving the body model).
    lowest = world[:, [names.index(JOINT_NAMES["humanml3d"][j]) for j in FEET], 1].min()
    assert abs(lowest - floor) < 0.01, (lowest, floor)
    smpl = read_smpl_npz(entry["smpl"])
    poses = smpl["poses"][:, :72].reshape(-1, 24, 3)
    _, body = body_forward(model, smpl["betas"][:10], poses, smpl["trans"])
    assert abs(np.asarray(body)[:, FEET, 1].min() - floor) < 0.01
    mixamo = export_motion(tmp_path / "x", joints=joints[:5], formats="mesh", body_model=model,
                           names="mixamo")
    names, _ = _gltf_joints(pygltflib.GLTF2().load(mixamo["glb"]))
    assert names[0] == "mixamorig:Hips" and names[22:] == ["left_hand", "right_hand"]


def test_smpl_z_up_with_a_body_model_stands_on_the_floor(shared_data, tmp_path):
    from tcat2m_jax.motion.body_model import body_forward

    model = load_body_model(write_synthetic_body(tmp_path / "body.npz"))  # rest pelvis 0.9 m up
    joints = _real_joints(shared_data, 40)
    smpl = read_smpl_npz(export_motion(tmp_path / "m", joints=joints, formats="smpl",
                                       body_model=model)["smpl"])
    poses = smpl["poses"][:, :72].reshape(-1, 24, 3)
    _, body = body_forward(model, smpl["betas"][:10], poses, smpl["trans"])
    body = np.asarray(body)
    assert abs(body[:, FEET, 2].min() - joints[:, FEET, 1].min()) < 0.01  # z up, on the floor
    np.testing.assert_allclose(body[:, 0], joints[:, 0, [0, 2, 1]] * [1, -1, 1], atol=0.03)


def test_an_export_that_fails_half_way_leaves_nothing(shared_data, tmp_path):
    from tests.motion._synthetic_body import write_tube_body

    tube = load_body_model(write_tube_body(tmp_path / "tube.npz"))  # no shape blend shapes
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ValueError, match=r"shape blend shapes \(shapedirs\) do not move"):
        export_motion(out / "m", joints=_real_joints(shared_data), formats="npy,bvh,smpl,mesh",
                      body_model=tube)
    assert list(out.iterdir()) == []  # the .npy and .bvh written before the fit are gone too
    entry = export_motion(out / "m", joints=_real_joints(shared_data), formats="npy,bvh")
    assert sorted(p.name for p in out.iterdir()) == ["m.bvh", "m_joints.npy"]
    assert entry["bvh"] == str(out / "m.bvh") and (out / "m.bvh").is_file()
    with pytest.raises(ValueError, match="export option names"):
        export_motion(out / "n", joints=_real_joints(shared_data), formats="bvh", names="maya")
    with pytest.raises(ValueError, match="export option 'keep_roots'"):
        export_motion(out / "n", joints=_real_joints(shared_data), formats="bvh",
                      keep_roots=True)
