"""SMPL / SMPL-H / SMPL-X body models from a user's `.npz` file, run in JAX (linear blend skinning).

    load_body_model(path) -> BodyModel
    rest_joints(model, betas [B]) -> [J, 3]
    body_forward(model, betas [B], poses [T, J, 3], trans [T, 3])
        -> (verts [T, V, 3], joints [T, J, 3])
    fit_betas(model, bone_lengths [22], *, num_betas=10) -> [num_betas]

The file is the licensed model converted to `.npz` (numbers only; a `.pkl` needs chumpy and is
refused): `v_template [V, 3]`, `shapedirs [V, 3, B]`, `posedirs [V, 3, 9 (J-1)]`,
`J_regressor [J, V]`, `weights [V, J]`, `kintree_table [2, J]` (row 0: parents), `f [F, 3]`.
SMPL has J = 24, SMPL-H 52, SMPL-X 55; the first 22 joints are the body joints of HumanML3D.

The model (SMPL, Loper et al. 2015): shaped vertices `v_template + shapedirs . betas`, rest
joints `J_regressor @ shaped`, pose blend shapes `posedirs . (R_j - I)_{j >= 1}`, then skinning
by the world transforms of the kinematic chain (`G_j = G_parent [R_j | J_j - J_parent]`), and the
root translation `trans`. The joints returned are the posed rest joints (the chain's `G_j`
origins), as SMPL tools report them. Pose `[T, J, 3]` is axis-angle per joint.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

__all__ = ["BodyModel", "body_forward", "fit_betas", "load_body_model", "rest_joints",
           "rodrigues"]

_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


class BodyModel(NamedTuple):
    """Arrays of a body model (see the module); `parents` is a tuple (static under jit)."""

    v_template: jax.Array  # [V, 3]
    shapedirs: jax.Array  # [V, 3, B]
    posedirs: jax.Array  # [V, 3, 9 (J-1)]
    j_regressor: jax.Array  # [J, V]
    weights: jax.Array  # [V, J]
    faces: np.ndarray  # [F, 3] int
    parents: tuple[int, ...]  # [J], -1 for the root

    @property
    def num_joints(self) -> int:
        return len(self.parents)


def load_body_model(path) -> BodyModel:
    """Read an SMPL-family `.npz` (see the module). ValueError / FileNotFoundError naming the
    file and what is missing or wrong."""
    path = Path(path)
    if path.suffix.lower() == ".pkl":
        raise ValueError(f"body model {path}: a .pkl model needs chumpy, which is not supported; "
                         "convert it to .npz (numbers only) first")
    if not path.is_file():
        raise FileNotFoundError(f"body model {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in _KEYS if k not in f.files]
            if missing:
                raise ValueError(f"body model {path}: missing arrays {missing} (expected an "
                                 f"SMPL / SMPL-H / SMPL-X .npz with {list(_KEYS)})")
            arrays = {k: np.asarray(f[k]) for k in _KEYS}
    except ValueError as e:
        if str(e).startswith("body model"):
            raise
        raise ValueError(f"body model {path}: not a numbers-only .npz ({e})") from None
    except OSError as e:
        raise ValueError(f"body model {path}: not a .npz file ({e})") from None
    v = arrays["v_template"]
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"body model {path}: v_template has shape {v.shape}, expected [V, 3]")
    n_v = v.shape[0]
    parents = [int(p) for p in arrays["kintree_table"][0]]
    n_j = len(parents)
    parents[0] = -1
    expect = {"shapedirs": (n_v, 3, None), "posedirs": (n_v, 3, 9 * (n_j - 1)),
              "J_regressor": (n_j, n_v), "weights": (n_v, n_j), "f": (None, 3)}
    for key, shape in expect.items():
        got = arrays[key].shape
        if len(got) != len(shape) or any(s is not None and s != g
                                          for s, g in zip(shape, got, strict=True)):
            want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
            raise ValueError(f"body model {path}: {key} has shape {got}, expected {want}")
    if n_j < 22 or any(not -1 <= p < j for j, p in enumerate(parents)):
        raise ValueError(f"body model {path}: kintree_table must list >= 22 joints, each parent "
                         "before its child")
    faces = arrays["f"].astype(np.int64)
    if faces.min() < 0 or faces.max() >= n_v:
        raise ValueError(f"body model {path}: f indexes vertices outside [0, {n_v})")
    as32 = lambda a: jnp.asarray(a, jnp.float32)
    return BodyModel(as32(v), as32(arrays["shapedirs"]), as32(arrays["posedirs"]),
                     as32(arrays["J_regressor"]), as32(arrays["weights"]), faces, tuple(parents))


def rodrigues(aa: Float[ArrayLike, "*B 3"]) -> Float[Array, "*B 3 3"]:
    """Axis-angle `[..., 3]` -> rotation matrices `[..., 3, 3]` (smooth at 0). Takes numpy
    arrays too (the poses of a clip read from disk)."""
    theta2 = jnp.sum(aa * aa, axis=-1, keepdims=True)[..., None]  # [..., 1, 1]
    theta = jnp.sqrt(theta2 + 1e-16)
    zero = jnp.zeros_like(aa[..., 0])
    k = jnp.stack([zero, -aa[..., 2], aa[..., 1], aa[..., 2], zero, -aa[..., 0],
                   -aa[..., 1], aa[..., 0], zero], axis=-1).reshape(*aa.shape[:-1], 3, 3)
    small = theta2 < 1e-8
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / (theta2 + 1e-16))
    return jnp.broadcast_to(jnp.eye(3, dtype=aa.dtype), k.shape) + a * k + b * (k @ k)


def _shaped(model: BodyModel, betas: jax.Array) -> jax.Array:
    b = betas.shape[-1]
    return model.v_template + jnp.einsum("vcb,b->vc", model.shapedirs[..., :b], betas)


def rest_joints(model: BodyModel, betas) -> jax.Array:
    """`[J, 3]` rest joints of the body of shape `betas [B]` (B <= the model's)."""
    return model.j_regressor @ _shaped(model, jnp.asarray(betas, jnp.float32))


def _chain(parents, rots: jax.Array, joints: jax.Array):
    """World rotations `[J, 3, 3]` and joint origins `[J, 3]` of one pose."""
    g_rot, g_pos = [rots[0]], [joints[0]]
    for j in range(1, len(parents)):
        p = parents[j]
        g_rot.append(g_rot[p] @ rots[j])
        g_pos.append(g_pos[p] + g_rot[p] @ (joints[j] - joints[p]))
    return jnp.stack(g_rot), jnp.stack(g_pos)


def body_forward(model: BodyModel, betas, poses, trans):
    """`(verts [T, V, 3], joints [T, J, 3])` of `poses [T, J, 3]` (axis-angle), `trans [T, 3]`."""
    poses = jnp.asarray(poses, jnp.float32)
    if poses.ndim != 3 or poses.shape[1:] != (model.num_joints, 3):
        raise ValueError(f"poses: expected shape [T, {model.num_joints}, 3], got "
                         f"{tuple(poses.shape)}")
    trans = jnp.asarray(trans, jnp.float32)
    if trans.shape != (poses.shape[0], 3):
        raise ValueError(f"trans: expected shape ({poses.shape[0]}, 3), got {tuple(trans.shape)}")
    arrays = (model.v_template, model.shapedirs, model.posedirs, model.j_regressor, model.weights)
    return _forward(arrays, jnp.asarray(betas, jnp.float32), poses, trans, parents=model.parents)


@functools.partial(jax.jit, static_argnames=("parents",))
def _forward(arrays, betas, poses, trans, *, parents):
    v_template, shapedirs, posedirs, j_regressor, weights = arrays
    shaped = v_template + jnp.einsum("vcb,b->vc", shapedirs[..., : betas.shape[-1]], betas)
    rest = j_regressor @ shaped
    eye = jnp.eye(3, dtype=jnp.float32)

    def one(pose, t):
        rots = rodrigues(pose)  # [J, 3, 3]
        feature = (rots[1:] - eye[None]).reshape(-1)
        posed = shaped + jnp.einsum("vcp,p->vc", posedirs, feature)
        g_rot, g_pos = _chain(parents, rots, rest)
        shift = g_pos - jnp.einsum("jab,jb->ja", g_rot, rest)  # G_j applied to rest joint j
        rot_v = jnp.einsum("vj,jab->vab", weights, g_rot)
        verts = jnp.einsum("vab,vb->va", rot_v, posed) + weights @ shift
        return verts + t[None], g_pos + t[None]

    return jax.vmap(one)(poses, trans)


def fit_betas(model: BodyModel, bone_lengths, *, num_betas: int = 10, steps: int = 8,
              ridge: float = 1e-3) -> np.ndarray:
    """Shape `[num_betas]` whose rest body has the 22 body bones of `bone_lengths [22]` (root 0).

    Rest joints are linear in the betas, so each Gauss-Newton step on the bone-length residuals
    is a small linear least squares, damped by `ridge` times the mean curvature (numpy).
    ValueError when the model's shape blend shapes do not move its joints (nothing to fit)."""
    lengths = np.asarray(bone_lengths, dtype=np.float64)[1:22]
    num_betas = min(num_betas, model.shapedirs.shape[-1])
    reg = np.asarray(model.j_regressor, np.float64)[:22]
    j0 = reg @ np.asarray(model.v_template, np.float64)  # [22, 3]
    jd = np.einsum("jv,vcb->jcb", reg, np.asarray(model.shapedirs, np.float64)[..., :num_betas])
    if num_betas < 1 or not np.abs(jd).max() > 1e-12:
        raise ValueError("body model: its shape blend shapes (shapedirs) do not move the joints "
                         "(J_regressor @ shapedirs is zero), so its betas cannot be fitted to "
                         "the motion's bone lengths; use a real SMPL / SMPL-H / SMPL-X model")
    parents = np.asarray(model.parents[:22])
    child = np.arange(1, 22)
    betas = np.zeros(num_betas)
    for _ in range(steps):
        joints = j0 + jd @ betas
        bone = joints[child] - joints[parents[child]]  # [21, 3]
        norm = np.linalg.norm(bone, axis=-1)
        jac = np.einsum("kc,kcb->kb", bone / norm[:, None], jd[child] - jd[parents[child]])
        resid = norm - lengths
        gram = jac.T @ jac
        damp = ridge * np.trace(gram) / num_betas  # relative to the model's shape scale
        betas = betas - np.linalg.solve(gram + damp * np.eye(num_betas),
                                        jac.T @ resid + damp * betas)
    return betas
