"""`tcat2m` command line: the only package that parses arguments.

One module per command group, each holding its commands' parsers beside their functions:
`data.py` (data synth / categories / from-bvh), `train.py` (train-* and plot), `generate.py`
(generate, edit), `export.py` (export, render), `evaluate.py` (eval), `serve.py`,
`official.py` (import-official), `demo.py` (the demo job); the options several of them take are
written once in `options.py`. Each subcommand validates its arguments first (`checks.py`:
files, folders, outputs, lengths against the run's config), then calls one library function;
heavy imports are deferred so that `tcat2m --help` is instant. `main` is the one error
boundary: a known failure (see `INPUT_ERRORS`, `RUN_ERRORS`) becomes one line
`tcat2m: error: ...`; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

from tcat2m_jax.cli import data, demo, evaluate, export, generate, official, serve, train
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.train.workdir_lock import WorkdirLockedError

# Known failures, printed as one line. Bad arguments or input files (a damaged checkpoint is a
# ValueError, `train.checkpoint.CheckpointError`; a refused pickle an UnpicklingError): exit 2.
INPUT_ERRORS = (CLIError, ValueError, FileNotFoundError, FileExistsError,
                pickle.UnpicklingError)
# What the machine refused (an output that cannot be written, a workdir another training
# holds): exit 1.
RUN_ERRORS = (OSError, WorkdirLockedError)


# Each command's `add_*(sub)`, in the order `tcat2m --help` lists them.
COMMANDS = (data.add_data, export.add_export, train.add_train, train.add_train_evaluator,
            generate.add_generate, generate.add_edit, demo.add_demo,
            official.add_import_official, evaluate.add_eval, train.add_plot, export.add_render,
            serve.add_serve)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tcat2m", description="TCA-T2M text-to-motion in JAX: data, training, generation."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    for name, example in EXAMPLES.items():
        command = sub.choices[name]
        command.formatter_class = argparse.RawDescriptionHelpFormatter
        command.epilog = f"example:\n  {example}"
    return parser


# The last line of each command's --help.
EXAMPLES = {
    "generate": 'tcat2m generate "a person walks forward then turns left" --run runs/demo/run '
                "--out out/ --length 120",
    "edit": 'tcat2m edit out/sample00_features.npy "a person jumps" --start 40 --end 80 '
            "--run runs/demo/run --out edit/",
    "render": "tcat2m render out/sample00_joints.npy --out anim.gif --fps 20",
    "demo": "tcat2m demo --out runs/demo --steps 50",
    "plot": "tcat2m plot runs/demo/run --out plots/",
    "eval": "tcat2m eval --run runs/x --data data/synth --evaluator-run runs/x --out metrics.json",
    "train-vq": "tcat2m train-vq --config tiny --data data/synth --workdir runs/x",
    "train-mask": "tcat2m train-mask --config tiny --data data/synth --workdir runs/x",
    "train-res": "tcat2m train-res --config tiny --data data/synth --workdir runs/x",
    "train-length": "tcat2m train-length --config tiny --data data/synth --workdir runs/x",
    "data": "tcat2m data synth --out data/synth --clips-per-category 24",
    "serve": "tcat2m serve --run runs/demo/run --port 8000",
    "export": "tcat2m export out/sample00_a_person_walks.npy --to bvh,smpl --out export/",
    "import-official": "tcat2m import-official checkpoints/ --dataset humanml3d "
                       "--clip ~/.cache/clip/ViT-B-32.pt --out runs/official-t2m",
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    from tcat2m_jax.runtime.compile_cache import enable_compilation_cache
    from tcat2m_jax.runtime.malloc import tune_malloc_if_requested

    try:  # training: steps run thousands of times, so keep their buffers mapped (runtime/malloc.py)
        tune_malloc_if_requested(default=getattr(args, "tuned_malloc", False))
    except ValueError as e:
        print(f"tcat2m: error: {e}", file=sys.stderr)
        return 2

    enable_compilation_cache()  # $TCAT2M_COMPILATION_CACHE, default ~/.cache/tcat2m_jax/xla
    try:
        return args.func(args)
    except INPUT_ERRORS as e:
        print(f"tcat2m: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except RUN_ERRORS as e:
        print(f"tcat2m: error: {_one_line(e, where=_output_of(args))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tcat2m: interrupted", file=sys.stderr)
        return 130


def _output_of(args: argparse.Namespace) -> Path | None:
    """The folder or file the command writes (--out, --workdir), for a full disk's message."""
    for name in ("out", "workdir"):
        if isinstance(getattr(args, name, None), Path):
            return getattr(args, name)
    return None


def _one_line(error: BaseException, *, where: Path | None = None) -> str:
    """The error's message on one line (an OSError from the system names its file). A full
    disk that the writer did not name (`fs.DiskFullError` does) is said as such, with the free
    space of the file's folder, or of `where` (the command's output)."""
    from tcat2m_jax import fs

    if fs.disk_full(error) and "the disk is full" not in str(error):
        target = error.filename if isinstance(error, OSError) and error.filename else where
        said = getattr(error, "strerror", None) or " ".join(str(error).split())[:200]
        free = f"{fs.free_space(target)}; " if target is not None else ""
        text = (f"{target}: " if target is not None else "") + f"the disk is full ({free}{said})"
    elif isinstance(error, OSError) and error.strerror and error.filename is not None:
        text = f"{error.filename}: {error.strerror}"
    else:
        text = str(error) or type(error).__name__
    return " ".join(text.split())
