"""`tcat2m` command line: the only module that parses arguments.

Each subcommand validates its arguments first (`cli/checks.py`: files, folders, outputs,
lengths against the run's config), then calls one library function; heavy imports are deferred
so that `tcat2m --help` is instant. `main` is the one error boundary: a known failure (see
`INPUT_ERRORS`, `RUN_ERRORS`) becomes one line `tcat2m: error: ...`; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.config import MAX_MOTIONS_PER_CALL, MAX_SAMPLES_PER_PROMPT, check_num_samples
from tcat2m_jax.train.workdir_lock import WorkdirLockedError

# Known failures, printed as one line. Bad arguments or input files (a damaged checkpoint is a
# ValueError, `train.checkpoint.CheckpointError`; a refused pickle an UnpicklingError): exit 2.
INPUT_ERRORS = (CLIError, ValueError, FileNotFoundError, FileExistsError,
                pickle.UnpicklingError)
# What the machine refused (an output that cannot be written, a workdir another training
# holds): exit 1.
RUN_ERRORS = (OSError, WorkdirLockedError)


def _positive_int(name: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name}: expected >= 1, got {value}")
        return value

    return parse


def _host_name(text: str) -> str:
    """`--allow-host`: a DNS name (letters, digits, '-', '.')."""
    import re

    if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,252}[A-Za-z0-9])?", text) or ".." in text:
        raise argparse.ArgumentTypeError(f"expected a host name (letters, digits, '-', '.'), "
                                         f"got {text!r}")
    return text


def _bounded_int(name: str, lo: int, hi: int):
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


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


class _Progress:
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


# ---------------------------------------------------------------------------------------------
# data


def cmd_data_synth(args: argparse.Namespace) -> int:
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    summary = write_synthetic_dataset(
        args.out, clips_per_category=args.clips_per_category, seed=args.seed,
        dataset=args.dataset, overwrite=args.overwrite,
    )
    _print_json(summary)
    return 0


def cmd_data_categories(args: argparse.Namespace) -> int:
    from tcat2m_jax.data.categories import build_category_file

    if not (args.data / "texts").is_dir():
        raise CLIError(f"--data {args.data}: no texts/ folder (a HumanML3D / KIT-ML dataset)")
    checks.output_file(args.out, "--out", suffixes=(".json",), overwrite=args.overwrite)

    summary = build_category_file(args.data, args.out, num_categories=args.num_categories)
    _print_json(summary)
    return 0


# ---------------------------------------------------------------------------------------------
# training


def _init_distributed(args: argparse.Namespace) -> None:
    if not getattr(args, "distributed", False):
        if any(getattr(args, k, None) is not None
               for k in ("coordinator", "num_processes", "process_id")):
            raise CLIError("--coordinator/--num-processes/--process-id need --distributed")
        return
    import jax

    timeout = args.coordinator_timeout
    if args.coordinator is not None:
        host, port = checks.coordinator(args.coordinator)
        if args.num_processes is None or args.process_id is None:
            raise CLIError("--coordinator: needs --num-processes and --process-id")
        if not 0 <= args.process_id < args.num_processes:
            raise CLIError(f"--process-id: expected an integer in [0, {args.num_processes}) "
                           f"(--num-processes), got {args.process_id}")
        print(f"[tcat2m] process {args.process_id} of {args.num_processes}: joining the "
              f"coordinator {args.coordinator} (waiting at most {timeout} s)", file=sys.stderr,
              flush=True)
        if args.process_id != 0:  # JAX aborts the process when it cannot connect: look first
            checks.wait_for_coordinator(host, port, timeout, flag="--coordinator")
    try:
        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes, process_id=args.process_id,
                                   initialization_timeout=timeout)
    except ValueError as e:  # e.g. no coordinator given and no cluster detected
        raise CLIError(f"--distributed: {e} (pass --coordinator HOST:PORT, --num-processes and "
                       "--process-id, or run under Cloud TPU / SLURM / Open MPI, which JAX "
                       "detects)") from None


def _load_config(args: argparse.Namespace):
    from tcat2m_jax.config import load_config

    _init_distributed(args)

    config = load_config(args.config)
    if getattr(args, "steps", None) is not None:  # warm-up and milestones scale with it
        config = config.with_steps(args.steps)
    return _apply_sets(args, config)


def _apply_sets(args: argparse.Namespace, config, *, sections=None):
    """`config` with the command's `--set section.field=value` overrides (after --steps)."""
    if not getattr(args, "set", None):
        return config
    from tcat2m_jax.config_overrides import apply_overrides

    return apply_overrides(config, args.set, sections=sections)


def _set_item(text: str):
    from tcat2m_jax.config_overrides import parse_set

    try:
        return parse_set(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _add_set_flag(p: argparse.ArgumentParser, sections: str = "") -> None:
    which = f" (sections: {sections})" if sections else ""
    p.add_argument("--set", action="append", type=_set_item, default=[],
                   metavar="SECTION.FIELD=VALUE",
                   help=f"override a config field{which}, typed as the field, e.g. "
                        "vq.width=256 (repeatable; applied after --steps)")


def _train(train_fn, args: argparse.Namespace, *, config=None, **kwargs) -> int:
    """Run one training stage. Exit 0 when done; 128 + signal number when stopped by
    SIGINT/SIGTERM (checkpoint saved, no `final/`, the resume command printed); 1 when a
    non-finite loss stopped training (the last good checkpoint is kept). `config`: the stage's
    config (default: from --config and --steps); `kwargs` go to `train_fn`."""
    import shlex
    import signal

    from tcat2m_jax.train.loop import NonFiniteLossError

    try:
        config = _load_config(args) if config is None else config
        summary = train_fn(config, data_dir=args.data, workdir=args.workdir, **kwargs)
    except NonFiniteLossError as e:
        print(f"tcat2m: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - only an out-of-memory is answered here
        if not _out_of_memory(e):
            raise
        section = _BATCH_SECTION.get(args.command, "vq_train")
        size = getattr(getattr(config, section), "batch_size", "?")
        print(f"tcat2m: error: {args.command}: the device ran out of memory at "
              f"{section}.batch_size={size} ({type(e).__name__}: "
              f"{' '.join(str(e).split())[:200]}); lower it with --set "
              f"{section}.batch_size=N (the checkpoints so far are kept)", file=sys.stderr)
        return 1
    _print_json(summary)
    if summary.get("interrupted"):
        name = summary.get("signal", "SIGINT")
        stage = args.command.removeprefix("train-")
        again = shlex.join(["tcat2m", *args.argv])  # the same command resumes it
        print(f"tcat2m: interrupted by {name} at step {summary['final_step']} of "
              f"{summary['num_steps']}: checkpoint saved in {summary['checkpoint_dir']}, "
              f"{args.workdir / stage / 'final'} not written; resume with: {again}",
              file=sys.stderr)
        return 128 + int(getattr(signal, name))
    return 0


_BATCH_SECTION = {"train-vq": "vq_train", "train-mask": "transformer_train",
                  "train-res": "transformer_train", "train-length": "transformer_train",
                  "train-evaluator": "evaluator"}


def _out_of_memory(error: BaseException) -> bool:
    """An allocation the device or the host refused (XLA's RESOURCE_EXHAUSTED, MemoryError);
    not a full disk (TensorStore says RESOURCE_EXHAUSTED for that too)."""
    from tcat2m_jax.fs import disk_full

    if disk_full(error):
        return False
    return isinstance(error, MemoryError) or "RESOURCE_EXHAUSTED" in str(error) or \
        "Out of memory" in str(error)


def cmd_train_vq(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.vq_loop import train_vq

    return _train(train_vq, args)


def _evaluator_run_dir(args: argparse.Namespace):
    """--evaluator-run of train-mask / train-res: keep W/<stage>/best by validation FID."""
    if args.evaluator_run is None:
        return None
    if not args.evaluator_run.is_dir():
        raise CLIError(f"--evaluator-run {args.evaluator_run}: directory not found")
    from tcat2m_jax.io.run_dir import load_evaluator_run

    return load_evaluator_run(args.evaluator_run)


def cmd_train_mask(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.transformer_loop import train_mask

    return _train(train_mask, args, evaluator_run=_evaluator_run_dir(args))


def cmd_train_res(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.transformer_loop import train_res

    return _train(train_res, args, evaluator_run=_evaluator_run_dir(args))


def cmd_train_evaluator(args: argparse.Namespace) -> int:
    """A text-motion evaluator trained on --data (`tcat2m_jax.train.evaluator_loop`)."""
    from tcat2m_jax.train.evaluator_loop import train_evaluator

    config = _load_config(args)
    if args.glove is not None:
        if not args.glove.is_dir():
            raise CLIError(f"--glove {args.glove}: directory not found (our_vab_words.pkl, "
                           "our_vab_idx.pkl, our_vab_data.npy)")
        config = config.replace(evaluator={"glove_dir": str(args.glove)})
    if args.evaluator_steps is not None:
        config = config.replace(evaluator={"num_steps": args.evaluator_steps})
    return _train(train_evaluator, args, config=config)


def cmd_train_length(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.transformer_loop import train_length

    return _train(train_length, args)


# ---------------------------------------------------------------------------------------------
# generation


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


def _load_pipeline(run: Path):
    from tcat2m_jax.pipeline import load

    if not run.is_dir():
        raise CLIError(f"--run {run}: run directory not found")
    return load(run)


def cmd_generate(args: argparse.Namespace) -> int:
    prompts = _prompts(args)
    if not args.long:
        check_num_samples(args.num_samples, len(prompts), name="--num-samples")
    config = checks.run_config(args.run)
    lengths = checks.lengths(args.length, len(prompts), config.data, long=args.long)
    texts = [" / ".join(prompts)] if args.long else \
        [p for p in prompts for _ in range(args.num_samples)]
    settings = _generation_sets(args, config) | checks.generation_settings(args, config)
    checks.bundle(args.out, texts, prefix="sample", render=not args.no_render,
                  overwrite=args.overwrite, formats=args.export)
    options = _export_options(args)
    body = _load_body_model(args.body_model)
    progress = _Progress()
    progress(f"loading {args.run}")
    pipe = _load_pipeline(args.run)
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
    _print_json(files)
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
    settings = _generation_sets(args, config) | checks.generation_settings(args, config)
    checks.bundle(args.out, [args.prompt], prefix="edit", render=not args.no_render,
                  overwrite=args.overwrite, formats=args.export)
    options = _export_options(args)
    body = _load_body_model(args.body_model)
    progress = _Progress()
    progress(f"loading {args.run}")
    pipe = _load_pipeline(args.run)
    progress(f"regenerating frames {args.start}-{args.end} of {len(features)}")
    motions = pipe.edit(features, args.prompt, start=args.start, end=args.end, seed=args.seed,
                        **settings)
    progress(f"writing {args.out}")
    files = motions.save(args.out, render=not args.no_render, prefix="edit",
                         overwrite=args.overwrite, formats=args.export, body_model=body,
                         **options)
    progress(None)
    _print_json(files)
    return 0


def _generation_sets(args: argparse.Namespace, config) -> dict:
    """The generation settings `--set generation.FIELD=VALUE` changes (checked against the
    run's config; the dedicated flags such as --cond-scale win over them)."""
    import dataclasses

    g = _apply_sets(args, config, sections=("generation",)).generation
    return {f.name: getattr(g, f.name) for f in dataclasses.fields(g)
            if getattr(g, f.name) != getattr(config.generation, f.name)}


def cmd_demo(args: argparse.Namespace) -> int:
    from tcat2m_jax.config import load_config
    from tcat2m_jax.cli.demo import run_demo

    config = _apply_sets(args, load_config(args.config)) if args.set else args.config
    summary = run_demo(args.out, config=config, clips_per_category=args.clips_per_category,
                       seed=args.seed, steps=args.steps,
                       shipped=None if args.shipped == "none" else args.shipped)
    _print_json({"out": summary["out"], "samples": summary["samples"],
                 "samples_small": summary.get("samples_small"),
                 "quality": summary.get("quality"),
                 "quality_shipped": summary.get("quality_shipped"),
                 "timings": summary["timings"]})
    return 0


def cmd_import_official(args: argparse.Namespace) -> int:
    """An official TCA-T2M / MoMask checkpoints folder -> a run directory (`io/official.py`)."""
    from tcat2m_jax.io.official import import_official, report_lines

    kcb = None if args.kcb is None else args.kcb == "on"
    report = import_official(args.src, args.out, clip=args.clip, dataset=args.dataset,
                             vq_name=args.vq_name, mask_name=args.mask_name,
                             res_name=args.res_name, length=not args.no_length, kcb=kcb,
                             overwrite=args.overwrite)
    print("\n".join(report_lines(report)))
    return 0


# ---------------------------------------------------------------------------------------------
# evaluation


_PROTOCOL_FLAGS = ("repeats", "batch_size", "diversity_times", "mm_num_texts", "mm_repeats",
                   "mm_times")


def _eval_config(args: argparse.Namespace, base, **paths):
    """The run's EvalConfig with the protocol-size flags and `paths` applied (checked)."""
    import dataclasses

    overrides = {k: getattr(args, k) for k in _PROTOCOL_FLAGS if getattr(args, k) is not None}
    try:
        return dataclasses.replace(base, **overrides, **paths)
    except ValueError as e:  # e.g. --mm-repeats not above --mm-times
        flag = str(e).split(":")[0].replace("config eval.", "--").replace("_", "-")
        raise CLIError(f"{flag}: {str(e).split(': ', 1)[1]}") from None


def _check_split(args: argparse.Namespace, config, **paths):
    """The run's EvalConfig with the flags and `paths` applied, checked against the split's size
    before anything heavy is loaded (`run_eval.check_protocol`)."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import check_protocol

    config = _apply_sets(args, config, sections=("eval",))  # --set eval.FIELD=VALUE
    eval_config = _eval_config(args, config.eval, **paths)
    dataset = MotionDataset.load(args.data, config.data, args.split)
    check_protocol(len(dataset), eval_config, args.split)
    return eval_config


def cmd_eval_self_trained(args: argparse.Namespace) -> int:
    """`tcat2m eval --evaluator-run W`: the protocol with a self-trained evaluator."""
    from tcat2m_jax.eval.run_eval import evaluate_run, format_report, write_json
    from tcat2m_jax.io.run_dir import load_evaluator_run

    if not args.evaluator_run.is_dir():
        raise CLIError(f"--evaluator-run {args.evaluator_run}: directory not found")
    eval_config = _check_split(args, checks.run_config(args.run))
    evaluator_run = load_evaluator_run(args.evaluator_run)
    pipe = _load_pipeline(args.run)
    result = evaluate_run(pipe, args.data, evaluator_run=evaluator_run,
                          eval_config=eval_config, split=args.split, seed=args.seed,
                          shuffled_baseline=args.shuffled_baseline,
                          progress=True)
    print(format_report(result))
    if args.out is not None:
        print(f"wrote {write_json(result, args.out, overwrite=args.overwrite)}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """The standard T2M evaluation of a trained run (`tcat2m_jax.eval.run_eval`)."""
    if not args.run.is_dir():
        raise CLIError(f"--run {args.run}: run directory not found")
    if not args.data.is_dir():
        raise CLIError(f"--data {args.data}: dataset directory not found")
    if args.out is not None:  # refused before minutes of evaluation, not after
        checks.output_file(args.out, "--out", suffixes=(".json",), overwrite=args.overwrite)
    if args.evaluator_run is not None:
        if args.evaluator is not None:
            raise CLIError("--evaluator and --evaluator-run: give one of them")
        return cmd_eval_self_trained(args)
    for flag in ("evaluator", "evaluator_stats", "glove"):
        if getattr(args, flag) is None:
            raise CLIError(f"--{flag.replace('_', '-')}: required with the official evaluator "
                           "(or pass --evaluator-run W, an evaluator from `tcat2m "
                           "train-evaluator`)")
    checks.input_file(args.evaluator, "--evaluator", suffixes=(".tar", ".pth", ".pt", ".npz"),
                      hint="the T2M evaluator's text_mot_match/model/finest.tar, or an .npz of "
                           "its state_dicts")
    if not args.evaluator_stats.is_dir():
        raise CLIError(f"--evaluator-stats {args.evaluator_stats}: directory not found "
                       "(holds eval_t2m_mean.npy / eval_t2m_std.npy, or meta/mean.npy, std.npy)")
    if not args.glove.is_dir():
        raise CLIError(f"--glove {args.glove}: directory not found (our_vab_words.pkl, "
                       "our_vab_idx.pkl, our_vab_data.npy)")
    if args.glove_vectors is not None and not args.glove_vectors.is_file():
        raise CLIError(f"--glove-vectors {args.glove_vectors}: file not found")
    from tcat2m_jax.data.word_vectors import WordVectorizer
    from tcat2m_jax.eval.run_eval import (
        evaluate_run,
        find_evaluator_stats,
        format_report,
        resolve_evaluator,
        write_json,
    )

    config = checks.run_config(args.run)  # inputs are read before the run's models
    data = config.data
    mean, std = find_evaluator_stats(args.evaluator_stats, data.dataset)
    try:
        vectorizer = WordVectorizer.from_dir(args.glove, vectors_path=args.glove_vectors)
    except (FileNotFoundError, ValueError, pickle.UnpicklingError) as e:
        raise CLIError(f"--glove {args.glove}: {e}") from None
    try:
        evaluator = resolve_evaluator(args.evaluator, dim_pose=data.feature_dim)
    except KeyError as e:  # an .npz without the evaluator's keys
        raise CLIError(f"--evaluator {args.evaluator}: {e.args[0] if e.args else e}") from None
    eval_config = _check_split(args, config, evaluator_checkpoint=str(args.evaluator),
                               evaluator_mean=str(mean), evaluator_std=str(std),
                               glove_dir=str(args.glove))
    pipe = _load_pipeline(args.run)
    result = evaluate_run(pipe, args.data, evaluator=evaluator,
                          word_vectorizer=vectorizer, eval_config=eval_config, split=args.split,
                          seed=args.seed, shuffled_baseline=args.shuffled_baseline,
                          progress=True)
    print(format_report(result))
    if args.out is not None:
        print(f"wrote {write_json(result, args.out, overwrite=args.overwrite)}")
    return 0


# ---------------------------------------------------------------------------------------------
# rendering


def cmd_plot(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.curves import plot_run

    for path in plot_run(args.run, args.out):
        print(f"wrote {path}")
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
    from tcat2m_jax.io.render import render_animation, render_strip

    progress = _Progress()
    progress(f"rendering {len(data)} frames to {args.out}")
    size = (args.size, args.size)
    if args.out.suffix.lower() == ".png":
        path = render_strip(data, args.out, count=args.frames, skeleton=args.skeleton,
                            title=args.title, size=size)
    else:
        path = render_animation(data, args.out, fps=args.fps, skeleton=args.skeleton,
                                title=args.title, size=size)
    progress(None)
    _print_json({"out": str(path), "frames": int(len(data))})
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """A local web page and JSON API over a trained run (`tcat2m_jax/serve/`)."""
    from tcat2m_jax.serve import Limits, serve

    if not 0 <= args.port <= 65535:
        raise CLIError(f"--port: expected a port in [0, 65535], got {args.port}")
    checks.run_config(args.run)
    serve(args.run, host=args.host, port=args.port, allow_remote=args.allow_remote,
          warmup=not args.no_warmup, max_queue=args.queue_size,
          limits=Limits(max_samples=args.max_samples), allowed_hosts=tuple(args.allow_host))
    return 0


# ---------------------------------------------------------------------------------------------
# parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tcat2m", description="TCA-T2M text-to-motion in JAX: data, training, generation."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="datasets: synthetic data, action categories")
    data_sub = data.add_subparsers(dest="data_command", required=True,
                                   help="synth: a synthetic dataset; categories: action "
                                        "categories from captions")
    p = data_sub.add_parser("synth", help="write a synthetic HumanML3D-layout dataset")
    p.add_argument("--out", type=Path, required=True, help="output dataset directory")
    p.add_argument("--clips-per-category", type=_positive_int("--clips-per-category"),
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
    p.add_argument("--num-categories", type=_positive_int("--num-categories"), default=110,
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

    p = sub.add_parser("export", help="write a saved motion (features or joints .npy) as BVH, "
                                      "SMPL parameters, meshes, GIF/MP4")
    p.add_argument("motion", type=Path, help="[T, F] features or [T, J, 3] joints .npy")
    p.add_argument("--to", type=_export_formats, required=True,
                   help="comma-separated: " + ",".join(_FORMATS))
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--skeleton", default="humanml3d", help="humanml3d (default) or kit")
    p.add_argument("--fps", type=checks.fps, default=None,
                   help="frames per second (default: the skeleton's)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing files (index.json is merged)")
    _add_export_flags(p, formats=False)
    p.set_defaults(func=cmd_export)

    for name, func, helptext in (
        ("train-vq", cmd_train_vq, "train the TCaS-VQ-VAE tokenizer"),
        ("train-mask", cmd_train_mask, "train the masked motion transformer"),
        ("train-res", cmd_train_res, "train the residual transformer"),
        ("train-length", cmd_train_length, "train the length estimator"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--config", default="tiny",
                       help="preset name (tiny, humanml3d, kit) or path to a config .py")
        p.add_argument("--data", type=Path, required=True, help="dataset directory")
        p.add_argument("--workdir", type=Path, required=True,
                       help="run directory (checkpoints, logs); training resumes from it")
        p.add_argument("--steps", type=_positive_int("--steps"), default=None,
                       help="override the number of training steps")
        p.add_argument("--distributed", action="store_true",
                       help="multi-host: call jax.distributed.initialize() first (coordinator "
                            "from --coordinator/--num-processes/--process-id, or detected on "
                            "Cloud TPU / SLURM)")
        p.add_argument("--coordinator", default=None, help="host:port of process 0")
        p.add_argument("--coordinator-timeout", type=_bounded_int("--coordinator-timeout", 1,
                                                                  86400),
                       default=300, help="seconds to wait for the coordinator and the other "
                                         "processes (300)")
        p.add_argument("--num-processes", type=_positive_int("--num-processes"), default=None,
                       help="number of processes of a multi-host run")
        p.add_argument("--process-id", type=int, default=None,
                       help="this process's index in [0, --num-processes)")
        _add_set_flag(p)
        if name in ("train-mask", "train-res"):
            p.add_argument("--evaluator-run", type=Path, default=None,
                           help="keep WORKDIR/<stage>/best by this evaluator's validation FID "
                                "(a run directory of `tcat2m train-evaluator`)")
        p.set_defaults(func=func, tuned_malloc=True)

    p = sub.add_parser("train-evaluator", help="train a text-motion evaluator on a dataset "
                                               "(for `tcat2m eval --evaluator-run`)")
    p.add_argument("--config", default="tiny",
                   help="preset name (tiny, humanml3d, kit) or path to a config .py")
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    p.add_argument("--workdir", type=Path, required=True,
                   help="run directory: the evaluator lands in WORKDIR/evaluator/final")
    p.add_argument("--glove", type=Path, default=None,
                   help="GloVe folder (our_vab_*); default: MiniLM input embeddings (offline)")
    p.add_argument("--evaluator-steps", type=_positive_int("--evaluator-steps"), default=None,
                   help="override the contrastive training steps")
    _add_set_flag(p)
    p.set_defaults(func=cmd_train_evaluator, tuned_malloc=True, steps=None)

    p = sub.add_parser("generate", help="text -> motion (features, joints, animation, BVH)")
    p.add_argument("prompt", nargs="*", help="one or more prompts")
    p.add_argument("--prompts", type=Path, default=None, help="file with one prompt per line")
    p.add_argument("--run", type=Path, required=True, help="trained run directory")
    p.add_argument("--length", type=checks.frames, nargs="+", default=None,
                   help="frames (20 fps), one for all prompts or one each; default: estimated")
    p.add_argument("--seed", type=checks.seed, default=0,
                   help="random seed (same seed and settings, same motion)")
    p.add_argument("--num-samples", type=_bounded_int("--num-samples", 1, MAX_SAMPLES_PER_PROMPT),
                   default=1, help=f"motions per prompt (at most {MAX_MOTIONS_PER_CALL} "
                                   "motions per call)")
    p.add_argument("--long", action="store_true",
                   help="join the prompts into one long motion with generated transitions")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files of an earlier run in --out (index.json is merged)")
    p.add_argument("--no-render", action="store_true", help="skip the GIF animations")
    _add_set_flag(p, "generation")
    _add_generation_flags(p)
    _add_export_flags(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("edit", help="regenerate a frame range of a motion from a prompt")
    p.add_argument("motion", type=Path, help="[T, F] features .npy (HumanML3D layout)")
    p.add_argument("prompt", help="what happens in the edited range")
    p.add_argument("--start", type=int, required=True, help="first edited frame")
    p.add_argument("--end", type=int, required=True, help="frame after the last edited one")
    p.add_argument("--run", type=Path, required=True, help="trained run directory")
    p.add_argument("--seed", type=checks.seed, default=0, help="random seed (same seed, same "
                   "motion)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files of an earlier edit in --out (index.json is merged)")
    p.add_argument("--no-render", action="store_true", help="skip the GIF animation")
    _add_set_flag(p, "generation")
    _add_generation_flags(p)
    _add_export_flags(p)
    p.set_defaults(func=cmd_edit)

    p = sub.add_parser("demo", help="the main job: synthetic data, tiny training, animations")
    p.add_argument("--out", type=Path, default=Path("runs/demo"),
                   help="folder for the dataset, the run and the samples")
    p.add_argument("--config", default="tiny", help="preset name or path to a config .py")
    p.add_argument("--clips-per-category", type=_positive_int("--clips-per-category"),
                   default=30, help="synthetic clips per action (12 actions)")
    p.add_argument("--steps", type=_positive_int("--steps"), default=3000,
                   help="training steps of every stage (learning-rate milestones scaled "
                        "with them)")
    p.add_argument("--seed", type=int, default=0, help="seed of the data and the samples")
    p.add_argument("--shipped", default="small-synth",
                   help="also generate with this model shipped in the package (its SHA-256 "
                        "checked), into OUT/samples_small; 'none': only the demo's own model")
    _add_set_flag(p)
    p.set_defaults(func=cmd_demo)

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

    p = sub.add_parser("eval", help="standard T2M metrics of a trained run (R-precision, "
                                    "FID, MM-Dist, Diversity, MModality, reconstruction)")
    p.add_argument("--run", type=Path, required=True, help="trained run directory")
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    p.add_argument("--evaluator", type=Path, default=None,
                   help="T2M evaluator checkpoint: finest.tar, or an .npz of its state_dicts")
    p.add_argument("--evaluator-stats", type=Path, default=None,
                   help="directory with the evaluator's eval_t2m_mean.npy / eval_t2m_std.npy")
    p.add_argument("--glove", type=Path, default=None,
                   help="GloVe directory (our_vab_words.pkl, our_vab_idx.pkl, our_vab_data.npy)")
    p.add_argument("--evaluator-run", type=Path, default=None,
                   help="a run directory with an evaluator from `tcat2m train-evaluator` "
                        "(instead of --evaluator/--evaluator-stats/--glove)")
    p.add_argument("--glove-vectors", type=Path, default=None,
                   help="the vectors .npy when not GLOVE/our_vab_data.npy")
    p.add_argument("--repeats", type=_positive_int("--repeats"), default=None,
                   help="protocol repeats (default: the run config's eval.repeats, 20)")
    p.add_argument("--batch-size", type=_positive_int("--batch-size"), default=None,
                   help="R-precision batch (candidates per ranking; default 32)")
    p.add_argument("--diversity-times", type=_positive_int("--diversity-times"), default=None,
                   help="Diversity pairs (default 300)")
    p.add_argument("--mm-num-texts", type=int, default=None,
                   help="MultiModality texts (default 96; 0 skips MultiModality)")
    p.add_argument("--mm-repeats", type=_positive_int("--mm-repeats"), default=None,
                   help="generations per MultiModality text (default 30)")
    p.add_argument("--mm-times", type=_positive_int("--mm-times"), default=None,
                   help="MultiModality pairs per text (default 10)")
    p.add_argument("--shuffled-baseline", action="store_true",
                   help="also evaluate generation from captions rotated within each batch")
    p.add_argument("--split", default="test", help="dataset split to evaluate on")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated motions")
    p.add_argument("--out", type=Path, default=None, help="metrics JSON to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    _add_set_flag(p, "eval")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("plot", help="learning curves of a run (every stage's metrics.jsonl) "
                                    "as PNG plots")
    p.add_argument("run", type=Path, help="run directory")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for <stage>.png (default RUN/plots/)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("render", help="animate joints [T, J, 3] (or features [T, F]) as GIF/MP4, "
                                      "or a PNG strip of frames")
    p.add_argument("joints", type=Path, help=".npy of joints [T, J, 3] or features [T, 12J-1]")
    p.add_argument("--out", type=Path, required=True,
                   help="anim.gif, anim.mp4 (the video extra) or frames.png")
    p.add_argument("--fps", type=checks.fps, default=20.0, help="frames per second (KIT 12.5)")
    p.add_argument("--skeleton", default="humanml3d", help="humanml3d or kit")
    p.add_argument("--title", default=None, help="caption drawn on every frame")
    p.add_argument("--size", type=_bounded_int("--size", 16, 4096), default=480,
                   help="pixels (square, 16-4096)")
    p.add_argument("--frames", type=_positive_int("--frames"), default=5,
                   help="with a .png --out: how many evenly spaced frames, side by side")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("serve", help="a local web page and JSON API: type a prompt, watch the "
                                     "motion in 3D (docs/serve.md)")
    p.add_argument("--run", type=Path, required=True, help="trained run directory")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free one)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --host other machines can reach (no authentication)")
    p.add_argument("--allow-host", action="append", type=_host_name, default=[],
                   metavar="NAME",
                   help="also answer requests whose Host header is NAME (besides localhost, "
                        "127.0.0.0/8 and [::1]; repeatable)")
    p.add_argument("--queue-size", type=_positive_int("--queue-size"), default=16,
                   help="requests waiting for the model before new ones get 503")
    p.add_argument("--max-samples", type=_positive_int("--max-samples"), default=8,
                   help="most motions one request may ask for")
    p.add_argument("--no-warmup", action="store_true",
                   help="start at once; each new length then compiles on its first request")
    p.set_defaults(func=cmd_serve)

    for name, example in EXAMPLES.items():
        command = sub.choices[name]
        command.formatter_class = argparse.RawDescriptionHelpFormatter
        command.epilog = f"example:\n  {example}"
    return parser


def _add_generation_flags(p: argparse.ArgumentParser) -> None:
    """The sampling settings (`Pipeline.settings`); unset, the run's config decides (the
    paper's values unless the run says otherwise)."""
    g = p.add_argument_group("generation settings (default: the run's config, the paper's)")
    g.add_argument("--time-steps", type=_positive_int("--time-steps"), default=None,
                   help="MaskGIT iterations of the base layer (10)")
    g.add_argument("--cond-scale", type=checks.finite_float, default=None,
                   help="classifier-free guidance of the masked transformer (4; KIT 2)")
    g.add_argument("--res-cond-scale", type=checks.finite_float, default=None,
                   help="classifier-free guidance of the residual transformer (5)")
    g.add_argument("--temperature", type=checks.finite_float, default=None,
                   help="sampling temperature; 0 takes the most likely code (1)")
    g.add_argument("--topk-ratio", type=checks.finite_float, default=None,
                   help="fraction of the smallest logits filtered out before sampling (0.9)")


_FORMATS = ("npy", "bvh", "smpl", "mesh", "gif", "mp4", "json")  # io/motion_export.FORMATS


def _export_formats(text: str) -> tuple[str, ...]:
    from tcat2m_jax.io.motion_export import parse_formats

    try:
        return parse_formats(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _add_export_flags(p: argparse.ArgumentParser, *, formats: bool = True) -> None:
    """The export options of generate, edit and export (`io/motion_export.EXPORT_OPTIONS`);
    `--export` (the formats) on generate and edit."""
    g = p.add_argument_group("export options" + " (default formats: npy, gif and bvh)" * formats)
    if formats:
        g.add_argument("--export", type=_export_formats, default=None,
                       help="comma-separated formats: " + ",".join(_FORMATS))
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


def _export_options(args: argparse.Namespace) -> dict:
    """The export options of the flags of `_add_export_flags`, checked (CLIError)."""
    from tcat2m_jax.io.motion_export import check_export_options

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


def _load_body_model(path: Path | None):
    if path is None:
        return None
    from tcat2m_jax.motion.body_model import load_body_model

    try:
        return load_body_model(path)
    except (OSError, ValueError) as e:
        raise CLIError(f"--body-model {path}: {str(e).removeprefix(f'body model {path}: ')}") \
            from None


def cmd_export(args: argparse.Namespace) -> int:
    import numpy as np

    from tcat2m_jax.io.motion_export import export_files, export_motion
    from tcat2m_jax.io.outputs import check_output_dir, check_outputs, merge_index, read_index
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
    options = _export_options(args)
    body = _load_body_model(args.body_model)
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
    _print_json(entry)
    return 0


def cmd_data_from_bvh(args: argparse.Namespace) -> int:
    from tcat2m_jax.io.bvh_dataset import bvh_folder_to_dataset

    if not args.src.is_dir():
        raise CLIError(f"SRC {args.src}: folder not found")
    _print_json(bvh_folder_to_dataset(args.src, args.out, fps=args.fps, scale=args.scale,
                                      overwrite=args.overwrite))
    return 0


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
    from tcat2m_jax.compile_cache import enable_compilation_cache
    from tcat2m_jax.malloc import tune_malloc_if_requested

    try:  # training: steps run thousands of times, so keep their buffers mapped (malloc.py)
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

