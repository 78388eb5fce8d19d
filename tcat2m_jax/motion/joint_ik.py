"""Joint positions -> joint rotations against a rest skeleton (numpy), and its forward kinematics.

    global_rotations(joints [T, J, 3], parents, rest [J, 3], *, hinges=()) -> [T, J, 3, 3]
    local_rotations(global_rot [T, J, 3, 3], parents) -> [T, J, 3, 3]
    forward_kinematics(local_rot [T, J, 3, 3], root_pos [T, 3], parents, rest [J, 3]) -> [T, J, 3]

`rest [J, 3]` are the rest pose's bone offsets (joint minus parent; row 0 is ignored). A joint's
global rotation `G_j` takes its rest bones onto its current bones, and the forward kinematics
`p_j = p_parent + G_parent @ rest_j` (BVH and SMPL alike) undoes it:

- one child: the shortest arc taking the rest bone onto the current bone in the parent's frame
  (the parent's twist carries down the chain). For a joint listed in `hinges` (hip, knee,
  shoulder) the twist about its bone is then set by the next joint's bend: the plane of this bone
  and the next one (the knee's, the ankle's, the elbow's plane) is turned onto the rest pose's
  plane of the two bones, so that knees and elbows bend about one axis. The rest plane is that
  of the two rest bones, or where they are parallel (a straight T-pose limb) the plane in which a
  down-pointing limb bends backwards (knees) and a sideways limb forwards (elbows). The twist
  fades out as the bend straightens (below `HINGE_MIN_DEG`, where the plane is not determined);
- several children: the least-squares rotation (Kabsch) of the rest child bones onto the current
  ones (exact when they move rigidly, as SMPL's do);
- no child: the parent's rotation (local identity).

Where each joint's child bones have the rest lengths and, at branches, the rest shape, FK
reproduces the positions exactly; otherwise the bone directions are kept and lengths are the rest's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HINGE_MIN_DEG", "children", "forward_kinematics", "global_rotations", "kabsch",
           "local_rotations", "shortest_arc"]

# Bends of the next joint below HINGE_MIN_DEG leave the twist to the parent chain; above
# 2 * HINGE_MIN_DEG they set it fully; linear in between.
HINGE_MIN_DEG = 10.0


def children(parents) -> list[list[int]]:
    """The child joints of each joint."""
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations `[T, 3, 3]` about unit `axis [T, 3]` by `angle [T]` radians (Rodrigues)."""
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def shortest_arc(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotation matrices `[T, 3, 3]` taking unit `u [T, 3]` onto unit `v [T, 3]` (Rodrigues)."""
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u * v, axis=-1)
    k = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-12)[:, None], 0.0)
    # Opposite vectors: any axis perpendicular to u.
    opposite = (s <= 1e-12) & (c < 0)
    if opposite.any():
        perp = np.cross(u[opposite], np.array([1.0, 0.0, 0.0]))
        bad = np.linalg.norm(perp, axis=-1) < 1e-6
        perp[bad] = np.cross(u[opposite][bad], np.array([0.0, 1.0, 0.0]))
        k[opposite] = perp / np.linalg.norm(perp, axis=-1, keepdims=True)
    kx = np.zeros(u.shape[:-1] + (3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    eye = np.broadcast_to(np.eye(3), kx.shape)
    return eye + s[:, None, None] * kx + (1 - c)[:, None, None] * (kx @ kx)


def kabsch(rest: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Rotations `[T, 3, 3]` best taking `rest [C, 3]` onto `cur [T, C, 3]` (least squares)."""
    h = np.einsum("ci,tcj->tij", rest, cur)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    fix = np.broadcast_to(np.eye(3), h.shape).copy()
    fix[:, 2, 2] = d
    return np.swapaxes(vt, 1, 2) @ fix @ np.swapaxes(u, 1, 2)


def _rest_hinge(bone: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Unit normal `[3]` of the rest plane of `bone` and the `nxt` bone (see the module)."""
    b, n = _unit(bone), _unit(nxt)
    normal = np.cross(b, n)
    if np.linalg.norm(normal) > np.sin(np.radians(2 * HINGE_MIN_DEG)):
        return _unit(normal)
    bend = np.array([0.0, 0.0, -1.0]) if b[1] < -0.5 else np.array([0.0, 0.0, 1.0])
    return _unit(np.cross(b, b + bend))


def _twist(glob: np.ndarray, bone: np.ndarray, nxt: np.ndarray, rest_hinge: np.ndarray):
    """`glob [T, 3, 3]` turned about the current `bone [T, 3]` so that it takes `rest_hinge` onto
    the plane normal of `bone` and `nxt [T, 3]`, weighted by the bend (see the module)."""
    u = _unit(bone)
    cross = np.cross(u, _unit(nxt))
    sin_bend = np.linalg.norm(cross, axis=-1)
    cur = cross / np.maximum(sin_bend, 1e-12)[:, None]
    mapped = np.einsum("tij,j->ti", glob, rest_hinge)
    angle = np.arctan2(np.sum(u * np.cross(mapped, cur), axis=-1), np.sum(mapped * cur, axis=-1))
    bend = np.degrees(np.arcsin(np.clip(sin_bend, 0.0, 1.0)))
    weight = np.clip((bend - HINGE_MIN_DEG) / HINGE_MIN_DEG, 0.0, 1.0)
    return _axis_angle_matrix(u, weight * angle) @ glob


def global_rotations(joints: np.ndarray, parents, rest: np.ndarray, *,
                     hinges: tuple[int, ...] = ()) -> np.ndarray:
    """Global rotation `[T, J, 3, 3]` of every joint (see the module). Parents before children."""
    joints = np.asarray(joints, dtype=np.float64)
    t_len, j_num = joints.shape[:2]
    kids = children(parents)
    eye = np.broadcast_to(np.eye(3), (t_len, 3, 3))
    glob = np.zeros((t_len, j_num, 3, 3))
    for j in range(j_num):
        parent_rot = glob[:, parents[j]] if parents[j] >= 0 else eye
        if not kids[j]:
            glob[:, j] = parent_rot
            continue
        bones = joints[:, kids[j]] - joints[:, j : j + 1]  # [T, C, 3]
        if len(kids[j]) > 1:
            glob[:, j] = kabsch(rest[kids[j]], bones)
            continue
        c = kids[j][0]
        cur = np.einsum("tji,tj->ti", parent_rot, bones[:, 0])  # the bone in the parent's frame
        swing = shortest_arc(np.broadcast_to(_unit(rest[c]), cur.shape), _unit(cur))
        glob[:, j] = parent_rot @ swing
        if j in hinges and len(kids[c]) == 1:
            g = kids[c][0]
            glob[:, j] = _twist(glob[:, j], bones[:, 0], joints[:, g] - joints[:, c],
                                _rest_hinge(rest[c], rest[g]))
    return glob


def local_rotations(glob: np.ndarray, parents) -> np.ndarray:
    """`[T, J, 3, 3]` rotation of each joint relative to its parent (`G_parent^T G_j`)."""
    local = glob.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            local[:, j] = np.swapaxes(glob[:, p], 1, 2) @ glob[:, j]
    return local


def forward_kinematics(local: np.ndarray, root_pos: np.ndarray, parents,
                       rest: np.ndarray) -> np.ndarray:
    """Positions `[T, J, 3]`: `p_j = p_parent + G_parent @ rest_j`, `G_j = G_parent @ local_j`."""
    t_len, j_num = local.shape[:2]
    pos = np.zeros((t_len, j_num, 3))
    glob = np.zeros_like(local)
    for j, p in enumerate(parents):
        if p < 0:
            pos[:, j], glob[:, j] = root_pos, local[:, j]
        else:
            pos[:, j] = pos[:, p] + np.einsum("tij,j->ti", glob[:, p], rest[j])
            glob[:, j] = glob[:, p] @ local[:, j]
    return pos
