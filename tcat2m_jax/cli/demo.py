"""The main job on an embedded default: synthetic data -> tiny training -> text -> animation.

`tcat2m demo --out DIR` (and `./run.sh demo`) runs, in order, each step resuming if DIR already
holds it:

1. `DIR/data/`     a synthetic HumanML3D-layout dataset (`data.synthetic`), generated on the spot;
2. `DIR/run/`      the tiny config's tokenizer, masked transformer, residual transformer and
                   length estimator, trained `DEMO_STEPS` steps each (the tiny config's own 300
                   stop far from convergence) with the offline MiniLM text encoder;
3. `DIR/samples/`  motions generated for a few prompts: features and joints (.npy), a GIF
                   animation and a BVH file each, plus `index.json`; and `DIR/samples_small/`
                   the same prompts from the model that ships with the package
                   (`store.shipped`, "small-synth": `configs/small.py` trained by
                   `benchmarks/quality.py --config small`, its SHA-256 checked when loaded),
                   when the package has it;
4. `DIR/run/evaluator/`  a text-motion evaluator trained on the same synthetic data
                   (`tcat2m train-evaluator`; kept, so a second demo reuses it), and with it
                   the demo model's quality on the synthetic test split (`quality` in
                   `DIR/demo_summary.json`, and on screen): R-precision of the generated
                   motions against the ground truth's and against motions generated from
                   shuffled prompts; FID against the tokenizer's reconstruction (the model's
                   ceiling) and the noise floor (two halves of the ground truth); the gait and
                   jump checks (`eval.gait`) of the generated walks, runs and jumps; the
                   same for the shipped model (`quality_shipped`).

The test split has 3 clips per action at the default size (36 clips): R-precision ranks among
32 candidates, as the protocol does, but the numbers say how well the demo model follows its
prompts on this data, not how it compares with published models.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tcat2m_jax import fs
from tcat2m_jax.cli.options import (
    add_config_flag,
    add_set_flag,
    apply_sets,
    positive_int,
    print_json,
)

if TYPE_CHECKING:
    from tcat2m_jax.config import Config

DEMO_PROMPTS = (
    "a person walks forward",
    "someone jumps up and down",
    "a person waves with the right hand",
    "a man sits down",
)


# The demo trains every stage this long (the tiny config's own 300 steps stop far from
# convergence: docs/quality.md), its learning-rate milestones scaled with it.
DEMO_STEPS = 3000
DEMO_CLIPS_PER_CATEGORY = 30
MIN_CLIPS_PER_CATEGORY = 3  # fewer: the val and test splits are empty (data/synthetic.py)


SHIPPED_MODEL = "small-synth"


def run_demo(out_dir: str | Path, *, config: str | Config = "tiny",
             clips_per_category: int = DEMO_CLIPS_PER_CATEGORY, seed: int = 0,
             prompts: tuple[str, ...] = DEMO_PROMPTS, steps: int | None = DEMO_STEPS,
             shipped: str | None = SHIPPED_MODEL, log=print) -> dict[str, Any]:
    from tcat2m_jax.config import Config, load_config
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.pipeline import load
    from tcat2m_jax.train.transformer_loop import train_length, train_mask, train_res
    from tcat2m_jax.train.vq_loop import train_vq

    if isinstance(clips_per_category, int) and clips_per_category < MIN_CLIPS_PER_CATEGORY:
        raise ValueError(f"clips_per_category (--clips-per-category): expected >= "
                         f"{MIN_CLIPS_PER_CATEGORY} (each action needs a clip in the train, val "
                         f"and test splits), got {clips_per_category}")
    out = Path(out_dir)
    data_dir, run_dir, samples_dir = out / "data", out / "run", out / "samples"
    cfg = config if isinstance(config, Config) else load_config(config)
    if steps is not None:
        cfg = cfg.with_steps(steps)
    timings: dict[str, float] = {}
    summary: dict[str, Any] = {"out": str(out), "config": cfg.name}

    t0 = time.perf_counter()
    if not (data_dir / "all.txt").is_file():
        log(f"[demo] 1/5 writing a synthetic dataset to {data_dir}")
        summary["data"] = write_synthetic_dataset(data_dir, clips_per_category=clips_per_category,
                                                  seed=seed, overwrite=True)  # its own folder
    else:
        log(f"[demo] 1/5 using the synthetic dataset in {data_dir}")
    timings["data_s"] = time.perf_counter() - t0

    for name, fn in (("vq", train_vq), ("mask", train_mask), ("res", train_res),
                     ("length", train_length)):
        t0 = time.perf_counter()
        log(f"[demo] 2/5 training stage {name!r} in {run_dir}")
        result = fn(cfg, data_dir=data_dir, workdir=run_dir)
        summary[f"train_{name}"] = {k: result.get(k) for k in
                                    ("final_step", "train", "eval", "eval_initial", "steps_per_s",
                                     "num_params") if k in result}
        timings[f"train_{name}_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log(f"[demo] 3/5 generating {len(prompts)} motions")
    pipe = load(run_dir)
    motions = pipe.generate(list(prompts), seed=seed)
    timings["generate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log(f"[demo] 4/5 rendering to {samples_dir}")
    summary["samples"] = motions.save(samples_dir, overwrite=True)  # the demo's own folder
    log(f"[demo]   {samples_dir}: made by the model trained above ({cfg.name} config)")
    shipped_pipe = _shipped_pipeline(shipped, log)
    if shipped_pipe is not None:
        small_dir = out / "samples_small"
        summary["samples_small"] = shipped_pipe.generate(list(prompts), seed=seed).save(
            small_dir, overwrite=True)
        log(f"[demo]   {small_dir}: made by the shipped model {shipped!r} "
            f"({shipped_pipe.config.name} config, trained by benchmarks/quality.py --config "
            f"{shipped_pipe.config.name})")
    timings["render_s"] = time.perf_counter() - t0
    summary["timings"] = timings
    fs.write_text(out / "demo_summary.json", json.dumps(summary, indent=2, default=str))
    t0 = time.perf_counter()
    log("[demo] 5/5 measuring quality with a self-trained evaluator")
    summary["quality"] = demo_quality(cfg, data_dir, run_dir, pipe, seed=seed, log=log)
    if shipped_pipe is not None:
        log(f"[demo] the shipped model {shipped!r} on the same split, with the same evaluator:")
        summary["quality_shipped"] = demo_quality(cfg, data_dir, run_dir, shipped_pipe,
                                                  seed=seed, log=log)
    timings["quality_s"] = time.perf_counter() - t0
    fs.write_text(out / "demo_summary.json", json.dumps(summary, indent=2, default=str))
    log(f"[demo] done: open {samples_dir}/*.gif")
    return summary


def _shipped_pipeline(name: str | None, log):
    """The shipped model `name` loaded (its tar verified), or None when not asked for or the
    package has none by that name."""
    if name is None:
        return None
    from tcat2m_jax.pipeline import load
    from tcat2m_jax.store.shipped import shipped_models, shipped_run

    if name not in shipped_models():
        log(f"[demo]   no shipped model {name!r} in this package: samples from the demo's own "
            "model only")
        return None
    return load(shipped_run(name))


QUALITY_REPEATS = 5


def demo_quality(cfg, data_dir: Path, run_dir: Path, pipe, *, seed: int = 0,
                 log=print) -> dict[str, Any]:
    """Train (or reuse) the evaluator in `run_dir/evaluator`, then R-precision and FID of the
    generated motions, the ground truth and shuffled prompts on the test split."""
    import dataclasses

    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import evaluate_run
    from tcat2m_jax.store.run_dir import load_evaluator_run
    from tcat2m_jax.train.evaluator_loop import train_evaluator

    train_evaluator(cfg, data_dir=data_dir, workdir=run_dir)
    evaluator = load_evaluator_run(run_dir)
    n_test = len(MotionDataset.load(data_dir, cfg.data, "test"))
    batch = min(cfg.eval.batch_size, n_test)
    eval_config = dataclasses.replace(cfg.eval, repeats=QUALITY_REPEATS, batch_size=batch,
                                      diversity_times=min(cfg.eval.diversity_times, batch - 1),
                                      mm_num_texts=0)
    result = evaluate_run(pipe, data_dir, evaluator_run=evaluator, eval_config=eval_config,
                          seed=seed, shuffled_baseline=True, progress=True)
    gen, gt, shuf = result["generation"], result["ground_truth"], result["shuffled_prompts"]
    quality = {
        "split": "test", "candidates": batch, "repeats": QUALITY_REPEATS,
        "evaluator": result["evaluator"],
        "generated": {k: gen[k] for k in ("top1", "top3", "fid", "matching_score")},
        "ground_truth": {k: gt[k] for k in ("top1", "top3", "matching_score", "fid_halves")},
        "shuffled_prompts": {k: shuf[k] for k in ("top1", "top3", "matching_score")},
        "reconstruction": result["reconstruction"], "temporal": result["temporal"],
        "motion_checks": result.get("motion_checks"),
    }
    quality["top3_vs_ground_truth"] = gen["top3"]["mean"] / max(gt["top3"]["mean"], 1e-9)
    for line in quality_lines(quality):
        log(line)
    return quality


def quality_lines(q: dict[str, Any]) -> list[str]:
    """The demo's quality summary, one line per comparison. FID is set beside the
    reconstruction's and the noise floor's, never beside shuffled prompts: FID compares two
    unpaired sets, and rotating the captions of a batch leaves the set of prompts unchanged."""
    from tcat2m_jax.eval.run_eval import motion_check_lines

    def pm(entry):
        return f"{entry['mean']:.3f} +- {entry['conf95']:.3f}"

    g, t, s = q["generated"], q["ground_truth"], q["shuffled_prompts"]
    lines = [
        f"[demo] quality on the synthetic test split (R-precision among {q['candidates']}, "
        f"{q['repeats']} repeats; evaluator {q['evaluator']['weights_sha256']}, self-trained, "
        "not comparable to published numbers):",
        f"[demo]   R-precision top-3: generated {pm(g['top3'])}, ground truth {pm(t['top3'])}, "
        f"shuffled prompts {pm(s['top3'])} (generated / ground truth = "
        f"{q['top3_vs_ground_truth']:.2f})",
        f"[demo]   FID: generated {pm(g['fid'])}, tokenizer reconstruction "
        f"{q['reconstruction']['fid']:.3f}, two halves of the ground truth "
        f"{pm(t['fid_halves'])} (the noise floor)",
    ]
    if q.get("motion_checks"):
        lines += motion_check_lines(q["motion_checks"], prefix="[demo]   ")
    return lines


# ---------------------------------------------------------------------------------------------
# `tcat2m demo`


def cmd_demo(args: argparse.Namespace) -> int:
    from tcat2m_jax.config import load_config

    config = apply_sets(args, load_config(args.config)) if args.set else args.config
    summary = run_demo(args.out, config=config, clips_per_category=args.clips_per_category,
                       seed=args.seed, steps=args.steps,
                       shipped=None if args.shipped == "none" else args.shipped)
    print_json({"out": summary["out"], "samples": summary["samples"],
                "samples_small": summary.get("samples_small"),
                "quality": summary.get("quality"),
                "quality_shipped": summary.get("quality_shipped"),
                "timings": summary["timings"]})
    return 0


def add_demo(sub) -> None:
    """`tcat2m demo`."""
    p = sub.add_parser("demo", help="the main job: synthetic data, tiny training, animations")
    p.add_argument("--out", type=Path, default=Path("runs/demo"),
                   help="folder for the dataset, the run and the samples")
    add_config_flag(p, "preset name or path to a config .py")
    p.add_argument("--clips-per-category", type=positive_int("--clips-per-category"),
                   default=DEMO_CLIPS_PER_CATEGORY,
                   help="synthetic clips per action (12 actions)")
    p.add_argument("--steps", type=positive_int("--steps"), default=DEMO_STEPS,
                   help="training steps of every stage (learning-rate milestones scaled "
                        "with them)")
    p.add_argument("--seed", type=int, default=0, help="seed of the data and the samples")
    p.add_argument("--shipped", default=SHIPPED_MODEL,
                   help="also generate with this model shipped in the package (its SHA-256 "
                        "checked), into OUT/samples_small; 'none': only the demo's own model")
    add_set_flag(p)
    p.set_defaults(func=cmd_demo)
