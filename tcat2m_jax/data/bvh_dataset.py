"""A folder of a user's BVH motion capture -> a dataset in the HumanML3D layout, to train on.

    bvh_joints(path, *, fps=20, scale=None) -> [T, 22, 3] metres, y up, at `fps`
    bvh_folder_to_dataset(src, out, *, fps=20, scale=None, overwrite=False) -> report (dict)

Joints are found by name (`export/bone_names.humanml3d_index`: SMPL names, Mixamo's `mixamorig:*`,
Blender Rigify's, CMU's `Hips / LeftUpLeg / ...`); a file lacking one of the 22 joints is
skipped with its reason. Positions come from the file's forward kinematics
(`formats/bvh.bvh_forward_kinematics`), are resampled linearly to `fps`, and scaled to metres:
`scale` given, or guessed from the figure's height (a standing body 1-2.5 units tall is metres,
100-250 centimetres, 1000-2500 millimetres; 40-100 inches). The layout:

    OUT/new_joint_vecs/ID.npy   features [T-1, 263] (`motion.extract_features`, HumanML3D's steps)
    OUT/new_joints/ID.npy       joints [T-1, 22, 3] recovered from the features
    OUT/texts/ID.txt            copied from SRC/ID.txt where there is one (caption lines)
    OUT/Mean.npy, Std.npy       over all clips (`data.synthetic.normalization_stats`)
    OUT/all.txt, train.txt      every clip (move ids to val.txt / test.txt as you like)

An OUT that holds anything is refused unless `overwrite` (`--overwrite`); then the dataset is
replaced: the clip files of the layout's folders that the new dataset does not have are
removed (other files are left alone), so no old motion stays behind unlisted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.export.bone_names import humanml3d_index
from tcat2m_jax.formats.bvh import bvh_forward_kinematics, read_bvh

__all__ = ["bvh_folder_to_dataset", "bvh_joints"]

_HEIGHT_UNITS = ((0.8, 2.6, 1.0), (40.0, 100.0, 0.0254), (80.0, 260.0, 0.01),
                 (800.0, 2600.0, 0.001))  # (lowest, highest figure height, metres per unit)


def _guess_scale(joints: np.ndarray, path: Path) -> float:
    height = float(np.ptp(joints[0, :, 1]))
    for lo, hi, metres in _HEIGHT_UNITS:
        if lo <= height <= hi:
            return metres
    raise ValueError(f"{path}: cannot tell the units from the figure's height {height:.3g} "
                     "(expected metres, inches, centimetres or millimetres); pass --scale")


def _resample(joints: np.ndarray, src_fps: float, fps: float) -> np.ndarray:
    t_src = np.arange(len(joints)) / src_fps
    t_new = np.arange(0.0, t_src[-1] + 1e-9, 1.0 / fps)
    idx = np.clip(np.searchsorted(t_src, t_new, side="right") - 1, 0, len(joints) - 2)
    w = ((t_new - t_src[idx]) * src_fps)[:, None, None]
    return joints[idx] * (1 - w) + joints[idx + 1] * w


def bvh_joints(path, *, fps: float = 20.0, scale: float | None = None) -> np.ndarray:
    """The 22 HumanML3D joints `[T, 22, 3]` (metres, y up, `fps`) of a BVH file (see module)."""
    path = Path(path)
    bvh = read_bvh(path)
    found: dict[int, int] = {}
    for i, name in enumerate(bvh["names"]):
        j = humanml3d_index(name)
        if j is not None and j not in found:
            found[j] = i
    missing = [j for j in range(22) if j not in found]
    if missing:
        from tcat2m_jax.export.bone_names import JOINT_NAMES

        names = [JOINT_NAMES["humanml3d"][j] for j in missing]
        raise ValueError(f"{path}: no joint for {names} (names of SMPL, Mixamo, Rigify or CMU "
                         "expected)")
    if len(bvh["motion"]) < 2 or not bvh["frame_time"] > 0:
        raise ValueError(f"{path}: expected >= 2 frames and a positive Frame Time")
    joints = bvh_forward_kinematics(bvh)[:, [found[j] for j in range(22)]]
    metres = scale if scale is not None else _guess_scale(joints, path)
    return _resample(joints * metres, 1.0 / bvh["frame_time"], fps)


_LAYOUT = {"new_joint_vecs": ".npy", "new_joints": ".npy", "texts": ".txt"}
CAPTION_FILE_LIMIT = 1024 * 1024  # bytes of one SRC/ID.txt


def _check_out(out: Path, overwrite: bool) -> None:
    if fs.taken(out) and not out.is_dir():
        raise NotADirectoryError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"--out {out}: not empty (a dataset already?); pass --overwrite "
                              "(overwrite=True) to replace the dataset in it, or choose an "
                              "empty folder")
    for sub in _LAYOUT:
        fs.make_dir(out / sub)


def bvh_folder_to_dataset(src, out, *, fps: float = 20.0, scale: float | None = None,
                          overwrite: bool = False) -> dict:
    """Convert every `SRC/*.bvh` (see the module); returns `{"clips", "skipped": {file: why}}`."""
    import jax

    from tcat2m_jax.data.synthetic import normalization_stats
    from tcat2m_jax.motion import extract_features, recover_from_ric
    from tcat2m_jax.motion.skeleton import HUMANML3D

    src, out = Path(src), Path(out)
    files = sorted(src.glob("*.bvh"))
    if not files:
        raise FileNotFoundError(f"{src}: no .bvh files")
    extract = jax.jit(lambda j: extract_features(j, HUMANML3D))
    recover = jax.jit(lambda f: recover_from_ric(f, 22))
    _check_out(out, overwrite)
    ids, feats, skipped = [], [], {}
    for path in files:
        try:
            joints = bvh_joints(path, fps=fps, scale=scale)
        except ValueError as e:
            skipped[path.name] = str(e)
            continue
        if len(joints) < 3:
            skipped[path.name] = f"{path}: fewer than 3 frames at {fps} fps"
            continue
        f = np.asarray(extract(joints.astype(np.float32)))
        caption = path.with_suffix(".txt")
        text = None
        if caption.exists():
            try:
                text = fs.read_small_text(caption, what="caption file",
                                          limit=CAPTION_FILE_LIMIT)
            except ValueError as e:
                skipped[path.name] = str(e)
                continue
        fs.save_npy(out / "new_joint_vecs" / f"{path.stem}.npy", f)
        fs.save_npy(out / "new_joints" / f"{path.stem}.npy", np.asarray(recover(f)))
        if text is not None:
            fs.write_text(out / "texts" / f"{path.stem}.txt", text)
        elif fs.taken(out / "texts" / f"{path.stem}.txt"):  # an old dataset's caption
            (out / "texts" / f"{path.stem}.txt").unlink()
        ids.append(path.stem)
        feats.append(f)
    if not ids:
        raise ValueError(f"{src}: no usable .bvh file ({len(skipped)} skipped: "
                         f"{next(iter(skipped.values()))})")
    mean, std = normalization_stats(feats, 22)
    fs.save_npy(out / "Mean.npy", mean)
    fs.save_npy(out / "Std.npy", std)
    for split in ("all", "train", "val", "test"):
        listed = ids if split in ("all", "train") else []
        if split in ("all", "train") or fs.taken(out / f"{split}.txt"):
            fs.write_text(out / f"{split}.txt", "".join(f"{i}\n" for i in listed))
    keep = set(ids)
    for sub, suffix in _LAYOUT.items():  # an old dataset's clips do not stay behind
        for old in (out / sub).glob(f"*{suffix}"):
            if old.stem not in keep and (old.is_file() or old.is_symlink()):
                old.unlink()
    return {"out": str(out), "clips": len(ids), "frames": int(sum(len(f) for f in feats)),
            "captions": sum((out / "texts" / f"{i}.txt").is_file() for i in ids),
            "skipped": skipped}
