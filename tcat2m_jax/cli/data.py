"""`tcat2m data synth | categories | from-bvh`: datasets to train on."""

from __future__ import annotations

import argparse
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import positive_int, print_json


def cmd_data_synth(args: argparse.Namespace) -> int:
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    summary = write_synthetic_dataset(
        args.out, clips_per_category=args.clips_per_category, seed=args.seed,
        dataset=args.dataset, overwrite=args.overwrite,
    )
    print_json(summary)
    return 0


def cmd_data_categories(args: argparse.Namespace) -> int:
    from tcat2m_jax.data.categories import build_category_file

    if not (args.data / "texts").is_dir():
        raise CLIError(f"--data {args.data}: no texts/ folder (a HumanML3D / KIT-ML dataset)")
    checks.output_file(args.out, "--out", suffixes=(".json",), overwrite=args.overwrite)

    summary = build_category_file(args.data, args.out, num_categories=args.num_categories)
    print_json(summary)
    return 0


def cmd_data_from_bvh(args: argparse.Namespace) -> int:
    from tcat2m_jax.data.bvh_dataset import bvh_folder_to_dataset

    if not args.src.is_dir():
        raise CLIError(f"SRC {args.src}: folder not found")
    print_json(bvh_folder_to_dataset(args.src, args.out, fps=args.fps, scale=args.scale,
                                     overwrite=args.overwrite))
    return 0


def add_data(sub) -> None:
    """`tcat2m data synth | categories | from-bvh`."""
    data = sub.add_parser("data", help="datasets: synthetic data, action categories")
    data_sub = data.add_subparsers(dest="data_command", required=True,
                                   help="synth: a synthetic dataset; categories: action "
                                        "categories from captions")
    p = data_sub.add_parser("synth", help="write a synthetic HumanML3D-layout dataset")
    p.add_argument("--out", type=Path, required=True, help="output dataset directory")
    p.add_argument("--clips-per-category", type=positive_int("--clips-per-category"),
                   default=24, help="clips per action (12 actions)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the generated clips")
    p.add_argument("--dataset", choices=("humanml3d", "kit"), default="humanml3d",
                   help="HumanML3D (22 joints, 263 dims) or KIT-ML (21 joints, 251 dims) layout")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier synthetic dataset in --out")
    p.set_defaults(func=cmd_data_synth)
    p = data_sub.add_parser("categories", help="derive action categories from captions")
    p.add_argument("--data", type=Path, required=True, help="dataset directory (texts/)")
    p.add_argument("--out", type=Path, required=True, help="JSON mapping file to write")
    p.add_argument("--num-categories", type=positive_int("--num-categories"), default=110,
                   help="most frequent actions kept, the rest is 'other' (110, as the paper)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=cmd_data_categories)
    p = data_sub.add_parser("from-bvh", help="a folder of BVH motion capture -> a HumanML3D-"
                                             "layout dataset (features, joints, Mean/Std)")
    p.add_argument("src", type=Path, help="folder of .bvh files (and ID.txt captions)")
    p.add_argument("--out", type=Path, required=True, help="output dataset directory")
    p.add_argument("--fps", type=checks.fps, default=20.0, help="resample to (20)")
    p.add_argument("--scale", type=checks.finite_float, default=None,
                   help="metres per file unit (default: from the figure's height)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the dataset in a non-empty --out (its old clips are removed)")
    p.set_defaults(func=cmd_data_from_bvh)
