"""Foot clean-up: pin the feet the motion says are on the ground, with a short leg IK (numpy).

    clean_feet(joints [T, J, 3], contacts [T, 4], skeleton, *, threshold=0.5, blend=4,
               min_frames=2, max_height=0.12, max_speed=2.4, max_travel=2.0, max_gap=None,
               keep_root=True) -> [T, J, 3]
    contacts_from_features(features [T, F], skeleton) -> [T, 4]

`contacts` are the model's own foot-contact channels (features 259:263 for HumanML3D; columns
left heel, left toe, right heel, right toe = `fid_l + fid_r`). For each foot:

1. contact frames of a joint (heel or toe): its channel is above `threshold`, and, since a
   model's channel can be on while the foot swings, the joint is within `max_height` leg lengths
   of the clip's lowest foot joint and slower than `max_speed` leg lengths per second; runs
   shorter than `min_frames` are dropped;
2. with `keep_root=True` (default) the root keeps the motion's trajectory and only the legs
   move, so the motion's travel is kept; with `keep_root=False` the root moves with the planted
   feet (`root_follow.py`): the whole body shifts on the ground plane, eased over `blend`
   frames, so that the contact joints stop drifting. A figure gliding over the floor on planted
   feet then loses that travel (a generated walk loses most of it), a figure that steps loses
   the root's drift between steps; heights and the pose do not change;
3. the contact frames are found again on these joints, and runs over which the joint still
   travels more than `max_travel` leg lengths are dropped (with `keep_root`: a figure gliding
   without steps, no pin the legs could reach); each run is pinned at the joint's mean position
   over it: the foot's correction is the pull of the toe onto its pin while the toe is pinned
   (the heel lifts first), else the heel's;
4. between two contacts at most `max_gap` frames apart (default one second) the correction eases
   from the one to the next over the swing, where the foot is in the air; otherwise it eases in
   and out over `blend` frames (smoothstep);
5. a two-bone IK on the leg (hip fixed, thigh and shin keep their lengths, the knee stays in the
   plane of its original bend) moves the ankle by the correction, as far as the leg reaches;
   every joint below the ankle moves with it.

Above the hips only the ground-plane shift of step 2 changes. The foot-skating ratio
(`eval/physics.py`) measures the result (docs/animation.md).
"""

from __future__ import annotations

import numpy as np

from tcat2m_jax.motion.recover import feature_slices
from tcat2m_jax.motion.root_follow import root_follow_shift
from tcat2m_jax.motion.skeleton import Skeleton

__all__ = ["clean_feet", "contacts_from_features", "leg_chains"]

# Leg lengths per second under which a planted foot counts as standing (`root_follow.py`).
_STILL = 0.12


def contacts_from_features(features, skeleton: Skeleton) -> np.ndarray:
    """`[T, 4]` foot-contact channels of de-normalised features `[T, 12 J - 1]`."""
    features = np.asarray(features)
    if features.ndim != 2 or features.shape[1] != skeleton.feature_dim:
        raise ValueError(f"features: expected shape [T, {skeleton.feature_dim}] for skeleton "
                         f"{skeleton.name!r}, got {tuple(features.shape)}")
    return features[:, feature_slices(skeleton)["contacts"]]


def leg_chains(skeleton: Skeleton) -> list[tuple[int, int, int, tuple[int, int]]]:
    """`(hip, knee, ankle, (heel, toe))` of the left and right leg.

    The leg is the kinematic chain holding the foot joints; hip, knee and ankle are its first
    three joints below the root (for KIT the contact "heel" is the ball, below the ankle)."""
    out = []
    for heel, toe in (skeleton.fid_l, skeleton.fid_r):
        chain = next(c for c in skeleton.kinematic_chains if heel in c and toe in c)
        if chain[0] != 0 or len(chain) < 4:
            raise ValueError(f"skeleton {skeleton.name!r}: foot joints {heel, toe} are not on a "
                             "leg chain from the root")
        out.append((chain[1], chain[2], chain[3], (heel, toe)))
    return out


def _segments(on: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """`[(start, end)]` runs of True in `on [T]`, end exclusive, at least `min_frames` long."""
    edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e - s >= min_frames]


def _pinned_shift(pos: np.ndarray, on: np.ndarray, *, min_frames: int, max_travel: float):
    """Correction `[T, 3]` pulling one joint (`pos [T, 3]`) onto its pins, and where it is set
    `[T]` (the frames of the pieces short enough to pin, see the module)."""
    shift, known = np.zeros_like(pos), np.zeros(len(pos), dtype=bool)
    for s, e in _segments(on, min_frames):
        piece = pos[s:e]
        travel = np.linalg.norm(piece[:, [0, 2]] - piece[:1, [0, 2]], axis=-1).max()
        if travel > max_travel:
            continue  # the joint really moves: a pin here would drag the leg
        shift[s:e], known[s:e] = piece.mean(axis=0) - piece, True
    return shift, known


def _ease(a: np.ndarray, b: np.ndarray, n: int | np.integer) -> np.ndarray:
    """`n` values `[n, 3]` easing from `a [3]` to `b [3]` (smoothstep), both ends excluded."""
    x = np.arange(1, n + 1) / (n + 1)
    x = (x * x * (3 - 2 * x))[:, None]
    return a + (b - a) * x


def _fill(shift: np.ndarray, known: np.ndarray, *, blend: int, max_gap: int) -> np.ndarray:
    """`shift [T, 3]` set between the known frames: eased from one contact to the next across a
    gap of at most `max_gap` frames, otherwise eased to 0 within `blend` frames of a contact."""
    out = shift.copy()
    idx = np.flatnonzero(known)
    zero = np.zeros(3)
    bounds = [(-1, idx[0])] + [(a, b) for a, b in zip(idx[:-1], idx[1:], strict=True)
                               if b > a + 1] + [(idx[-1], len(shift))]
    for a, b in bounds:
        gap = b - a - 1
        if gap <= 0:
            continue
        start = shift[a] if a >= 0 else zero
        end = shift[b] if b < len(shift) else zero
        if 0 <= a and b < len(shift) and gap <= max_gap:
            out[a + 1 : b] = _ease(start, end, gap)
            continue
        n = min(blend, gap)
        out[a + 1 : b] = 0.0
        if a >= 0:
            out[a + 1 : a + 1 + n] = _ease(start, zero, n)
        if b < len(shift):
            out[b - n : b] = _ease(zero, end, n)
    return out


def _two_bone_ik(hip, knee, ankle, goal):
    """New knee and ankle `[T, 3]` reaching `goal` from `hip`; lengths and bend plane kept."""
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    reach = goal - hip
    d = np.linalg.norm(reach, axis=-1)
    d_ok = np.clip(d, np.abs(l1 - l2) + 1e-6, (l1 + l2) * (1 - 1e-6))
    u = reach / np.maximum(d, 1e-9)[:, None]
    # The knee's side: its original offset from the hip-goal line (fallback: forward, +z).
    side = knee - hip
    side = side - np.sum(side * u, axis=-1, keepdims=True) * u
    fallback = np.cross(u, np.array([1.0, 0.0, 0.0]))
    small = np.linalg.norm(side, axis=-1) < 1e-6
    side[small] = fallback[small]
    v = side / np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
    along = (l1**2 - l2**2 + d_ok**2) / (2 * d_ok)
    up = np.sqrt(np.maximum(l1**2 - along**2, 0.0))
    new_knee = hip + u * along[:, None] + v * up[:, None]
    new_ankle = hip + u * d_ok[:, None]
    return new_knee, new_ankle


def _descendants(skeleton: Skeleton, j: int) -> list[int]:
    out, frontier = [], [j]
    while frontier:
        k = frontier.pop()
        kids = [c for c, p in enumerate(skeleton.parents) if p == k]
        out.extend(kids)
        frontier.extend(kids)
    return out


def clean_feet(joints, contacts, skeleton: Skeleton, *, threshold: float = 0.5,
               blend: int = 4, min_frames: int = 2, max_height: float = 0.12,
               max_speed: float = 2.4, max_travel: float = 2.0,
               max_gap: int | None = None, keep_root: bool = True) -> np.ndarray:
    """`joints [T, J, 3]` with the contact feet pinned (see the module). Returns a new array.

    `keep_root=True` (default) keeps the root's trajectory (only the legs move, and a figure
    gliding on planted feet keeps gliding); `False` moves the whole body with the planted feet."""
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (skeleton.joints_num, 3) or len(arr) < 2:
        raise ValueError(f"joints: expected shape [T >= 2, {skeleton.joints_num}, 3] for "
                         f"skeleton {skeleton.name!r}, got {tuple(arr.shape)}")
    c = np.asarray(contacts, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 4 or len(c) not in (len(arr), len(arr) - 1):
        raise ValueError(f"contacts: expected shape [T, 4] or [T-1, 4] with T = {len(arr)}, got "
                         f"{tuple(c.shape)}")
    if len(c) == len(arr) - 1:  # features describe frames 0..T-2: the last frame repeats
        c = np.concatenate([c, c[-1:]], axis=0)
    if blend < 0 or min_frames < 1:
        raise ValueError(f"blend >= 0 and min_frames >= 1 expected, got {blend}, {min_frames}")
    if max_gap is None:
        max_gap = int(round(skeleton.fps))
    legs = leg_chains(skeleton)
    parents = np.maximum(np.asarray(skeleton.parents), 0)
    leg = np.mean([np.linalg.norm(arr[:, [k, a]] - arr[:, parents[[k, a]]], axis=-1).sum(-1)
                   for _, k, a, _ in legs])
    feet = [j for *_, pair in legs for j in pair]  # the contact channels' order
    floor = arr[:, feet, 1].min()

    def contact(joints: np.ndarray, col: int) -> np.ndarray:
        """`[T]` contact frames of foot joint `feet[col]` before the run checks (step 1)."""
        pos = joints[:, feet[col]]
        step = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
        speed = np.minimum(np.concatenate([step, step[-1:]]), np.concatenate([step[:1], step]))
        return ((c[:, col] > threshold) & (pos[:, 1] - floor < max_height * leg)
                & (speed < max_speed * leg / skeleton.fps))

    if not keep_root:
        planted = np.zeros((len(arr), 4), dtype=bool)
        for col in range(4):
            for s, e in _segments(contact(arr, col), min_frames):
                planted[s:e, col] = True
        shift = root_follow_shift(arr[:, feet].reshape(-1, 2, 2, 3), planted.reshape(-1, 2, 2),
                                  blend=blend, still=_STILL * leg / skeleton.fps)
        arr = arr + shift[:, None]
    out = arr.copy()
    for side, (hip, knee, ankle, (heel, toe)) in enumerate(legs):
        pulls, knowns = [], []
        for col, j in ((2 * side, heel), (2 * side + 1, toe)):
            pull, known = _pinned_shift(arr[:, j], contact(arr, col), min_frames=min_frames,
                                        max_travel=max_travel * leg)
            pulls.append(pull)
            knowns.append(known)
        known = knowns[0] | knowns[1]
        if not known.any():
            continue
        # The toe holds the foot while it is down (the heel lifts first); the heel otherwise.
        shift = np.where(knowns[1][:, None], pulls[1], pulls[0])
        shift = _fill(shift, known, blend=blend, max_gap=max_gap)
        new_knee, new_ankle = _two_bone_ik(arr[:, hip], arr[:, knee], arr[:, ankle],
                                           arr[:, ankle] + shift)
        moved = np.linalg.norm(shift, axis=-1) > 0
        out[moved, knee], out[moved, ankle] = new_knee[moved], new_ankle[moved]
        below = _descendants(skeleton, ankle)
        out[:, below] += (out[:, ankle] - arr[:, ankle])[:, None]
    return out
