"""`tcat2m train-vq | train-mask | train-res | train-length | train-evaluator`, and `tcat2m plot`
(a run's learning curves).

`_train` is the stages' one exit-code contract: 0 when done, 128 + signal number when stopped by
a signal (the resume command printed), 1 on a non-finite loss or an out-of-memory.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import (
    add_config_flag,
    add_set_flag,
    apply_sets,
    bounded_int,
    positive_int,
    print_json,
)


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
    config = apply_sets(args, config)
    if _train_section(getattr(args, "command", None), config) == "mask_train":
        unread = [str(o) for o in getattr(args, "set", None) or []
                  if o.section == "transformer_train"]
        if unread:  # would be silently ignored: the masked transformer reads mask_train
            raise CLIError(f"{' '.join(unread)}: train-mask trains with mask_train (set by "
                           f"--config {args.config}), not transformer_train; use --set "
                           "mask_train.FIELD=VALUE")
    return config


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
        section = _train_section(args.command, config)
        size = getattr(getattr(config, section), "batch_size", "?")
        print(f"tcat2m: error: {args.command}: the device ran out of memory at "
              f"{section}.batch_size={size} ({type(e).__name__}: "
              f"{' '.join(str(e).split())[:200]}); lower it with --set "
              f"{section}.batch_size=N (the checkpoints so far are kept)", file=sys.stderr)
        return 1
    print_json(summary)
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


def _train_section(command: str | None, config) -> str:
    """The config section whose batch size and schedule `command` trains with: a transformer
    stage's `Config.stage_train_section`, the evaluator's own, else the tokenizer's."""
    stage = (command or "").removeprefix("train-")
    if stage in ("mask", "res", "length"):
        return config.stage_train_section(stage)
    return "evaluator" if stage == "evaluator" else "vq_train"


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
    from tcat2m_jax.store.run_dir import load_evaluator_run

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


def cmd_plot(args: argparse.Namespace) -> int:
    from tcat2m_jax.train.curves import plot_run

    for path in plot_run(args.run, args.out):
        print(f"wrote {path}")
    return 0


def add_train(sub) -> None:
    """`tcat2m train-vq | train-mask | train-res | train-length`."""
    for name, func, helptext in (
        ("train-vq", cmd_train_vq, "train the TCaS-VQ-VAE tokenizer"),
        ("train-mask", cmd_train_mask, "train the masked motion transformer"),
        ("train-res", cmd_train_res, "train the residual transformer"),
        ("train-length", cmd_train_length, "train the length estimator"),
    ):
        p = sub.add_parser(name, help=helptext)
        add_config_flag(p)
        p.add_argument("--data", type=Path, required=True, help="dataset directory")
        p.add_argument("--workdir", type=Path, required=True,
                       help="run directory (checkpoints, logs); training resumes from it")
        p.add_argument("--steps", type=positive_int("--steps"), default=None,
                       help="override the number of training steps")
        p.add_argument("--distributed", action="store_true",
                       help="multi-host: call jax.distributed.initialize() first (coordinator "
                            "from --coordinator/--num-processes/--process-id, or detected on "
                            "Cloud TPU / SLURM)")
        p.add_argument("--coordinator", default=None, help="host:port of process 0")
        p.add_argument("--coordinator-timeout", type=bounded_int("--coordinator-timeout", 1,
                                                                 86400),
                       default=300, help="seconds to wait for the coordinator and the other "
                                         "processes (300)")
        p.add_argument("--num-processes", type=positive_int("--num-processes"), default=None,
                       help="number of processes of a multi-host run")
        p.add_argument("--process-id", type=int, default=None,
                       help="this process's index in [0, --num-processes)")
        add_set_flag(p)
        if name in ("train-mask", "train-res"):
            p.add_argument("--evaluator-run", type=Path, default=None,
                           help="keep WORKDIR/<stage>/best by this evaluator's validation FID "
                                "(a run directory of `tcat2m train-evaluator`)")
        p.set_defaults(func=func, tuned_malloc=True)


def add_train_evaluator(sub) -> None:
    """`tcat2m train-evaluator`."""
    p = sub.add_parser("train-evaluator", help="train a text-motion evaluator on a dataset "
                                               "(for `tcat2m eval --evaluator-run`)")
    add_config_flag(p)
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    p.add_argument("--workdir", type=Path, required=True,
                   help="run directory: the evaluator lands in WORKDIR/evaluator/final")
    p.add_argument("--glove", type=Path, default=None,
                   help="GloVe folder (our_vab_*); default: MiniLM input embeddings (offline)")
    p.add_argument("--evaluator-steps", type=positive_int("--evaluator-steps"), default=None,
                   help="override the contrastive training steps")
    add_set_flag(p)
    p.set_defaults(func=cmd_train_evaluator, tuned_malloc=True, steps=None)


def add_plot(sub) -> None:
    """`tcat2m plot`."""
    p = sub.add_parser("plot", help="learning curves of a run (every stage's metrics.jsonl) "
                                    "as PNG plots")
    p.add_argument("run", type=Path, help="run directory")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for <stage>.png (default RUN/plots/)")
    p.set_defaults(func=cmd_plot)
