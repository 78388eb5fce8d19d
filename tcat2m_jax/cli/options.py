"""What several commands share: argument types, option groups, the JSON result and progress.

Written once here and added by the commands that take them: `--set` (`add_set_flag`,
`apply_sets`), the generation settings (`add_generation_flags`, `generation_sets`), the export
options of generate, edit and export (`add_export_flags`, `export_options`), and the output
flags of generate and edit (`add_run_flag`, `add_seed_flag`, `add_bundle_flags`), and
`--config` (`add_config_flag`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError


def positive_int(name: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name}: expected >= 1, got {value}")
        return value

    return parse


def bounded_int(name: str, lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer in [{lo}, {hi}], got "
                                             f"{value}")
        return value

    return parse


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


class Progress:
    """What a command is doing, on stderr (stdout carries the JSON result): each step's name
    when it starts and its seconds when the next one starts."""

    def __init__(self):
        self.start = self.last = time.perf_counter()
        self.step: str | None = None

    def __call__(self, step: str | None) -> None:
        now = time.perf_counter()
        if self.step is not None:
            print(f"[tcat2m] {self.step}: {now - self.last:.1f} s", file=sys.stderr, flush=True)
        if step is not None:
            print(f"[tcat2m] {step} ...", file=sys.stderr, flush=True)
        else:
            print(f"[tcat2m] done in {now - self.start:.1f} s", file=sys.stderr, flush=True)
        self.step, self.last = step, now


def apply_sets(args: argparse.Namespace, config, *, sections=None):
    """`config` with the command's `--set section.field=value` overrides (after --steps)."""
    if not getattr(args, "set", None):
        return config
    from tcat2m_jax.config.overrides import apply_overrides

    return apply_overrides(config, args.set, sections=sections)


def add_config_flag(p: argparse.ArgumentParser,
                    help_text: str = "preset name (tiny, humanml3d, kit) or path to a config "
                                     ".py") -> None:
    """`--config`: a preset name or a config .py (`config.load_config`), tiny by default."""
    p.add_argument("--config", default="tiny", help=help_text)


def _set_item(text: str):
    from tcat2m_jax.config.overrides import parse_set

    try:
        return parse_set(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_set_flag(p: argparse.ArgumentParser, sections: str = "") -> None:
    which = f" (sections: {sections})" if sections else ""
    p.add_argument("--set", action="append", type=_set_item, default=[],
                   metavar="SECTION.FIELD=VALUE",
                   help=f"override a config field{which}, typed as the field, e.g. "
                        "vq.width=256 (repeatable; applied after --steps)")


def load_pipeline(run: Path):
    from tcat2m_jax.pipeline import load

    if not run.is_dir():
        raise CLIError(f"--run {run}: run directory not found")
    return load(run)


def add_generation_flags(p: argparse.ArgumentParser) -> None:
    """The sampling settings (`Pipeline.settings`); unset, the run's config decides (the
    paper's values unless the run says otherwise)."""
    g = p.add_argument_group("generation settings (default: the run's config, the paper's)")
    g.add_argument("--time-steps", type=positive_int("--time-steps"), default=None,
                   help="MaskGIT iterations of the base layer (10)")
    g.add_argument("--cond-scale", type=checks.finite_float, default=None,
                   help="classifier-free guidance of the masked transformer (4; KIT 2)")
    g.add_argument("--res-cond-scale", type=checks.finite_float, default=None,
                   help="classifier-free guidance of the residual transformer (5)")
    g.add_argument("--temperature", type=checks.finite_float, default=None,
                   help="sampling temperature; 0 takes the most likely code (1)")
    g.add_argument("--topk-ratio", type=checks.finite_float, default=None,
                   help="fraction of the smallest logits filtered out before sampling (0.9)")
    g.add_argument("--choice-temperature", type=checks.finite_float, default=None,
                   help="annealed Gumbel noise on the confidences that choose the tokens each "
                        "step keeps; 0 keeps the most confident (0; MaskGIT 4.5)")


def generation_sets(args: argparse.Namespace, config, *, sections=("generation",)) -> dict:
    """The generation settings the command line changes, checked against the run's config:
    `--set generation.FIELD=VALUE`, then the dedicated flags such as --cond-scale, which win
    over them (`checks.generation_settings`). `sections`: those the command's `--set` may name
    (`eval` also takes `eval.FIELD=VALUE`)."""
    import dataclasses

    g = apply_sets(args, config, sections=sections).generation
    sets = {f.name: getattr(g, f.name) for f in dataclasses.fields(g)
            if getattr(g, f.name) != getattr(config.generation, f.name)}
    return sets | checks.generation_settings(args, config)


FORMATS = ("npy", "bvh", "smpl", "mesh", "gif", "mp4", "json")  # export.FORMATS


def export_formats(text: str) -> tuple[str, ...]:
    from tcat2m_jax.export import parse_formats

    try:
        return parse_formats(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_export_flags(p: argparse.ArgumentParser, *, formats: bool = True) -> None:
    """The export options of generate, edit and export (`export.EXPORT_OPTIONS`);
    `--export` (the formats) on generate and edit."""
    g = p.add_argument_group("export options" + " (default formats: npy, gif and bvh)" * formats)
    if formats:
        g.add_argument("--export", type=export_formats, default=None,
                       help="comma-separated formats: " + ",".join(FORMATS))
    g.add_argument("--body-model", type=Path, default=None,
                   help="SMPL / SMPL-H / SMPL-X model .npz (needed for mesh)")
    g.add_argument("--names", default="smpl",
                   help="bone names of the BVH and glTF skeleton: smpl (default), mixamo, rigify")
    g.add_argument("--branches", choices=("fixed", "fit"), default="fixed",
                   help="BVH rest: fixed (the symmetric T-pose of every file, default) or fit "
                        "(the motion's own hips and collars: exact joints)")
    g.add_argument("--scale", type=checks.finite_float, default=1.0,
                   help="BVH units per metre (1; 100 for centimetres)")
    g.add_argument("--up", choices=("z", "y"), default="z",
                   help="up axis of the SMPL .npz: z (AMASS, default) or y (HumanML3D)")
    g.add_argument("--gender", choices=("neutral", "male", "female"), default="neutral",
                   help="the SMPL .npz's gender (neutral)")
    g.add_argument("--no-clean-feet", action="store_true",
                   help="keep the feet as generated (the clean-up reads the contact channels "
                        "of features)")
    g.add_argument("--root-follows-feet", action="store_true",
                   help="let the foot clean-up move the root with the planted feet (removes "
                        "the travel they glide); by default the root keeps its path")


def export_options(args: argparse.Namespace) -> dict:
    """The export options of the flags of `add_export_flags`, checked (CLIError)."""
    from tcat2m_jax.export import check_export_options

    if args.root_follows_feet and args.no_clean_feet:
        raise CLIError("--root-follows-feet: applies to the foot clean-up, which "
                       "--no-clean-feet turns off")
    try:
        return check_export_options(names=args.names, branches=args.branches, scale=args.scale,
                                    up=args.up, gender=args.gender,
                                    clean_feet=not args.no_clean_feet,
                                    keep_root=not args.root_follows_feet)
    except ValueError as e:
        flag = "--" + str(e).split()[2].rstrip(":").replace("_", "-")
        raise CLIError(f"{flag}: {str(e).split(': ', 1)[1]}") from None


def load_body_model(path: Path | None):
    if path is None:
        return None
    from tcat2m_jax.motion.body_model import load_body_model

    try:
        return load_body_model(path)
    except (OSError, ValueError) as e:
        raise CLIError(f"--body-model {path}: {str(e).removeprefix(f'body model {path}: ')}") \
            from None


def add_run_flag(p: argparse.ArgumentParser) -> None:
    """`--run RUN`: the trained run a command reads (generate, edit, eval, serve)."""
    p.add_argument("--run", type=Path, required=True, help="trained run directory")


def add_seed_flag(p: argparse.ArgumentParser, help_text: str) -> None:
    """`--seed`: the generated motions' seed (`checks.seed`), 0 by default."""
    p.add_argument("--seed", type=checks.seed, default=0, help=help_text)


def add_bundle_flags(p: argparse.ArgumentParser, *, earlier: str, animations: str) -> None:
    """The output of generate and edit: --out, --overwrite, --no-render, `--set generation.*`,
    the generation settings and the export options. `earlier`: what wrote the files
    --overwrite replaces ("run", "edit"); `animations`: what --no-render skips."""
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--overwrite", action="store_true",
                   help=f"replace files of an earlier {earlier} in --out (index.json is merged)")
    p.add_argument("--no-render", action="store_true", help=f"skip the GIF {animations}")
    add_set_flag(p, "generation")
    add_generation_flags(p)
    add_export_flags(p)
