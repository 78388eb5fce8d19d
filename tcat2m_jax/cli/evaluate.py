"""`tcat2m eval`: the standard T2M metrics of a trained run, with the official evaluator or a
self-trained one (`--evaluator-run`)."""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import (
    add_generation_flags,
    add_run_flag,
    add_set_flag,
    apply_sets,
    generation_sets,
    load_pipeline,
    positive_int,
)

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
    """`(eval_config, settings)`: the run's EvalConfig with the flags and `paths` applied,
    checked against the split's size before anything heavy is loaded
    (`run_eval.check_protocol`), and the generation settings that `--set generation.FIELD=VALUE`
    and the generation flags change (checked against the run's config; the flags win)."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import check_protocol

    sections = ("eval", "generation")
    eval_config = _eval_config(args, apply_sets(args, config, sections=sections).eval, **paths)
    dataset = MotionDataset.load(args.data, config.data, args.split)
    check_protocol(len(dataset), eval_config, args.split)
    return eval_config, generation_sets(args, config, sections=sections)


def _pipeline(run: Path, settings: dict):
    """The run's `Pipeline`, generating with `settings` in place of its config's."""
    pipe = load_pipeline(run)
    if settings:
        pipe.config = pipe.config.replace(generation=settings)
    return pipe


def cmd_eval_self_trained(args: argparse.Namespace) -> int:
    """`tcat2m eval --evaluator-run W`: the protocol with a self-trained evaluator."""
    from tcat2m_jax.eval.run_eval import evaluate_run, format_report, write_json
    from tcat2m_jax.store.run_dir import load_evaluator_run

    if not args.evaluator_run.is_dir():
        raise CLIError(f"--evaluator-run {args.evaluator_run}: directory not found")
    eval_config, settings = _check_split(args, checks.run_config(args.run))
    evaluator_run = load_evaluator_run(args.evaluator_run)
    pipe = _pipeline(args.run, settings)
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
    eval_config, settings = _check_split(args, config, evaluator_checkpoint=str(args.evaluator),
                                         evaluator_mean=str(mean), evaluator_std=str(std),
                                         glove_dir=str(args.glove))
    pipe = _pipeline(args.run, settings)
    result = evaluate_run(pipe, args.data, evaluator=evaluator,
                          word_vectorizer=vectorizer, eval_config=eval_config, split=args.split,
                          seed=args.seed, shuffled_baseline=args.shuffled_baseline,
                          progress=True)
    print(format_report(result))
    if args.out is not None:
        print(f"wrote {write_json(result, args.out, overwrite=args.overwrite)}")
    return 0


def add_eval(sub) -> None:
    """`tcat2m eval`."""
    p = sub.add_parser("eval", help="standard T2M metrics of a trained run (R-precision, "
                                    "FID, MM-Dist, Diversity, MModality, reconstruction)")
    add_run_flag(p)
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
    p.add_argument("--repeats", type=positive_int("--repeats"), default=None,
                   help="protocol repeats (default: the run config's eval.repeats, 20)")
    p.add_argument("--batch-size", type=positive_int("--batch-size"), default=None,
                   help="R-precision batch (candidates per ranking; default 32)")
    p.add_argument("--diversity-times", type=positive_int("--diversity-times"), default=None,
                   help="Diversity pairs (default 300)")
    p.add_argument("--mm-num-texts", type=int, default=None,
                   help="MultiModality texts (default 96; 0 skips MultiModality)")
    p.add_argument("--mm-repeats", type=positive_int("--mm-repeats"), default=None,
                   help="generations per MultiModality text (default 30)")
    p.add_argument("--mm-times", type=positive_int("--mm-times"), default=None,
                   help="MultiModality pairs per text (default 10)")
    p.add_argument("--shuffled-baseline", action="store_true",
                   help="also evaluate generation from captions rotated within each batch")
    p.add_argument("--split", default="test", help="dataset split to evaluate on")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated motions")
    p.add_argument("--out", type=Path, default=None, help="metrics JSON to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    add_generation_flags(p)
    add_set_flag(p, "eval, generation")
    p.set_defaults(func=cmd_eval)
