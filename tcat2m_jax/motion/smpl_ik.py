"""SMPL pose parameters from HumanML3D joints: an analytic IK, and an optional jitted optax fit.

    smpl_from_joints(joints [T, 22, 3], rest [22, 3] | None = None) -> SmplFit
    refine_fit(fit, joints [T, 22, 3], *, steps=30, learning_rate=0.01) -> SmplFit
    smpl_joints(fit) -> [T, 22, 3]  (forward kinematics of the fitted pose)

HumanML3D's 22 joints are SMPL's first 22 (same order and tree), so each joint's rotation
follows from the positions (`motion/joint_ik.py`: Kabsch at the pelvis and upper spine, swing
plus hinge twist along the limbs) against a rest pose:

- `rest` given: the rest joints of the user's body model (`body_model.rest_joints` of betas
  fitted to the motion's bone lengths, `body_model.fit_betas`), so the poses drive that model;
- `rest=None`: the T-pose of `motion/rest_pose.py` with the motion's own bone lengths and branch
  shape (an SMPL-like rest without a model file; SMPL's own template differs slightly).

`poses [T, 24, 3]` are axis-angle per SMPL joint (the hands, 22 and 23, zero), and
`trans [T, 3]` the root translation in SMPL's convention: pelvis = `trans + rest[0]`. Where the
rest's bones are not the motion's (a body model's), the height of `trans` is re-fitted so that the
lowest foot joint (ankles and toes) of the fitted pose over the motion lies where the input's
does (the floor).
The wrists, feet and head have no child among the 22 joints, so their own rotations are zero.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.spatial.transform import Rotation

from tcat2m_jax.motion.body_model import rodrigues
from tcat2m_jax.motion.joint_ik import forward_kinematics, global_rotations, local_rotations
from tcat2m_jax.motion.rest_pose import hinge_joints, rest_offsets
from tcat2m_jax.motion.skeleton import HUMANML3D

__all__ = ["SMPL_PARENTS", "SmplFit", "refine_fit", "smpl_from_joints", "smpl_joints"]

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


class SmplFit(NamedTuple):
    poses: np.ndarray  # [T, 24, 3] axis-angle
    trans: np.ndarray  # [T, 3]
    rest: np.ndarray  # [22, 3] rest joints the poses are relative to


def _check(joints) -> np.ndarray:
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (22, 3) or len(arr) < 1:
        raise ValueError(f"joints: expected HumanML3D joints [T, 22, 3], got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError("joints: contains NaN or infinite values")
    return arr


def _offsets(rest: np.ndarray) -> np.ndarray:
    parents = np.maximum(np.asarray(HUMANML3D.parents), 0)
    out = rest - rest[parents]
    out[0] = 0.0
    return out


def smpl_from_joints(joints, rest=None) -> SmplFit:
    """Analytic IK (see the module). `joints [T, 22, 3]` metres, y up."""
    arr = _check(joints)
    if rest is None:
        offsets = rest_offsets(HUMANML3D, arr, branches="fit")
        rest = np.zeros_like(offsets)
        for j, p in enumerate(HUMANML3D.parents):
            rest[j] = 0.0 if p < 0 else rest[p] + offsets[j]
    rest = np.asarray(rest, dtype=np.float64)[:22]
    if rest.shape != (22, 3):
        raise ValueError(f"rest: expected [22, 3] (or more) rest joints, got {rest.shape}")
    glob = global_rotations(arr, HUMANML3D.parents, _offsets(rest),
                            hinges=hinge_joints(HUMANML3D))
    local = local_rotations(glob, HUMANML3D.parents)
    poses = np.zeros((len(arr), 24, 3))
    poses[:, :22] = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(-1, 22, 3)
    fit = SmplFit(poses, arr[:, 0] - rest[0], rest)
    feet = list(HUMANML3D.fid_l + HUMANML3D.fid_r)
    fit.trans[:, 1] += arr[:, feet, 1].min() - smpl_joints(fit)[:, feet, 1].min()  # the floor
    return fit


def smpl_joints(fit: SmplFit) -> np.ndarray:
    """`[T, 22, 3]` joints of the fitted pose (the SMPL chain over `fit.rest`)."""
    local = Rotation.from_rotvec(fit.poses[:, :22].reshape(-1, 3)).as_matrix()
    local = local.reshape(len(fit.poses), 22, 3, 3)
    return forward_kinematics(local, fit.trans + fit.rest[0], HUMANML3D.parents,
                              _offsets(fit.rest))


def _fk_jnp(poses: jax.Array, root: jax.Array, offsets: jax.Array) -> jax.Array:
    rots = rodrigues(poses)  # [T, 22, 3, 3]
    g_rot, g_pos = [rots[:, 0]], [root]
    for j in range(1, 22):
        p = HUMANML3D.parents[j]
        g_pos.append(g_pos[p] + jnp.einsum("tab,b->ta", g_rot[p], offsets[j]))
        g_rot.append(g_rot[p] @ rots[:, j])
    return jnp.stack(g_pos, axis=1)


@jax.jit
def _refine(poses, trans, rest, joints, steps_mask, learning_rate):
    offsets = rest - rest[jnp.maximum(jnp.asarray(HUMANML3D.parents), 0)]
    opt = optax.adam(learning_rate)
    params = (poses, trans)

    def loss(params):
        p, t = params
        pred = _fk_jnp(p, t + rest[None, 0], offsets)
        return jnp.mean(jnp.sum((pred - joints) ** 2, axis=-1))

    def step(carry, active):
        params, state = carry
        grads = jax.grad(loss)(params)
        updates, new_state = opt.update(grads, state, params)
        new = optax.apply_updates(params, updates)
        keep = lambda a, b: jnp.where(active, a, b)
        return (jax.tree.map(keep, new, params), jax.tree.map(keep, new_state, state)), None

    (params, _), _ = jax.lax.scan(step, (params, opt.init(params)), steps_mask)
    return params


def refine_fit(fit: SmplFit, joints, *, steps: int = 30, learning_rate: float = 0.01) -> SmplFit:
    """A short jitted optax (Adam) fit of poses and translation to the joints [T, 22, 3], from
    `fit` (poses [T, 24, 3], trans [T, 3]); returns a `SmplFit` of the same shapes.

    Minimises the mean squared joint distance; `steps` rounds up to a multiple of 32 compiled
    steps (the extra ones are no-ops) so that step counts share a compile."""
    arr = _check(joints)
    if steps < 1:
        raise ValueError(f"steps: expected >= 1, got {steps}")
    padded = -(-steps // 32) * 32
    mask = jnp.arange(padded) < steps
    poses, trans = _refine(jnp.asarray(fit.poses[:, :22], jnp.float32),
                           jnp.asarray(fit.trans, jnp.float32),
                           jnp.asarray(fit.rest, jnp.float32), jnp.asarray(arr, jnp.float32),
                           mask, jnp.float32(learning_rate))
    out = fit.poses.copy()
    out[:, :22] = np.asarray(poses, np.float64)
    return SmplFit(out, np.asarray(trans, np.float64), fit.rest)
