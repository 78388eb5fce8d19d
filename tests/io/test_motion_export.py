"""Every export format of a motion: the AMASS-style .npz, .obj frames and the animated .glb of a
synthetic SMPL-layout body (read back by pygltflib), the fitted body's joint error, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tcat2m_jax.io.motion_export import export_files, export_motion, parse_formats
from tcat2m_jax.io.smpl_npz import read_smpl_npz
from tcat2m_jax.motion.body_model import load_body_model
from tests.motion._synthetic_body import write_synthetic_body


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
    assert doc["poses"].shape == (24, 156) and doc["trans"].shape == (24, 3)
    assert doc["mocap_framerate"] == 20.0 and doc["gender"] == "neutral"
    assert np.abs(doc["poses"][:, 66:]).max() == 0.0 and doc["betas"].shape == (10,)
    with np.load(entry["smpl"], allow_pickle=False) as f:  # numbers and a string, no pickles
        assert set(f.files) == {"poses", "trans", "betas", "mocap_framerate", "gender"}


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


def test_foot_clean_up_moves_the_root_unless_keep_root(shared_data, tmp_path):
    from tcat2m_jax.motion import recover_from_ric

    feats = np.load(shared_data / "humanml3d" / "new_joint_vecs" / "012314.npy")[:60]
    feats = feats.astype(np.float32)
    glide = np.asarray(recover_from_ric(feats, 22), np.float64)
    glide[..., 0] += 0.03 * np.arange(60)[:, None]  # carried over the floor on planted feet
    trans = {}
    for name, kw in (("raw", {"clean_feet": False}), ("keep", {"keep_root": True}),
                     ("follow", {})):
        entry = export_motion(tmp_path / name, joints=glide, features=feats, formats="smpl", **kw)
        assert entry.get("root_follows_feet") == {"raw": None, "keep": False,
                                                  "follow": True}[name]
        trans[name] = read_smpl_npz(entry["smpl"])["trans"]
    np.testing.assert_allclose(trans["keep"], trans["raw"], atol=1e-6)  # the root's own path
    np.testing.assert_allclose(trans["follow"][:, 1], trans["raw"][:, 1], atol=1e-6)
    travel = {k: np.linalg.norm(np.diff(v[:, [0, 2]], axis=0), axis=-1).sum()
              for k, v in trans.items()}
    assert travel["follow"] < 0.7 * travel["raw"], travel
