"""A synthetic body model with the real SMPL layout, made in the test (never a real model).

24 joints over SMPL's kinematic tree (`kintree_table`), a random template of `per_joint` vertices
around each rest joint (HumanML3D's T-pose with reference bone lengths, hands beyond the
wrists), random shape blend shapes [V, 3, 10], pose blend shapes [V, 3, 207], a joint regressor
averaging each joint's own vertices, skinning weights shared between a joint and its parent,
triangles within each joint's vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcat2m_jax.motion.rest_pose import rest_offsets
from tcat2m_jax.motion.skeleton import HUMANML3D
from tcat2m_jax.motion.smpl_ik import SMPL_PARENTS


def rest_skeleton() -> np.ndarray:
    """`[24, 3]` rest joints: the T-pose, pelvis at 0.9 m, hands 8 cm past the wrists."""
    offsets = rest_offsets(HUMANML3D, lengths="reference")
    joints = np.zeros((24, 3))
    joints[0] = (0.0, 0.9, 0.0)
    for j in range(1, 22):
        joints[j] = joints[SMPL_PARENTS[j]] + offsets[j]
    joints[22] = joints[20] + (0.08, 0.0, 0.0)
    joints[23] = joints[21] + (-0.08, 0.0, 0.0)
    return joints


def write_synthetic_body(path: Path, *, seed: int = 0, per_joint: int = 12) -> Path:
    rng = np.random.default_rng(seed)
    n_j = 24
    owner = np.repeat(np.arange(n_j), per_joint)
    verts = rest_skeleton()[owner] + rng.normal(0.0, 0.03, (len(owner), 3))
    regressor = np.zeros((n_j, len(owner)))
    regressor[owner, np.arange(len(owner))] = 1.0 / per_joint
    # Regress the exact rest joints: shift each cluster so that its mean is the joint.
    verts += (rest_skeleton() - regressor @ verts)[owner]
    weights = np.zeros((len(owner), n_j))
    share = rng.uniform(0.0, 0.4, len(owner))
    parent = np.maximum(np.asarray(SMPL_PARENTS), 0)[owner]
    weights[np.arange(len(owner)), owner] = 1.0 - share
    weights[np.arange(len(owner)), parent] += share
    faces = np.concatenate([j * per_joint + np.stack([np.zeros(per_joint - 2, int),
                                                      np.arange(1, per_joint - 1),
                                                      np.arange(2, per_joint)], -1)
                            for j in range(n_j)])
    kintree = np.stack([np.asarray(SMPL_PARENTS), np.arange(n_j)])
    kintree[0, 0] = 4294967295 % 2**31  # the root's parent is a large number in the real files
    np.savez(path, v_template=verts, shapedirs=rng.normal(0.0, 0.01, (len(owner), 3, 10)),
             posedirs=rng.normal(0.0, 0.002, (len(owner), 3, 207)), J_regressor=regressor,
             weights=weights, kintree_table=kintree, f=faces)
    return path


def write_tube_body(path: Path, *, sides: int = 10, rings: int = 6, radius: float = 0.045,
                    size_shape: bool = False) -> Path:
    """The same layout with a body-like surface for pictures: a closed-ish tube around every bone
    (rings along it, skinned to the bone's joint and blended into its child's), a small ring at
    every joint that the regressor averages (so the rest joints are exact), no blend shapes; with
    `size_shape` one shape blend shape (beta 0: the whole body 5% larger per unit), so that its
    betas can be fitted to a motion's bone lengths."""
    joints = rest_skeleton()
    parents = np.asarray(SMPL_PARENTS)
    verts, owner, faces = [], [], []
    weights = []
    angle = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    for j in range(1, 24):
        a, b = joints[parents[j]], joints[j]
        axis = (b - a) / np.linalg.norm(b - a)
        ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(axis, ref)
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        r = radius * (1.6 if j in (1, 2, 3, 6, 9) else 1.0) * (0.7 if j >= 18 else 1.0)
        start = len(verts)
        for k, s in enumerate(np.linspace(0.0, 1.0, rings)):
            centre = a + (b - a) * s
            for t in angle:
                verts.append(centre + r * (np.cos(t) * u + np.sin(t) * v))
                w = np.zeros(24)
                w[parents[j]], w[j] = 1.0 - 0.5 * s**2, 0.5 * s**2
                weights.append(w)
                owner.append(-1)
            if k:
                base = start + (k - 1) * sides
                for t in range(sides):
                    n = (t + 1) % sides
                    faces.append((base + t, base + n, base + sides + t))
                    faces.append((base + n, base + sides + n, base + sides + t))
    for j in range(24):  # the regressor's ring at each joint
        for t in angle:
            verts.append(joints[j] + 0.01 * np.array([np.cos(t), 0.0, np.sin(t)]))
            w = np.zeros(24)
            w[j] = 1.0
            weights.append(w)
            owner.append(j)
    verts, owner = np.asarray(verts), np.asarray(owner)
    regressor = np.zeros((24, len(verts)))
    for j in range(24):
        regressor[j, owner == j] = 1.0 / sides
    kintree = np.stack([parents, np.arange(24)])
    shapedirs = np.zeros((len(verts), 3, 10))
    if size_shape:
        shapedirs[:, :, 0] = 0.05 * verts
    np.savez(path, v_template=verts, shapedirs=shapedirs,
             posedirs=np.zeros((len(verts), 3, 207)), J_regressor=regressor,
             weights=np.asarray(weights), kintree_table=kintree, f=np.asarray(faces))
    return path
