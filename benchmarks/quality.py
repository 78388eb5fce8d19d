"""Generation quality with a self-trained evaluator: a config's quality, and the TCC claim tested.

Run: `python benchmarks/quality.py [--smoke] [--config small] [--seeds 3] [--workdir DIR]
[--set SECTION.FIELD=VALUE ...] [--out FILE] [--markdown FILE]`. Prints one JSON document;
`--markdown` also writes the table.

`--config NAME` (e.g. `small`, the CPU quality config): the benchmark-scale synthetic split
(`--clips-per-category 300`, data seed `--data-seed`: 3600 clips, 360 test), the config's own
evaluator, every stage of the config trained (each in its own process, as its `tcat2m train-*`
command runs it, resuming from the work directory; the wall time of each stage is recorded, 0
when it was already trained), then the test split evaluated with `--repeats` repeats of 32
(R-precision, FID with its noise floor and the reconstruction's, MPJPE root-aligned and global,
foot skating, the gait and jump checks) and, with
`--sweep-sampling`, a grid of sampling settings evaluated on the *validation* split (never the
test split) to choose the config's generation defaults.

Without `--config`, the TCC experiment:

One command, on the synthetic data (`tcat2m data synth`, 12 actions, ground-truth phases):
1. trains one text-motion evaluator (`train.evaluator_loop`, MiniLM input embeddings as word
   vectors) and reports its ground-truth R-precision on the test split (32 candidates);
2. trains the tokenizer, the masked and the residual transformer of the tiny config with TCC
   on (`vq_train.tcc_weight` 0.1) and off (0), same data, same steps, for each seed (the seed
   sets the initialisation, the batches and the sampling keys of every stage);
3. evaluates every run with that one evaluator (`eval.run_eval.evaluate_run`: R-precision,
   FID, MM-Dist, Diversity over `repeats` repeats, reconstruction FID / MPJPE, foot skating,
   Kendall's tau and phase accuracy of the tokenizer's latents on the test split);
4. writes, per metric, mean and 95% interval over seeds for TCC on and off, their difference
   and whether it exceeds the seed-to-seed interval: |diff| > 1.96 sqrt(s_on^2/n + s_off^2/n)
   (sample std over seeds).
Compiled programs go to a persistent XLA cache under the work directory, so the runs after the
first one compile little. `--smoke` shrinks everything (one seed, a few steps, tiny data) to
check the pipeline end to end quickly (no KCB, one residual block, one
transformer layer: compilation is most of its time).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import _common
from _fresh_process import in_fresh_process
from _seed_stats import compare, seed_summary

from tcat2m_jax.config import load_config

ROOT = Path(__file__).resolve().parents[1]
# Table rows: (label, where in a run's result, lower_is_better)
METRICS = (
    ("FID", ("generation", "fid"), True),
    ("R-precision top-1", ("generation", "top1"), False),
    ("R-precision top-3", ("generation", "top3"), False),
    ("MM-Dist", ("generation", "matching_score"), True),
    ("Diversity", ("generation", "diversity"), None),
    ("Foot skating ratio", ("generation", "foot_skating_ratio"), True),
    ("Reconstruction FID", ("reconstruction", "fid"), True),
    ("Reconstruction MPJPE (mm)", ("reconstruction", "mpjpe_mm"), True),
    ("Kendall's tau (latents)", ("temporal", "kendalls_tau"), False),
    ("Phase accuracy (latents)", ("temporal", "phase_accuracy"), False),
)


def sizes(smoke: bool, args: argparse.Namespace) -> dict[str, Any]:
    if smoke:
        return dict(clips=6, vq_steps=2, stage_steps=2, movement_steps=2, evaluator_steps=2,
                    repeats=1, batch=8, diversity=5, seeds=[0], kcb=False)
    return dict(kcb=True, clips=args.clips_per_category or 30, vq_steps=args.vq_steps,
                stage_steps=args.stage_steps, movement_steps=args.movement_steps,
                evaluator_steps=args.evaluator_steps, repeats=args.repeats, batch=32,
                diversity=args.diversity_times, seeds=list(range(args.seeds)))


def base_config(s: dict[str, Any]):
    """The tiny config (configs/tiny.py) at the experiment's sizes; evaluator sizes explicit."""
    cfg = load_config(str(ROOT / "configs" / "tiny.py"))
    every = {"log_every": 25, "checkpoint_every": 10_000, "eval_every": 10_000}
    if not s["kcb"]:  # --smoke: the smallest graphs, which compile fastest
        cfg = cfg.replace(vq={"use_kcb": False, "depth": 1},
                          transformer={"num_layers": 1})
    return cfg.replace(
        vq_train={"num_steps": s["vq_steps"], **every},
        transformer_train={"num_steps": s["stage_steps"], **every},
        evaluator={"dim_text_hidden": 128, "dim_motion_hidden": 128,
                   "dim_movement_enc_hidden": 128, "dim_movement_latent": 128,
                   "dim_coemb_hidden": 128, "movement_steps": s["movement_steps"],
                   "num_steps": s["evaluator_steps"], "learning_rate": 1e-3,
                   "batch_size": min(32, s["batch"] * 4), **every},
        eval={"repeats": s["repeats"], "batch_size": s["batch"],
              "diversity_times": s["diversity"], "mm_num_texts": 0})


def run_config(base, *, seed: int, tcc: bool):
    return base.replace(vq_train={"seed": seed, "tcc_weight": 0.1 if tcc else 0.0},
                        transformer_train={"seed": seed})


def train_run(config, data: Path, workdir: Path) -> float:
    from tcat2m_jax.train.transformer_loop import train_mask, train_res
    from tcat2m_jax.train.vq_loop import train_vq

    t0 = time.perf_counter()
    for fn in (train_vq, train_mask, train_res):
        fn(config, data_dir=data, workdir=workdir, progress=False)
    return time.perf_counter() - t0


def _get(result: dict, path: tuple[str, str]) -> float:
    section, name = path
    value = result.get(section, {}).get(name)
    if isinstance(value, dict):
        value = value["mean"]
    return float("nan") if value is None else float(value)


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per metric: mean, 95% interval over seeds, for TCC on / off; their difference and
    whether it exceeds 1.96 sqrt(s_on^2 / n_on + s_off^2 / n_off) (`_seed_stats.compare`)."""
    rows = []
    for label, path, lower in METRICS:
        row: dict[str, Any] = {"metric": label, "lower_is_better": lower}
        stats = {}
        for arm in ("on", "off"):
            stats[arm] = s = seed_summary([_get(r["result"], path) for r in runs
                                           if r["tcc"] == arm])
            row[arm] = {"mean": float("nan") if s["mean"] is None else s["mean"],
                        "conf95": s["conf95"], "values": s["values"]}
        c = compare(stats["on"], stats["off"])
        row["difference"] = float("nan") if c["difference"] is None else c["difference"]
        row["interval_of_difference"] = c["interval_of_difference"]
        row["exceeds_interval"] = c["exceeds_interval"]
        rows.append(row)
    return rows


def markdown(rows: list[dict[str, Any]], evaluator: dict[str, Any], s: dict[str, Any],
             command: str) -> str:
    def fmt(entry):
        c = entry["conf95"]
        return f"{entry['mean']:.4g}" + ("" if c is None else f" ± {c:.2g}")

    lines = [f"Command: `{command}`", "",
             f"Seeds {s['seeds']}, {s['clips']} clips per action, tokenizer {s['vq_steps']} "
             f"steps, transformers {s['stage_steps']} steps each, {s['repeats']} protocol "
             f"repeats, R-precision among {s['batch']}.", "",
             f"Evaluator: {evaluator['identity']['path']} (weights "
             f"{evaluator['identity']['weights_sha256']}); its ground-truth R-precision top-3 "
             f"on the test split: {evaluator['gt_top3']:.3f} (top-1 {evaluator['gt_top1']:.3f})."
             , "",
             "| metric | TCC on | TCC off | on - off | difference beyond seed interval? |",
             "| --- | --- | --- | --- | --- |"]
    for r in rows:
        bound = r["interval_of_difference"]
        verdict = "n/a (1 seed)" if bound is None else (
            f"{'yes' if r['exceeds_interval'] else 'no'} (±{bound:.2g})")
        lines.append(f"| {r['metric']} | {fmt(r['on'])} | {fmt(r['off'])} | "
                     f"{r['difference']:+.3g} | {verdict} |")
    return "\n".join(lines) + "\n"


# The sampling grid of --sweep-sampling, each entry generation settings changed from the config's.
SAMPLING_GRID = (
    {},
    {"cond_scale": 2.0}, {"cond_scale": 6.0},
    {"res_cond_scale": 2.0},
    {"temperature": 0.5},
    {"steps": 18},
    {"topk_ratio": 0.5},
    {"gumbel_sample": False},
)


def _timed_stage(fn, *args, **kwargs) -> float:
    t0 = time.perf_counter()
    fn(*args, **kwargs)
    return time.perf_counter() - t0


class StageTimes:
    """Wall seconds of each stage, kept in `path` (JSON) across resumed invocations: a stage
    that resumes adds its time to what the earlier invocations spent on it, one already done
    adds nothing."""

    def __init__(self, path: Path):
        import json

        self.path = path
        self.seconds: dict[str, float] = (json.loads(path.read_text()) if path.is_file()
                                          else {})

    def run(self, name: str, fn, *args, **kwargs) -> None:
        import json

        self.seconds[name] = self.seconds.get(name, 0.0) + _timed_stage(fn, *args, **kwargs)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.seconds, indent=1))
        tmp.replace(self.path)


def tokenizer_curve(cfg, run: Path, data: Path, evaluator, eval_config) -> list[dict]:
    """Every kept tokenizer checkpoint (`W/vq/checkpoints/<step>`) measured on the validation
    split with the evaluator: reconstruction top-1/3, FID, MPJPE root-aligned and global,
    gait and jump checks (the tokenizer's ceiling along its learning curve)."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import evaluate_tokenizer, motion_check_references
    from tcat2m_jax.nn.build import build_tokenizer
    from tcat2m_jax.nn.model_state import merge_model
    from tcat2m_jax.train.checkpoint import Checkpointer
    from tcat2m_jax.train.vq_step import init_vq_state

    model_def, like = init_vq_state(build_tokenizer(cfg), cfg)
    references = motion_check_references(  # the same bands for every checkpoint
        MotionDataset.load(data, cfg.data, "train"), joints_num=cfg.data.joints_num)
    rows = []
    with Checkpointer(run / "vq" / "checkpoints", keep=10_000, async_save=False) as ckpt:
        for step in sorted(ckpt.all_steps()):
            state, _ = ckpt.restore(step, like)
            model = merge_model(model_def, state.params, state.model_state)
            model.eval()
            r = evaluate_tokenizer(model, state.extras["codebooks"].codebook, cfg, data,
                                   evaluator_run=evaluator, eval_config=eval_config,
                                   split="val", references=references)
            rec, checks = r["reconstruction"], r["motion_checks"] or {}
            rows.append({"step": int(step), **rec,
                         "checks": {c: v["pass_rate"] for c, v in checks.items()}})
            print(f"[quality] tokenizer step {step}: top3 {rec['top3']:.3f} FID "
                  f"{rec['fid']:.3f} MPJPE {rec['mpjpe_mm']:.1f} / global "
                  f"{rec['mpjpe_global_mm']:.1f} mm", file=sys.stderr)
    return rows


def _summary_row(result: dict) -> dict:
    """The numbers of one evaluation that the config report tabulates."""
    gen, gt, rec = result["generation"], result["ground_truth"], result["reconstruction"]
    return {"generation": {k: gen[k] for k in ("top1", "top3", "fid", "matching_score",
                                               "diversity", "foot_skating_ratio") if k in gen},
            "ground_truth": {k: gt[k] for k in ("top1", "top3", "matching_score",
                                                "foot_skating_ratio", "fid_halves") if k in gt},
            "reconstruction": rec, "motion_checks": result.get("motion_checks")}


def config_quality(args: argparse.Namespace) -> None:
    """`--config NAME`: train every stage of the config on the benchmark split, evaluate it."""
    import dataclasses
    import json

    import jax

    from tcat2m_jax.config.overrides import apply_overrides, parse_set
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.eval.run_eval import evaluate_run, format_report
    from tcat2m_jax.pipeline import load
    from tcat2m_jax.runtime.compile_cache import enable_compilation_cache
    from tcat2m_jax.store.run_dir import load_evaluator_run
    from tcat2m_jax.train.evaluator_loop import train_evaluator
    from tcat2m_jax.train.transformer_loop import train_length, train_mask, train_res
    from tcat2m_jax.train.vq_loop import train_vq

    smoke = args.smoke
    cfg = load_config(args.config)
    clips, repeats, batch = args.clips_per_category or 300, args.repeats, 32
    if smoke:  # the pipeline end to end in seconds of training
        cfg = base_config(sizes(True, args)).replace(name=cfg.name)
        clips, repeats, batch = 6, 1, 8
    try:
        cfg = apply_overrides(cfg, [parse_set(text) for text in args.set])
    except ValueError as e:
        sys.exit(f"quality.py: {e}")
    root = Path(args.workdir or f"/tmp/tcat2m_quality_{cfg.name}")
    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache(root / "xla")
    data, ev_dir, run = root / "data", root / "evaluator_run", root / "run"
    root.mkdir(parents=True, exist_ok=True)
    times = StageTimes(root / "timings.json")
    if not (data / "all.txt").is_file():
        times.run("data_s", write_synthetic_dataset, data, clips_per_category=clips,
                  seed=args.data_seed)
    # Each stage in its own process, as `tcat2m train-*` runs it (`in_fresh_process`).
    times.run("evaluator_s", in_fresh_process, train_evaluator, cfg, data_dir=data,
              workdir=ev_dir, progress=not smoke)
    for name, fn in (("vq", train_vq), ("mask", train_mask), ("res", train_res),
                     ("length", train_length)):
        kwargs = {"evaluator_run": ev_dir} if name in ("mask", "res") else {}
        times.run(f"{name}_s", in_fresh_process, fn, cfg, data_dir=data, workdir=run,
                  progress=not smoke, **kwargs)
    evaluator = load_evaluator_run(ev_dir)
    pipe = load(run)
    eval_config = dataclasses.replace(cfg.eval, repeats=repeats, batch_size=batch,
                                      diversity_times=min(cfg.eval.diversity_times, batch * 3),
                                      mm_num_texts=0)
    t0 = time.perf_counter()
    test = evaluate_run(pipe, data, evaluator_run=evaluator, eval_config=eval_config,
                        seed=args.eval_seed, shuffled_baseline=True, progress=not smoke,
                        true_base=True)
    timings = {**times.seconds, "eval_s": time.perf_counter() - t0}
    curve = tokenizer_curve(pipe.config, run, data, evaluator,
                            dataclasses.replace(eval_config, repeats=1))
    print(format_report(test), file=sys.stderr)
    sweep = []
    if args.sweep_sampling:
        val_config = dataclasses.replace(eval_config, repeats=max(1, repeats // 2))
        base = pipe.config
        for changes in (SAMPLING_GRID[:2] if smoke else SAMPLING_GRID):
            pipe.config = base.replace(generation=changes) if changes else base
            r = evaluate_run(pipe, data, evaluator_run=evaluator, eval_config=val_config,
                             split="val", seed=args.eval_seed)
            checks = {c: v["pass_rate"] for c, v in
                      (r.get("motion_checks") or {}).get("generated", {}).items()}
            sweep.append({"generation": changes, "top3": r["generation"]["top3"],
                          "fid": r["generation"]["fid"],
                          "matching_score": r["generation"]["matching_score"],
                          "checks": checks})
            print(f"[quality] val sampling {changes or 'config'}: top3 "
                  f"{r['generation']['top3']['mean']:.3f} FID {r['generation']['fid']['mean']:.3f}"
                  f" checks {checks}", file=sys.stderr)
        pipe.config = base
    doc = {"case": "config_quality", "config": cfg.name, "overrides": args.set,
           "data": str(data), "clips_per_category": clips, "data_seed": args.data_seed,
           "eval_seed": args.eval_seed,
           "repeats": repeats, "candidates": batch, "timings": timings,
           "evaluator": evaluator.identity, "test": _summary_row(test),
           "shuffled_prompts": {k: test["shuffled_prompts"][k]
                                for k in ("top1", "top3", "matching_score")},
           "true_base": {k: test["true_base"][k] for k in ("top1", "top3", "fid",
                                                            "matching_score",
                                                            "foot_skating_ratio")},
           "sampling_sweep_val": sweep, "tokenizer_curve_val": curve,
           "best": {s: json.loads((run / s / "best" / "best.json").read_text())
                    for s in ("mask", "res") if (run / s / "best" / "best.json").is_file()}}
    _common.emit("quality", args, [doc])
    if smoke and args.workdir is None:
        shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    def extra(p):
        p.add_argument("--workdir", default=None,
                       help="resume from / keep the runs here (default: /tmp/tcat2m_quality for "
                            "a full run; a new temporary folder, removed after, for --smoke)")
        p.add_argument("--seeds", type=int, default=3)
        p.add_argument("--clips-per-category", type=int, default=None,
                       help="synthetic clips per action (default 30; --config: 300)")
        p.add_argument("--vq-steps", type=int, default=300)
        p.add_argument("--stage-steps", type=int, default=250)
        p.add_argument("--movement-steps", type=int, default=300)
        p.add_argument("--evaluator-steps", type=int, default=800)
        p.add_argument("--diversity-times", type=int, default=30)
        p.add_argument("--markdown", default=None, help="write the table to this file")
        p.add_argument("--config", default=None,
                       help="train and evaluate this config (e.g. small) instead of the TCC "
                            "experiment (see the module docstring)")
        p.add_argument("--data-seed", type=int, default=29, help="--config: the data's seed")
        p.add_argument("--eval-seed", type=int, default=0, help="--config: evaluation seed")
        p.add_argument("--sweep-sampling", action="store_true",
                       help="--config: also evaluate a grid of sampling settings on val")
        p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                       help="--config: override a field of the config, as `tcat2m train-*` "
                            "--set does (repeatable; e.g. vq_train.seed=1)")

    args = _common.parse_args("TCC on/off quality experiment", extra)
    if args.config is not None:
        config_quality(args)
        return
    if args.set:
        sys.exit("quality.py: --set needs --config (the TCC experiment sets its own sizes)")
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.eval.run_eval import evaluate_run
    from tcat2m_jax.pipeline import load
    from tcat2m_jax.runtime.compile_cache import enable_compilation_cache
    from tcat2m_jax.store.run_dir import load_evaluator_run
    from tcat2m_jax.train.evaluator_loop import train_evaluator

    s = sizes(args.smoke, args)
    scratch = None
    if args.workdir is None and args.smoke:  # never resume a smoke run written by older code
        scratch = tempfile.mkdtemp(prefix="tcat2m_quality_smoke_")
    workdir = scratch or args.workdir or "/tmp/tcat2m_quality"
    root = Path(workdir) / ("smoke" if args.smoke else "full")
    import jax

    if not jax.config.jax_compilation_cache_dir:  # one the environment set (./run.sh test) stays
        enable_compilation_cache(root / "xla")
    t_start = time.perf_counter()
    data = root / "data"
    if not (data / "all.txt").is_file():
        write_synthetic_dataset(data, clips_per_category=s["clips"], seed=0)
    base = base_config(s)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    train_evaluator(base, data_dir=data, workdir=root / "evaluator_run", progress=False)
    timings["evaluator_s"] = time.perf_counter() - t0
    evaluator = load_evaluator_run(root / "evaluator_run")

    runs = []
    for seed in s["seeds"]:
        for tcc in (True, False):
            name = f"tcc_{'on' if tcc else 'off'}_seed{seed}"
            config = run_config(base, seed=seed, tcc=tcc)
            train_s = train_run(config, data, root / name)
            t0 = time.perf_counter()
            result = evaluate_run(load(root / name), data, evaluator_run=evaluator,
                                  eval_config=config.eval, seed=seed)
            runs.append({"name": name, "tcc": "on" if tcc else "off", "seed": seed,
                         "train_s": train_s, "eval_s": time.perf_counter() - t0,
                         "result": {k: result[k] for k in ("generation", "ground_truth",
                                                           "reconstruction", "temporal")}})
            print(f"[quality] {name}: train {train_s:.0f} s, FID "
                  f"{_get(result, ('generation', 'fid')):.3f}", file=sys.stderr)
    gt = runs[0]["result"]["ground_truth"]
    ev = {"identity": evaluator.identity, "gt_top1": gt["top1"]["mean"],
          "gt_top3": gt["top3"]["mean"]}
    rows = summarise(runs)
    timings["total_s"] = time.perf_counter() - t_start
    command = "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    table = markdown(rows, ev, s, command)
    if args.markdown:
        Path(args.markdown).write_text(table)
    print(table, file=sys.stderr)
    _common.emit("quality", args, [{"case": "tcc_experiment", "sizes": s, "rows": rows,
                                    "evaluator": ev, "runs": runs, "timings": timings}])
    if scratch is not None:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
