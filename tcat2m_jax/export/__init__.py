"""Every file format a motion can be written in, from one place (generate, edit, `tcat2m export`).

    FORMATS = ("npy", "bvh", "smpl", "mesh", "gif", "mp4", "json")
    parse_formats("bvh,smpl") -> tuple of formats (ValueError naming an unknown one)
    export_files(stem, formats) -> the paths `export_motion` writes for `stem`
    check_export_options(**options) -> options (ValueError naming a bad one)
    export_motion(stem, joints=..., features=None, formats=..., skeleton=..., fps=...,
                  text=None, body_model=None, **options) -> index entry

Files of a motion `STEM` (`OUT/PREFIXii_SLUG`, `export/folder.py`):

    npy   STEM.npy (features [T, F], when there are features) and STEM_joints.npy [T, J, 3]
    bvh   STEM.bvh: T-pose rest, fitted bone lengths (`export/bvh.py`), feet cleaned
    smpl  STEM_smpl.npz: AMASS-style SMPL parameters (`export/smpl_npz.py`, `motion/smpl_ik.py`)
    mesh  STEM_mesh/frame_NNNN.obj per frame and STEM.glb (animated, skinned, SMPL joint
          names), needs a body model
    gif / mp4 / json   the stick-figure animation (`export/render.py`), joints as JSON

All or nothing: the files are written under a hidden folder beside them (`.STEM.partial/`) and
moved into place once every requested format is written; on an error the folder is removed and
the error raised, so no file of a half-written export is left.

Options (`EXPORT_OPTIONS`, the same on `tcat2m generate`, `edit` and `export`):

- `clean_feet=True`: with features (a generated motion), the feet are pinned from the model's
  contact channels (`motion/foot_cleanup.py`) before the bvh, smpl and mesh exports (the npy,
  gif and json files keep the motion as generated); `keep_root=True` (default): the root keeps
  its path, so the motion's travel is kept (a generated figure that glides keeps gliding: that
  is the model's to fix, the exporter does not hide it); `keep_root=False`: the root follows
  the planted feet, removing the travel they glide;
- `names` ("smpl", "mixamo", "rigify"): the bone names of the BVH and the glTF skeleton;
- `branches` ("fixed": the symmetric T-pose shared by every file, "fit": the motion's own hip
  and collar geometry) and `scale` (BVH units per metre, 100 for centimetres): the BVH's;
- `up` ("z", AMASS's convention, or "y") and `gender`: the SMPL `.npz`'s.

Feet on the floor: for the bvh, smpl and mesh exports the motion (feet cleaned) is moved up or
down so that its lowest foot joint (ankles and toes) over the whole motion is at height 0 (where
HumanML3D's clips have it; a generated motion's own floor can be centimetres off; the entry's
`floor_shift_m` says by how much), and each writer re-fits the floor after retargeting to its
rest skeleton (`export/bvh.py`, `motion/smpl_ik.py`), so the file's lowest foot is there too.

With a body model (`motion/body_model.py`), the smpl and mesh exports fit its betas to the
motion's bone lengths and its rest joints are the IK's rest; the entry then reports the fitted
body's mean joint error against the joints.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.motion.skeleton import get_skeleton

__all__ = ["EXPORT_OPTIONS", "FORMATS", "check_export_options", "export_files", "export_motion",
           "parse_formats"]

FORMATS = ("npy", "bvh", "smpl", "mesh", "gif", "mp4", "json")
# The export options and their defaults (see the module).
EXPORT_OPTIONS = {"clean_feet": True, "keep_root": True, "names": "smpl", "branches": "fixed",
                  "scale": 1.0, "up": "z", "gender": "neutral"}


def parse_formats(text) -> tuple[str, ...]:
    """`"bvh,smpl"` (or a sequence) -> `("bvh", "smpl")`; ValueError naming an unknown one."""
    items = text.split(",") if isinstance(text, str) else list(text)
    out = []
    for item in (i.strip().lower() for i in items):
        if item not in FORMATS:
            raise ValueError(f"export format {item!r}: expected some of {', '.join(FORMATS)}")
        if item not in out:
            out.append(item)
    if not out:
        raise ValueError(f"export formats: expected some of {', '.join(FORMATS)}")
    return tuple(out)


def export_files(stem, formats, *, features: bool = True) -> list[Path]:
    """The files that `export_motion` writes for `stem` (of the mesh frames, the first)."""
    stem = str(stem)
    names = {"npy": ([f"{stem}.npy"] if features else []) + [f"{stem}_joints.npy"],
             "bvh": [f"{stem}.bvh"], "smpl": [f"{stem}_smpl.npz"],
             "mesh": [f"{stem}_mesh/frame_0000.obj", f"{stem}.glb"], "gif": [f"{stem}.gif"],
             "mp4": [f"{stem}.mp4"], "json": [f"{stem}.json"]}
    return [Path(n) for f in formats for n in names[f]]


def check_export_options(**options) -> dict:
    """`EXPORT_OPTIONS` updated by `options`, each checked (ValueError naming a bad one)."""
    from tcat2m_jax.export.bone_names import bone_map
    from tcat2m_jax.export.smpl_npz import UP_AXES

    unknown = sorted(set(options) - set(EXPORT_OPTIONS))
    if unknown:
        raise ValueError(f"export option {unknown[0]!r}: expected some of "
                         f"{', '.join(EXPORT_OPTIONS)}")
    out = EXPORT_OPTIONS | options
    rigs = ("smpl",) + tuple(sorted(k for k in bone_map() if k != "smpl"))
    checks = {"names": (out["names"] in rigs, f"one of {rigs}"),
              "branches": (out["branches"] in ("fixed", "fit"), "'fixed' or 'fit'"),
              "scale": (isinstance(out["scale"], (int, float)) and np.isfinite(out["scale"])
                        and out["scale"] > 0, "a number > 0"),
              "up": (out["up"] in UP_AXES, f"one of {UP_AXES}"),
              "gender": (out["gender"] in ("neutral", "male", "female"),
                         "'neutral', 'male' or 'female'")}
    for key, (ok, want) in checks.items():
        if not ok:
            raise ValueError(f"export option {key}: expected {want}, got {out[key]!r}")
    return out


def _smpl_fit(joints: np.ndarray, body_model):
    from tcat2m_jax.motion.body_model import fit_betas, rest_joints
    from tcat2m_jax.motion.rest_pose import fit_bone_lengths
    from tcat2m_jax.motion.skeleton import HUMANML3D
    from tcat2m_jax.motion.smpl_ik import smpl_from_joints

    if body_model is None:
        return smpl_from_joints(joints), np.zeros(10)
    betas = fit_betas(body_model, fit_bone_lengths(joints, HUMANML3D))
    return smpl_from_joints(joints, np.asarray(rest_joints(body_model, betas))), betas


def export_motion(stem, *, joints, formats, skeleton="humanml3d", fps: float = 20.0,
                  features=None, text: str | None = None, body_model=None, **options) -> dict:
    """Write the `formats` of one motion under `stem`, all or nothing; returns its index entry.

    `options`: see the module (`EXPORT_OPTIONS`)."""
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    formats = parse_formats(formats)
    options = check_export_options(**options)
    joints = np.asarray(joints, dtype=np.float32)
    if ("smpl" in formats or "mesh" in formats) and skel.name != "humanml3d":
        raise ValueError(f"export smpl/mesh: needs HumanML3D (SMPL) joints, not {skel.name!r}")
    if "mesh" in formats and body_model is None:
        raise ValueError("export format 'mesh': needs an SMPL / SMPL-H / SMPL-X body model "
                         "(.npz; --body-model)")
    stem = Path(stem)
    stage = stem.parent / f".{stem.name}.partial"
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    try:
        entry = _write_all(stage / stem.name, joints, formats, skel, fps, features, text,
                           body_model, options)
        for item in sorted(stage.iterdir()):
            target = stem.parent / item.name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            os.replace(item, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    staged = str(stage / stem.name)
    return {k: str(stem) + v[len(staged):] if isinstance(v, str) and v.startswith(staged) else v
            for k, v in entry.items()}


def _write_all(stem: Path, joints, formats, skel, fps, features, text, body_model,
               options) -> dict:
    entry: dict = {"text": text, "frames": int(len(joints))}
    animated = joints.astype(np.float64)
    if features is not None and options["clean_feet"] and {"bvh", "smpl", "mesh"} & set(formats):
        from tcat2m_jax.motion.foot_cleanup import clean_feet as pin_feet
        from tcat2m_jax.motion.foot_cleanup import contacts_from_features

        animated = pin_feet(animated, contacts_from_features(features, skel), skel,
                            keep_root=options["keep_root"])
        entry["feet_cleaned"], entry["root_follows_feet"] = True, not options["keep_root"]
    if {"bvh", "smpl", "mesh"} & set(formats):
        # Feet on the floor: the lowest foot joint over the (cleaned) motion at height 0.
        feet = list(skel.fid_l) + list(skel.fid_r)
        floor = float(animated[:, feet, 1].min())
        animated[..., 1] -= floor
        entry["floor_shift_m"] = -floor
    if "npy" in formats:
        if features is not None:
            fs.save_npy(f"{stem}.npy", np.asarray(features, np.float32))
            entry["features"] = f"{stem}.npy"
        fs.save_npy(f"{stem}_joints.npy", joints)
        entry["joints"] = f"{stem}_joints.npy"
    if "bvh" in formats:
        from tcat2m_jax.export.bvh import write_bvh

        entry["bvh"] = str(write_bvh(animated, f"{stem}.bvh", skeleton=skel, fps=fps,
                                     names=options["names"], branches=options["branches"],
                                     scale=options["scale"]))
    for kind in ("gif", "mp4"):
        if kind in formats:
            from tcat2m_jax.export.render import render_animation

            entry["animation" if kind == "gif" else "video"] = str(render_animation(
                joints, f"{stem}.{kind}", fps=fps, skeleton=skel, title=text))
    if "json" in formats:
        from tcat2m_jax.export.joints import write_json

        entry["json"] = str(write_json(joints, f"{stem}.json", skeleton=skel, fps=fps,
                                       text=text))
    if "smpl" in formats or "mesh" in formats:
        fit, betas = _smpl_fit(animated, body_model)
        if "smpl" in formats:
            from tcat2m_jax.export.smpl_npz import write_smpl_npz

            entry["smpl"] = str(write_smpl_npz(f"{stem}_smpl.npz", fit.poses, fit.trans,
                                               betas=betas, fps=fps, gender=options["gender"],
                                               up=options["up"], root_joint=fit.rest[0]))
        if body_model is not None:
            entry.update(_write_meshes(stem, fit, betas, body_model, animated, fps,
                                       "mesh" in formats, options["names"]))
    return entry


def _write_meshes(stem: Path, fit, betas, model, joints, fps, meshes: bool, names) -> dict:
    from scipy.spatial.transform import Rotation

    from tcat2m_jax.export.bone_names import body_joint_names
    from tcat2m_jax.export.mesh import write_glb, write_obj
    from tcat2m_jax.motion.body_model import body_forward, rest_joints

    poses = np.zeros((len(fit.poses), model.num_joints, 3))
    poses[:, :22] = fit.poses[:, :22]
    verts, body = body_forward(model, betas, poses, fit.trans)
    err = float(np.linalg.norm(np.asarray(body)[:, :22] - joints, axis=-1).mean())
    out = {"body_joint_error_m": err}
    if not meshes:
        return out
    folder = fs.make_dir(f"{stem}_mesh")
    for t, v in enumerate(np.asarray(verts)):
        write_obj(folder / f"frame_{t:04d}.obj", v, model.faces)
    rest = np.asarray(rest_joints(model, betas))
    shaped = np.asarray(body_forward(model, betas, np.zeros((1, model.num_joints, 3)),
                                     -np.zeros((1, 3)))[0][0])
    quats = Rotation.from_rotvec(poses.reshape(-1, 3)).as_quat().reshape(len(poses), -1, 4)
    glb = write_glb(f"{stem}.glb", rest_verts=shaped, faces=model.faces,
                    weights=np.asarray(model.weights), parents=model.parents, rest_joints=rest,
                    rotations=quats, root=fit.trans + rest[0], fps=fps,
                    names=body_joint_names(model.num_joints, names))
    out.update(mesh=str(folder), glb=str(glb))
    return out
