"""`tcat2m export` (a saved motion as BVH, SMPL, meshes, ...) and `tcat2m render` (a GIF/MP4
animation or a PNG strip of frames)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import (
    FORMATS,
    Progress,
    add_export_flags,
    bounded_int,
    export_formats,
    export_options,
    load_body_model,
    positive_int,
    print_json,
)


def cmd_export(args: argparse.Namespace) -> int:
    import numpy as np

    from tcat2m_jax.export import export_files, export_motion
    from tcat2m_jax.export.folder import check_output_dir, check_outputs, merge_index, read_index
    from tcat2m_jax.motion import get_skeleton, recover_from_ric

    skeleton = get_skeleton(args.skeleton)
    data = checks.float_array(args.motion, "MOTION")
    features = None
    if data.ndim == 2 and data.shape[1] == skeleton.feature_dim:
        features = data.astype(np.float32)
        data = np.asarray(recover_from_ric(features, skeleton.joints_num))
    elif data.shape[1:] != (skeleton.joints_num, 3):
        raise CLIError(f"MOTION {args.motion}: expected [T, {skeleton.feature_dim}] features or "
                       f"[T, {skeleton.joints_num}, 3] joints, got shape {data.shape}")
    if "mesh" in args.to and args.body_model is None:
        raise CLIError("--to mesh: needs --body-model MODEL.npz (SMPL / SMPL-H / SMPL-X)")
    options = export_options(args)
    body = load_body_model(args.body_model)
    out = check_output_dir(args.out, name="--out")
    stem = out / args.motion.stem
    check_outputs(export_files(stem, args.to, features=features is not None), name="--out",
                  overwrite=args.overwrite, root=out)
    read_index(out)  # a damaged index is refused before anything is written
    try:
        entry = export_motion(stem, joints=data, features=features, formats=args.to,
                              skeleton=skeleton,
                              fps=skeleton.fps if args.fps is None else args.fps,
                              body_model=body, **options)
    except ValueError as e:
        if str(e).startswith("body model"):
            raise CLIError(f"--body-model {args.body_model}: {e}") from None
        raise
    merge_index(out, [entry])
    print_json(entry)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    data = checks.float_array(args.joints, "JOINTS")
    checks.output_file(args.out, "--out", suffixes=(".gif", ".mp4", ".png"),
                       overwrite=args.overwrite)
    if args.out.suffix.lower() == ".mp4":
        checks.video_support("--out")
    joints_num = {"humanml3d": 22, "t2m": 22, "kit": 21}.get(args.skeleton.lower())
    if data.ndim == 2 and joints_num is not None and data.shape[-1] == 12 * joints_num - 1:
        from tcat2m_jax.motion import recover_from_ric  # features [T, F] -> joints

        data = np.asarray(recover_from_ric(data.astype(np.float32), joints_num))
    from tcat2m_jax.export.render import render_animation, render_strip

    progress = Progress()
    progress(f"rendering {len(data)} frames to {args.out}")
    size = (args.size, args.size)
    if args.out.suffix.lower() == ".png":
        path = render_strip(data, args.out, count=args.frames, skeleton=args.skeleton,
                            title=args.title, size=size)
    else:
        path = render_animation(data, args.out, fps=args.fps, skeleton=args.skeleton,
                                title=args.title, size=size)
    progress(None)
    print_json({"out": str(path), "frames": int(len(data))})
    return 0


def add_export(sub) -> None:
    """`tcat2m export`."""
    p = sub.add_parser("export", help="write a saved motion (features or joints .npy) as BVH, "
                                      "SMPL parameters, meshes, GIF/MP4")
    p.add_argument("motion", type=Path, help="[T, F] features or [T, J, 3] joints .npy")
    p.add_argument("--to", type=export_formats, required=True,
                   help="comma-separated: " + ",".join(FORMATS))
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--skeleton", default="humanml3d", help="humanml3d (default) or kit")
    p.add_argument("--fps", type=checks.fps, default=None,
                   help="frames per second (default: the skeleton's)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing files (index.json is merged)")
    add_export_flags(p, formats=False)
    p.set_defaults(func=cmd_export)


def add_render(sub) -> None:
    """`tcat2m render`."""
    p = sub.add_parser("render", help="animate joints [T, J, 3] (or features [T, F]) as GIF/MP4, "
                                      "or a PNG strip of frames")
    p.add_argument("joints", type=Path, help=".npy of joints [T, J, 3] or features [T, 12J-1]")
    p.add_argument("--out", type=Path, required=True,
                   help="anim.gif, anim.mp4 (the video extra) or frames.png")
    p.add_argument("--fps", type=checks.fps, default=20.0, help="frames per second (KIT 12.5)")
    p.add_argument("--skeleton", default="humanml3d", help="humanml3d or kit")
    p.add_argument("--title", default=None, help="caption drawn on every frame")
    p.add_argument("--size", type=bounded_int("--size", 16, 4096), default=480,
                   help="pixels (square, 16-4096)")
    p.add_argument("--frames", type=positive_int("--frames"), default=5,
                   help="with a .png --out: how many evenly spaced frames, side by side")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=cmd_render)
