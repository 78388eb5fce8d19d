"""Meshes: one Wavefront `.obj` per frame, and an animated, skinned glTF binary (`.glb`).

    write_obj(path, verts [V, 3], faces [F, 3]) -> Path
    write_glb(path, *, rest_verts [V, 3], faces [F, 3], weights [V, J], parents [J],
              rest_joints [J, 3], rotations [T, J, 4] (x, y, z, w), root [T, 3], fps,
              names=None) -> Path

The `.glb` (glTF 2.0) holds the shaped rest mesh, a skin over one node per joint (named `names`,
e.g. SMPL's `pelvis`, `left_hip`, ... of `export/bone_names.body_joint_names`; rest offsets as
node translations, inverse bind matrices `translate(-rest_joint)`), the four largest skinning
weights per vertex, and one animation: every joint's local rotation per frame and the root
node's translation (`trans + rest_joints[0]` in SMPL's convention), linear interpolation. A glTF
viewer skins it (linear blend skinning); SMPL's pose blend shapes are in the `.obj` frames only.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps

__all__ = ["write_glb", "write_obj"]


def write_obj(path, verts, faces) -> Path:
    """`v x y z` lines then 1-based `f a b c` lines; returns the path."""
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"verts [V, 3] and faces [F, 3] expected, got {verts.shape}, "
                         f"{faces.shape}")
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return fs.write_text(path, "\n".join(lines) + "\n")


class _Buffer:
    """The binary chunk: typed arrays appended 4-byte aligned, each with its accessor."""

    def __init__(self):
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, kind: str, *, target: int | None = None,
            bounds: bool = False) -> int:
        component = {np.float32: 5126, np.uint32: 5125, np.uint16: 5123}[array.dtype.type]
        while len(self.data) % 4:
            self.data.append(0)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": array.nbytes}
        if target is not None:
            view["target"] = target
        self.data.extend(np.ascontiguousarray(array).tobytes())
        self.views.append(view)
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            acc["min"] = flat.min(axis=0).tolist()
            acc["max"] = flat.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def write_glb(path, *, rest_verts, faces, weights, parents, rest_joints, rotations, root,
              fps: float, names=None) -> Path:
    """The animated skinned `.glb` (see the module); returns the path."""
    verts = np.asarray(rest_verts, np.float32)
    faces = np.asarray(faces, np.uint32)
    weights = np.asarray(weights, np.float64)
    rest_joints = np.asarray(rest_joints, np.float64)
    rotations = np.asarray(rotations, np.float32)
    root = np.asarray(root, np.float32)
    n_j = len(parents)
    if weights.shape != (len(verts), n_j) or rest_joints.shape != (n_j, 3):
        raise ValueError(f"weights [V, J] and rest_joints [J, 3] expected for V={len(verts)}, "
                         f"J={n_j}, got {weights.shape}, {rest_joints.shape}")
    if rotations.shape[1:] != (n_j, 4) or root.shape != (len(rotations), 3):
        raise ValueError(f"rotations [T, {n_j}, 4] and root [T, 3] expected, got "
                         f"{rotations.shape}, {root.shape}")
    fps = check_fps(fps)
    names = [f"joint{j}" for j in range(n_j)] if names is None else list(names)
    if len(names) != n_j or len(set(names)) != n_j:
        raise ValueError(f"names: expected {n_j} distinct joint names, got {len(names)}")
    top = np.argsort(-weights, axis=1)[:, :4]
    top_w = np.take_along_axis(weights, top, axis=1)
    top_w = (top_w / np.maximum(top_w.sum(axis=1, keepdims=True), 1e-12)).astype(np.float32)
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (n_j, 1, 1))
    inverse_bind[:, 3, :3] = -rest_joints  # column-major: the translation is the 4th column
    times = (np.arange(len(rotations)) / fps).astype(np.float32)

    buf = _Buffer()
    position = buf.add(verts, "VEC3", target=34962, bounds=True)
    indices = buf.add(faces.reshape(-1), "SCALAR", target=34963)
    joints_acc = buf.add(top.astype(np.uint16), "VEC4", target=34962)
    weights_acc = buf.add(top_w, "VEC4", target=34962)
    ibm = buf.add(inverse_bind.reshape(n_j, 16), "MAT4")
    time_acc = buf.add(times, "SCALAR", bounds=True)
    samplers, channels = [], []
    for j in range(n_j):
        out = buf.add(np.ascontiguousarray(rotations[:, j]), "VEC4")
        samplers.append({"input": time_acc, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": j, "target": {"node": j, "path": "rotation"}})
    out = buf.add(root, "VEC3")
    samplers.append({"input": time_acc, "output": out, "interpolation": "LINEAR"})
    channels.append({"sampler": n_j, "target": {"node": 0, "path": "translation"}})

    nodes = []
    for j, p in enumerate(parents):
        offset = rest_joints[j] - (rest_joints[p] if p >= 0 else 0.0)
        node = {"name": names[j], "translation": offset.tolist()}
        kids = [k for k, q in enumerate(parents) if q == j]
        if kids:
            node["children"] = kids
        nodes.append(node)
    nodes.append({"name": "body", "mesh": 0, "skin": 0})
    doc = {
        "asset": {"version": "2.0", "generator": "tcat2m-jax"},
        "scene": 0, "scenes": [{"nodes": [n_j, 0]}], "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": position, "JOINTS_0": joints_acc,
                                                   "WEIGHTS_0": weights_acc},
                                    "indices": indices, "mode": 4}]}],
        "skins": [{"joints": list(range(n_j)), "inverseBindMatrices": ibm, "skeleton": 0}],
        "animations": [{"name": "motion", "samplers": samplers, "channels": channels}],
        "buffers": [{"byteLength": 0}], "bufferViews": buf.views, "accessors": buf.accessors,
    }
    while len(buf.data) % 4:
        buf.data.append(0)
    doc["buffers"][0]["byteLength"] = len(buf.data)
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(buf.data)
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise ValueError(f"path: expected a .glb file name, got {str(path)!r}")
    return fs.write_bytes(path, struct.pack("<III", 0x46546C67, 2, total)
                          + struct.pack("<II", len(text), 0x4E4F534A) + text
                          + struct.pack("<II", len(buf.data), 0x004E4942) + bytes(buf.data))
