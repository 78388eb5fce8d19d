"""Write a synthetic dataset in the exact HumanML3D layout, from procedural motions.

`write_synthetic_dataset(out_dir)` writes, for every clip of every category of
`synth_motions.CATEGORIES`:

* `new_joint_vecs/ID.npy` `[T-1, 263]` float32: `tcat2m_jax.motion.features.extract_features`
  of the procedural joints `[T, 22, 3]` (retargeted to HumanML3D's reference skeleton, feet on
  the floor, frame 0 at the origin facing +z);
* `new_joints/ID.npy` `[T-1, 22, 3]` float32: `recover_from_ric(new_joint_vecs/ID.npy, 22)`, as
  in HumanML3D (whose `new_joints` have the feature frame count, e.g. 116 for clip 000000);
* `texts/ID.txt`: 3 caption lines `caption#word/POS ...#0.0#0.0` (`synth_captions`);
* `train.txt` / `val.txt` / `test.txt` (about 80/10/10, stratified by category, deterministic)
  and `all.txt`;
* `Mean.npy` / `Std.npy` `[263]`: mean and std of the training split's feature frames, the std
  averaged within each feature group (root angular velocity, root linear velocity, root height,
  ric positions, 6D rotations, local velocities, foot contacts) as HumanML3D's
  `cal_mean_variance` does (its 7 groups are visible in the released `Std.npy`: one value per
  group). HumanML3D computes them over every file in `new_joint_vecs/`; here over `train.txt`
  only, so that validation and test clips do not leak into the normalisation;
* `synth_categories.json` `{id: category}` (ground truth) and a `README.txt`;
* `phases/ID.npy` `[T-1]` float32: the phase of the clip's action at every feature frame
  (`synth_motions` module docstring; read with `data.phases`), and `synth_phases.json` naming
  the categories whose phase is cyclic.

Clip durations are 2 to 9.8 s at 20 fps: 41 to 197 joint frames, 40 to 196 feature frames, all
inside HumanML3D's [40, 200] length filter. Everything is deterministic from `seed`.
`dataset="kit"` writes the KIT-ML variant (21 joints, millimetres, 12.5 fps, 251 dims; 25 to
123 feature frames, inside KIT's [24, 200]).

Known property of the representation (HumanML3D's, reproduced by `extract_features`): the root
angular velocity is `asin` of the half-angle quaternion step, and the facing quaternions change
sign where the smoothed facing passes through -z relative to frame 0; on that one frame the
velocity has the wrong sign, so clips turning through 180 degrees (circles, about-turns) recover
with a heading error of twice one step after it. `new_joints` is the recovery, as in HumanML3D.
"""

from __future__ import annotations

import functools
import json
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.data.phases import PHASES_DIR, PHASES_FILE
from tcat2m_jax.data.synth_captions import caption_lines
from tcat2m_jax.data.synth_motions import CATEGORIES, CYCLIC_PHASE, generate_clip, to_kit

__all__ = ["MAX_CLIPS_PER_CATEGORY", "SPLIT_FRACTIONS", "estimated_bytes", "normalization_stats",
           "regenerate_attributes", "write_synthetic_dataset"]

# Every clip's features stay in memory until Mean/Std are computed (about 0.1 MB each): 2000
# clips per action (24,000 clips, above HumanML3D's 14,616) is about 3 GB of memory and 3.5 GB of
# disk. More is refused, as is a dataset the free space of the output's disk cannot hold.
MAX_CLIPS_PER_CATEGORY = 2000

SPLIT_FRACTIONS = {"train": 0.8, "val": 0.1, "test": 0.1}
_MARKER = "synth_categories.json"
_SUBDIRS = ("new_joints", "new_joint_vecs", "texts", PHASES_DIR)
# Clips are edge-padded to this many frames so that one jit compilation serves every length.
_PAD_FRAMES = 200
CAPTIONS_PER_CLIP = 3  # caption lines written per clip (texts/ID.txt)
_MAX_ATTEMPTS = 8

_README = """\
Synthetic {dataset}-layout dataset written by tcat2m_jax (tcat2m data synth).

What it is: procedural stick-figure motions of a {joints_num}-joint body ({dataset} joint order,
HumanML3D's reference bone lengths, y up, {units}, {fps} fps) for {num_categories} action
categories ({categories}), {per_category} clips each, seed {seed}, with 3 generated captions per
clip. It is meant for tests, CPU smoke runs and debugging of the text-to-motion pipeline, not for
evaluating models: the motions are keyframed, not captured, and the captions come from templates.

Layout (as HumanML3D): new_joint_vecs/ID.npy [T-1, {dim}] features (extract_features of the
procedural joints), new_joints/ID.npy [T-1, {joints_num}, 3] (= recover_from_ric of the
features), texts/ID.txt ('caption#word/POS ...#0.0#0.0', NOUN/VERB as lemmas), Mean.npy/Std.npy
(train split, per-group std as in HumanML3D), train/val/test/all.txt, synth_categories.json
(id -> ground-truth action category), phases/ID.npy [T-1] (the action's phase in [0, 1] at
every feature frame) and synth_phases.json (which categories' phases are cyclic).
"""


def normalization_stats(features: Sequence[np.ndarray], joints_num: int = 22):
    """HumanML3D's `Mean`, `Std` over the frames of `features` (a list of `[T_i, F]`).

    The std is replaced by its mean within each of the 7 feature groups. Returns two `[F]` float32
    arrays. A group whose std is 0 (a constant feature) gets std 1 so normalising stays finite.
    """
    data = np.concatenate([np.asarray(f, dtype=np.float64) for f in features], axis=0)
    j = joints_num
    if data.shape[-1] != 12 * j - 1:
        raise ValueError(f"features: expected {12 * j - 1} columns for {j} joints, got "
                         f"{data.shape[-1]}")
    mean = data.mean(axis=0)
    std = data.std(axis=0)
    bounds = (0, 1, 3, 4, 4 + (j - 1) * 3, 4 + (j - 1) * 9, 4 + (j - 1) * 9 + j * 3, 12 * j - 1)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        group = std[a:b].mean()
        std[a:b] = group if group > 0 else 1.0
    return mean.astype(np.float32), std.astype(np.float32)


@functools.lru_cache(maxsize=2)
def _feature_fns(dataset: str):
    """Jitted `extract_features` / `recover_from_ric` of `dataset`'s skeleton (padded inputs)."""
    try:
        import jax

        from tcat2m_jax.motion import get_skeleton, recover_from_ric
        from tcat2m_jax.motion.features import extract_features
    except ImportError as e:  # pragma: no cover - only while tcat2m_jax.motion is incomplete
        raise ImportError(f"write_synthetic_dataset needs tcat2m_jax.motion: {e}") from e

    skeleton = get_skeleton(dataset)
    extract = jax.jit(lambda j: extract_features(j, skeleton))
    recover = jax.jit(lambda f: recover_from_ric(f, skeleton.joints_num))
    return extract, recover


def _features_and_joints(joints: np.ndarray, extract, recover) -> tuple[np.ndarray, np.ndarray]:
    """`[T, J, 3]` -> (features `[T-1, 12J-1]`, recovered joints `[T-1, J, 3]`), float32.

    The clip is padded by repeating its last frame. That leaves the first T-1 feature frames
    unchanged: the floor height is a minimum, the facing smoothing replicates edges ("nearest")
    anyway, and every other step is per frame or uses frame 0. `recover_from_ric` is causal.
    """
    t = len(joints)
    if not 2 <= t <= _PAD_FRAMES:
        raise ValueError(f"clip length: expected 2..{_PAD_FRAMES} frames, got {t}")
    padded = np.concatenate([joints, np.repeat(joints[-1:], _PAD_FRAMES - t, axis=0)], axis=0)
    feats = np.asarray(extract(padded.astype(np.float32)))
    recovered = np.asarray(recover(feats))
    return feats[: t - 1].astype(np.float32), recovered[: t - 1].astype(np.float32)


def _stratified_split(ids_by_category: dict[str, list[str]], rng: np.random.Generator):
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for cat in sorted(ids_by_category):
        ids = list(ids_by_category[cat])
        rng.shuffle(ids)
        n = len(ids)
        n_val = max(1, int(round(SPLIT_FRACTIONS["val"] * n))) if n >= 3 else 0
        n_test = max(1, int(round(SPLIT_FRACTIONS["test"] * n))) if n >= 3 else 0
        splits["val"] += ids[:n_val]
        splits["test"] += ids[n_val : n_val + n_test]
        splits["train"] += ids[n_val + n_test :]
    return {k: sorted(v) for k, v in splits.items()}


def estimated_bytes(clips: int, dataset: str = "humanml3d") -> int:
    """About the bytes `clips` clips take on disk: clips of the middle length (feature frames
    `[T-1]`: 118 for HumanML3D, 74 for KIT) with their features, joints and phases (float32),
    a caption file and a file system block's slack for each of the 4 files."""
    frames, joints = (118, 22) if dataset == "humanml3d" else (74, 21)
    per_clip = frames * (12 * joints - 1 + 3 * joints + 1) * 4 + 4 * 2048 + 512
    return clips * per_clip


def _check_size(out: Path, clips_per_category: int, num_categories: int, dataset: str) -> None:
    """Refuse past `MAX_CLIPS_PER_CATEGORY`, or when the disk of `out` cannot hold the estimate."""
    name = "clips_per_category (--clips-per-category)"
    clips = clips_per_category * num_categories
    needed = estimated_bytes(clips, dataset)
    if clips_per_category > MAX_CLIPS_PER_CATEGORY:
        raise ValueError(f"{name}: expected at most {MAX_CLIPS_PER_CATEGORY} clips per action, "
                         f"got {clips_per_category} ({clips} clips, about "
                         f"{fs.format_bytes(needed)} of disk)")
    free = shutil.disk_usage(_existing_parent(out)).free
    if needed > free:
        raise ValueError(f"{name}: {clips_per_category} clips per action ({clips} clips) need "
                         f"about {fs.format_bytes(needed)}, more than the "
                         f"{fs.free_space(out)}; choose fewer clips or another --out")


def _existing_parent(path: Path) -> Path:
    while not path.is_dir() and path != path.parent:
        path = path.parent
    return path


def _prepare_out_dir(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir: {str(out)!r} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / _MARKER).is_file():
        raise ValueError(
            f"out_dir: {str(out)!r} is not empty and holds no synthetic dataset "
            f"({_MARKER}); refusing to write into it"
        )
    if (out / _MARKER).is_file() and not overwrite:
        raise FileExistsError(f"out_dir: {str(out)!r} holds a synthetic dataset already; pass "
                              "--overwrite (overwrite=True) to replace it, or choose another "
                              "folder")
    for sub in _SUBDIRS:
        if (out / sub).is_symlink():
            raise ValueError(f"out_dir: {out / sub} is a symlink; refusing to write through it")
        if (out / sub).is_dir():  # an earlier synthetic dataset: replace it entirely
            shutil.rmtree(out / sub)
        (out / sub).mkdir(parents=True, exist_ok=True)


def _clip_plan(seed: int, categories: Sequence[str], clips_per_category: int):
    """(clip id, category, index within the category) of every clip, in writing order; the
    ids are a seeded permutation, so they do not reveal the categories."""
    total = len(categories) * clips_per_category
    order = np.random.default_rng([seed, 0]).permutation(total)
    for k in range(total):
        ci, i = divmod(k, clips_per_category)
        yield f"{int(order[k]):06d}", categories[ci], i


def _clip_rng(seed: int, category: str, i: int, attempt: int) -> np.random.Generator:
    return np.random.default_rng([seed, 1 + CATEGORIES.index(category), i, attempt])


def regenerate_attributes(data_dir, ids: Sequence[str], *, seed: int, clips_per_category: int,
                          categories: Sequence[str] = CATEGORIES, fps: float = 20.0
                          ) -> dict[str, tuple[str, dict]]:
    """id -> (category, caption attributes) of clips `ids` of the synthetic dataset at
    `data_dir`, drawn again from the seed and sizes it was written with (`tcat2m data synth
    --seed --clips-per-category`; README.txt states both). Each clip's captions are drawn again
    too and their sentences must equal its `texts/ID.txt`'s (the POS lemmas may come from an
    older lemmatiser): ValueError naming the clip when they differ (another seed, size or
    generator version)."""
    data_dir = Path(data_dir)
    wanted = set(ids)
    out: dict[str, tuple[str, dict]] = {}
    for clip_id, cat, i in _clip_plan(seed, categories, clips_per_category):
        if clip_id not in wanted:
            continue
        saved = (data_dir / "texts" / f"{clip_id}.txt").read_text().splitlines()
        for attempt in range(_MAX_ATTEMPTS):
            rng = _clip_rng(seed, cat, i, attempt)
            clip = generate_clip(rng, cat, fps=fps)
            drawn = caption_lines(rng, cat, clip.attributes, num=CAPTIONS_PER_CLIP)
            if [x.split("#")[0] for x in drawn] == [x.split("#")[0] for x in saved]:
                out[clip_id] = (cat, clip.attributes)
                break
        else:
            raise ValueError(f"{data_dir / 'texts' / (clip_id + '.txt')}: not the captions of "
                             f"clip {clip_id} drawn with seed={seed}, clips_per_category="
                             f"{clips_per_category}, categories={list(categories)}")
    missing = sorted(wanted - set(out))
    if missing:
        raise ValueError(f"ids: {missing[:5]} are not clips of a {len(categories)} x "
                         f"{clips_per_category} synthetic dataset")
    return out


def write_synthetic_dataset(out_dir, *, clips_per_category: int = 24, seed: int = 0,
                            categories: Sequence[str] = CATEGORIES,
                            dataset: Literal["humanml3d", "kit"] = "humanml3d",
                            overwrite: bool = False) -> dict:
    """Write the dataset to `out_dir` (see the module docstring); returns a summary dict.

    `dataset="kit"` writes the KIT-ML variant instead: the same motions mapped to KIT's 21 joints
    (`synth_motions.to_kit`), millimetres, 12.5 fps, 251-dim features (KIT has no built-in
    reference skeleton, so each clip keeps its own bone lengths, all equal here).
    The summary has `path`, `dataset`, `clips`, `frames` (feature frames in total),
    `categories`, `clips_per_category`, `seed`, `splits` (clip counts) and `seconds` (wall time).
    `out_dir` must be empty, absent, or an earlier synthetic dataset, which is replaced only
    with `overwrite=True` (FileExistsError otherwise); a folder holding anything else is refused.
    """
    start = time.perf_counter()
    if isinstance(clips_per_category, bool) or not isinstance(clips_per_category, int) or \
            clips_per_category < 1:
        raise ValueError(f"clips_per_category: expected an integer >= 1, got "
                         f"{clips_per_category!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    unknown = [c for c in categories if c not in CATEGORIES]
    if unknown or not categories:
        raise ValueError(f"categories: expected a non-empty subset of {CATEGORIES}, got "
                         f"{list(categories)!r}")
    if dataset not in ("humanml3d", "kit"):
        raise ValueError(f"dataset: expected 'humanml3d' or 'kit', got {dataset!r}")
    fps, joints_num = (20.0, 22) if dataset == "humanml3d" else (12.5, 21)
    out = Path(out_dir)
    _check_size(out, clips_per_category, len(categories), dataset)
    _prepare_out_dir(out, overwrite)
    extract, recover = _feature_fns(dataset)

    ids_by_category: dict[str, list[str]] = {c: [] for c in categories}
    category_of: dict[str, str] = {}
    features_of: dict[str, np.ndarray] = {}
    frames = 0
    for clip_id, cat, i in _clip_plan(seed, categories, clips_per_category):
        for attempt in range(_MAX_ATTEMPTS):
            rng = _clip_rng(seed, cat, i, attempt)
            clip = generate_clip(rng, cat, fps=fps)
            source = clip.joints if dataset == "humanml3d" else to_kit(clip.joints)
            feats, joints = _features_and_joints(source, extract, recover)
            # HumanML3D's IK gives NaN for a bone exactly opposite its rest direction.
            if np.isfinite(feats).all() and np.isfinite(joints).all():
                break
        else:  # pragma: no cover - never seen; guards against a silent NaN file
            raise RuntimeError(f"clip {clip_id} ({cat}): non-finite features in "
                               f"{_MAX_ATTEMPTS} attempts")
        fs.save_npy(out / "new_joint_vecs" / f"{clip_id}.npy", feats)
        fs.save_npy(out / "new_joints" / f"{clip_id}.npy", joints)
        fs.save_npy(out / PHASES_DIR / f"{clip_id}.npy", clip.phase[: len(feats)])
        lines = caption_lines(rng, cat, clip.attributes, num=CAPTIONS_PER_CLIP)
        fs.write_text(out / "texts" / f"{clip_id}.txt", "\n".join(lines) + "\n")
        ids_by_category[cat].append(clip_id)
        category_of[clip_id] = cat
        features_of[clip_id] = feats
        frames += len(feats)

    splits = _stratified_split(ids_by_category, np.random.default_rng([seed, 2]))
    for name, ids in (*splits.items(), ("all", sorted(category_of))):
        fs.write_text(out / f"{name}.txt", "".join(f"{i}\n" for i in ids))
    mean, std = normalization_stats([features_of[i] for i in splits["train"] or sorted(
        category_of)], joints_num)
    fs.save_npy(out / "Mean.npy", mean)
    fs.save_npy(out / "Std.npy", std)
    fs.write_text(out / _MARKER, json.dumps(dict(sorted(category_of.items())), indent=1) + "\n")
    fs.write_text(out / PHASES_FILE, json.dumps(
        {"cyclic": sorted(c for c in categories if c in CYCLIC_PHASE)}, indent=1) + "\n")
    fs.write_text(out / "README.txt", _README.format(
        num_categories=len(categories), categories=", ".join(categories),
        per_category=clips_per_category, seed=seed, dataset=dataset, fps=fps,
        joints_num=joints_num, dim=12 * joints_num - 1,
        units="metres" if dataset == "humanml3d" else "millimetres"))
    return {
        "path": str(out),
        "dataset": dataset,
        "clips": len(category_of),
        "frames": frames,
        "categories": list(categories),
        "clips_per_category": clips_per_category,
        "seed": seed,
        "splits": {k: len(v) for k, v in splits.items()},
        "seconds": round(time.perf_counter() - start, 2),
    }
