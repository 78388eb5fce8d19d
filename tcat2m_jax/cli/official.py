"""`tcat2m import-official`: the official TCA-T2M / MoMask checkpoints as a run directory."""

from __future__ import annotations

import argparse
from pathlib import Path


def cmd_import_official(args: argparse.Namespace) -> int:
    """An official TCA-T2M / MoMask checkpoints folder -> a run directory (`official/release`)."""
    from tcat2m_jax.official.release import import_official, report_lines

    kcb = None if args.kcb is None else args.kcb == "on"
    report = import_official(args.src, args.out, clip=args.clip, dataset=args.dataset,
                             vq_name=args.vq_name, mask_name=args.mask_name,
                             res_name=args.res_name, length=not args.no_length, kcb=kcb,
                             overwrite=args.overwrite)
    print("\n".join(report_lines(report)))
    return 0


def add_import_official(sub) -> None:
    """`tcat2m import-official`."""
    p = sub.add_parser("import-official", help="turn the official pretrained TCA-T2M / MoMask "
                                               "checkpoints folder into a run directory")
    p.add_argument("src", type=Path, help="the official checkpoints/ folder (or its t2m/, kit/)")
    p.add_argument("--out", type=Path, required=True, help="run directory to write")
    p.add_argument("--clip", type=Path, default=None,
                   help="OpenAI's CLIP ViT-B-32.pt (default: found in SRC or ~/.cache/clip/)")
    p.add_argument("--dataset", choices=("humanml3d", "kit"), default=None,
                   help="which dataset's models, when SRC holds both t2m/ and kit/")
    p.add_argument("--vq-name", default=None, help="tokenizer folder (default: the one the "
                                                   "mask transformer's opt.txt names)")
    p.add_argument("--mask-name", default=None, help="masked transformer folder")
    p.add_argument("--res-name", default=None, help="residual transformer folder")
    p.add_argument("--no-length", action="store_true", help="skip the length estimator")
    p.add_argument("--kcb", choices=("on", "off"), default=None,
                   help="override the tokenizer's KCB switch (default: opt.txt frb_flag)")
    p.add_argument("--overwrite", action="store_true", help="replace a run in --out")
    p.set_defaults(func=cmd_import_official)
