"""`tcat2m generate` (text -> motion) and `tcat2m edit` (a frame range regenerated): a bundle
of motions in --out (`export/folder.py`), with the shared generation and export options."""

from __future__ import annotations

import argparse
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import (
    Progress,
    add_bundle_flags,
    add_run_flag,
    add_seed_flag,
    bounded_int,
    export_options,
    generation_sets,
    load_body_model,
    load_pipeline,
    print_json,
)
from tcat2m_jax.config import MAX_MOTIONS_PER_CALL, MAX_SAMPLES_PER_PROMPT, check_num_samples


def _prompts(args: argparse.Namespace) -> list[str]:
    prompts = list(args.prompt or [])
    from tcat2m_jax import fs
    from tcat2m_jax.config import check_prompt

    where = [f"prompt {i}" for i in range(len(prompts))]
    if args.prompts is not None:
        if not fs.taken(args.prompts):
            raise CLIError(f"--prompts {args.prompts}: file not found")
        text = fs.read_small_text(args.prompts, what="--prompts", limit=PROMPTS_FILE_LIMIT)
        for number, line in enumerate(text.splitlines(), start=1):
            if line.strip() and not line.strip().startswith("#"):
                prompts.append(line.strip())
                where.append(f"--prompts {args.prompts}:{number}")
    if not prompts:
        raise CLIError("expected a prompt (positional) or --prompts FILE with one per line")
    for name, p in zip(where, prompts, strict=True):
        try:
            check_prompt(p, name=name)
        except ValueError as e:
            raise CLIError(str(e)) from None
    return prompts


PROMPTS_FILE_LIMIT = 1024 * 1024  # bytes of a --prompts file


def cmd_generate(args: argparse.Namespace) -> int:
    prompts = _prompts(args)
    if not args.long:
        check_num_samples(args.num_samples, len(prompts), name="--num-samples")
    config = checks.run_config(args.run)
    lengths = checks.lengths(args.length, len(prompts), config.data, long=args.long)
    texts = [" / ".join(prompts)] if args.long else \
        [p for p in prompts for _ in range(args.num_samples)]
    settings = generation_sets(args, config)
    checks.bundle(args.out, texts, prefix="sample", render=not args.no_render,
                  overwrite=args.overwrite, formats=args.export)
    options = export_options(args)
    body = load_body_model(args.body_model)
    progress = Progress()
    progress(f"loading {args.run}")
    pipe = load_pipeline(args.run)
    progress(f"generating {len(texts)} motion(s) (a new length compiles first; the compiled "
             "programs are cached for later runs)")
    if args.long:
        motions = pipe.generate_long(prompts, lengths, seed=args.seed, **settings)
    else:
        motions = pipe.generate(prompts, lengths, seed=args.seed, num_samples=args.num_samples,
                                **settings)
    progress(f"writing {args.out}" + ("" if args.no_render else " (with GIF animations)"))
    files = motions.save(args.out, render=not args.no_render, overwrite=args.overwrite,
                         formats=args.export, body_model=body, **options)
    progress(None)
    print_json(files)
    return 0


def cmd_edit(args: argparse.Namespace) -> int:
    features = checks.float_array(args.motion, "MOTION")
    config = checks.run_config(args.run)
    data = config.data
    if features.ndim != 2 or features.shape[1] != data.feature_dim:
        raise CLIError(f"MOTION {args.motion}: expected [T, {data.feature_dim}] motion features "
                       f"of this run, got shape {features.shape}")
    if not 0 <= args.start < args.end <= len(features):
        raise CLIError(f"--start/--end: expected 0 <= start < end <= {len(features)} (the "
                       f"frames of MOTION), got {args.start}, {args.end}")
    from tcat2m_jax.config import check_prompt

    try:
        check_prompt(args.prompt, name="PROMPT")
    except ValueError as e:
        raise CLIError(str(e)) from None
    settings = generation_sets(args, config)
    checks.bundle(args.out, [args.prompt], prefix="edit", render=not args.no_render,
                  overwrite=args.overwrite, formats=args.export)
    options = export_options(args)
    body = load_body_model(args.body_model)
    progress = Progress()
    progress(f"loading {args.run}")
    pipe = load_pipeline(args.run)
    progress(f"regenerating frames {args.start}-{args.end} of {len(features)}")
    motions = pipe.edit(features, args.prompt, start=args.start, end=args.end, seed=args.seed,
                        **settings)
    progress(f"writing {args.out}")
    files = motions.save(args.out, render=not args.no_render, prefix="edit",
                         overwrite=args.overwrite, formats=args.export, body_model=body,
                         **options)
    progress(None)
    print_json(files)
    return 0


def add_generate(sub) -> None:
    """`tcat2m generate`."""
    p = sub.add_parser("generate", help="text -> motion (features, joints, animation, BVH)")
    p.add_argument("prompt", nargs="*", help="one or more prompts")
    p.add_argument("--prompts", type=Path, default=None, help="file with one prompt per line")
    add_run_flag(p)
    p.add_argument("--length", type=checks.frames, nargs="+", default=None,
                   help="frames (20 fps), one for all prompts or one each; default: estimated")
    add_seed_flag(p, "random seed (same seed and settings, same motion)")
    p.add_argument("--num-samples", type=bounded_int("--num-samples", 1, MAX_SAMPLES_PER_PROMPT),
                   default=1, help=f"motions per prompt (at most {MAX_MOTIONS_PER_CALL} "
                                   "motions per call)")
    p.add_argument("--long", action="store_true",
                   help="join the prompts into one long motion with generated transitions")
    add_bundle_flags(p, earlier="run", animations="animations")
    p.set_defaults(func=cmd_generate)


def add_edit(sub) -> None:
    """`tcat2m edit`."""
    p = sub.add_parser("edit", help="regenerate a frame range of a motion from a prompt")
    p.add_argument("motion", type=Path, help="[T, F] features .npy (HumanML3D layout)")
    p.add_argument("prompt", help="what happens in the edited range")
    p.add_argument("--start", type=int, required=True, help="first edited frame")
    p.add_argument("--end", type=int, required=True, help="frame after the last edited one")
    add_run_flag(p)
    add_seed_flag(p, "random seed (same seed, same motion)")
    add_bundle_flags(p, earlier="edit", animations="animation")
    p.set_defaults(func=cmd_edit)
