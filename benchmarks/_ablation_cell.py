"""One ablation cell: train the tokenizer of a cell's config, measure it, write its result.

    run_cell(cfg, work, data, evaluator, *, eval_split, eval_batch, progress) -> dict
    write_json_atomic(path, doc)       tmp file in the same folder + fsync + os.replace

A cell trains (or resumes, `train_vq` restarts from its newest checkpoint) the tokenizer in
`work`, then evaluates `W/vq/final` on the grid's split with the shared evaluator
(`eval.run_eval.evaluate_tokenizer`: reconstruction FID, R-precision, MPJPE root-aligned and
global, gait checks) and the alignment of its latents (`eval.temporal.tokenizer_alignment`:
Kendall's tau, phase accuracy), and reads the validation MPJPE curve from `W/vq/metrics.jsonl`.
A run that stops on a non-finite loss is a result too (`diverged`, metrics None): rerunning it
would diverge again.

    measure_cell(cfg, work, data, evaluator, *, eval_split, eval_batch) -> dict
    is_stale(result, cfg) -> bool      measured with another whole-clip KCB decoding than now
    remeasure_cell(result, cfg, work, ...) -> dict   the evaluation again, training kept
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any

# The metrics a cell reports, `key -> (label, lower_is_better)`: the table's columns.
METRICS = {
    "recon_fid": ("recon FID", True),
    "recon_top3": ("recon top-3", False),
    "mpjpe_mm": ("MPJPE (mm)", True),
    "mpjpe_global_mm": ("global MPJPE (mm)", True),
    "kendalls_tau": ("Kendall's tau", False),
    "phase_accuracy": ("phase accuracy", False),
    "val_mpjpe_final": ("val MPJPE, last (mm)", True),
    "val_mpjpe_peak_late": ("val MPJPE, peak of 2nd half (mm)", True),
}


def write_json_atomic(path: Path, doc: Any) -> None:
    """`doc` as JSON at `path`, never partly: written to a hidden tmp file beside it, flushed
    to disk, then renamed over `path` (`os.replace` is atomic within a file system)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        text = json.dumps(doc, indent=1, allow_nan=False)
        with open(tmp, "w") as f:
            f.write(text + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _finite(value: Any) -> float | None:
    if isinstance(value, dict):
        value = value.get("mean")
    if value is None or not math.isfinite(float(value)):
        return None
    return float(value)


def val_curve(metrics_path: Path) -> list[list[float]]:
    """[[step, val/mpjpe_mm], ...] of a stage log; a line cut short by a kill is skipped."""
    points = []
    if not metrics_path.is_file():
        return points
    for line in metrics_path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        value = record.get("val/mpjpe_mm")
        if isinstance(value, int | float) and math.isfinite(value):
            points.append([int(record["step"]), float(value)])
    return sorted(points)


def curve_metrics(curve: list[list[float]], num_steps: int) -> dict[str, float | None]:
    """The last validation MPJPE and the highest one in the second half of training (a spike
    after the tokenizer had learned shows here, not in the last value)."""
    late = [v for s, v in curve if s > num_steps / 2]
    return {"val_mpjpe_final": curve[-1][1] if curve else None,
            "val_mpjpe_peak_late": max(late) if late else None}


def _trained(work: Path, num_steps: int) -> bool:
    from tcat2m_jax.store.run_dir import vq_export_step

    try:
        return vq_export_step(work) == num_steps
    except (OSError, ValueError, KeyError):
        return False


def recorded_windowed(result: dict[str, Any]) -> bool:
    """How a finished cell's whole test clips were decoded; cells written before the
    `kcb_windowed` field existed decoded them whole."""
    return bool(result.get("kcb_windowed", False))


def is_stale(result: dict[str, Any], cfg) -> bool:
    """A finished cell measured with another whole-clip decoding than its config gives now; a
    diverged cell has nothing to measure again."""
    if result.get("diverged") is not None:
        return False
    return recorded_windowed(result) != cfg.vq.decodes_windowed


def measure_cell(cfg, work: Path, data: Path, evaluator, *, eval_split: str,
                 eval_batch: int) -> dict[str, Any]:
    """The trained tokenizer `W/vq/final` measured on `eval_split`: `{"metrics": the evaluation
    columns of METRICS, "reconstruction", "motion_checks", "eval_s", "kcb_windowed"}`."""
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import evaluate_tokenizer
    from tcat2m_jax.eval.temporal import tokenizer_alignment
    from tcat2m_jax.store.run_dir import load_vq

    t0 = time.perf_counter()
    model, codebooks = load_vq(work)
    dataset = MotionDataset.load(data, cfg.data, eval_split)
    n = len(dataset) - len(dataset) % eval_batch  # the protocol's whole batches
    eval_config = dataclasses.replace(
        cfg.eval, repeats=1, batch_size=eval_batch, mm_num_texts=0,
        diversity_times=max(1, min(cfg.eval.diversity_times, 3 * eval_batch, n - 1)))
    r = evaluate_tokenizer(model, codebooks.codebook, cfg, data, evaluator_run=evaluator,
                           eval_config=eval_config, split=eval_split, seed=0)
    rec = r["reconstruction"]
    try:
        temporal = tokenizer_alignment(model, dataset)
    except ValueError as e:  # e.g. no category with two clips in a tiny split
        temporal = {"skipped": str(e)}
    checks = r.get("motion_checks") or {}
    return {"metrics": {"recon_fid": _finite(rec.get("fid")),
                        "recon_top3": _finite(rec.get("top3")),
                        "mpjpe_mm": _finite(rec.get("mpjpe_mm")),
                        "mpjpe_global_mm": _finite(rec.get("mpjpe_global_mm")),
                        "kendalls_tau": _finite(temporal.get("kendalls_tau")),
                        "phase_accuracy": _finite(temporal.get("phase_accuracy"))},
            "reconstruction": {k: _finite(v) for k, v in rec.items()},
            "motion_checks": {c: _finite(v.get("pass_rate")) for c, v in checks.items()},
            "eval_s": time.perf_counter() - t0,
            # How the KCB decoded the whole test clips (`vq.kcb_windowed`)
            "kcb_windowed": cfg.vq.decodes_windowed}


def run_cell(cfg, work: Path, data: Path, evaluator, *, eval_split: str, eval_batch: int,
             progress: bool) -> dict[str, Any]:
    """Train and measure one cell (see the module docstring); the result document, or None
    when training was interrupted by a signal (nothing to record: the next sweep resumes)."""
    from tcat2m_jax.train.loop import NonFiniteLossError
    from tcat2m_jax.train.vq_loop import train_vq

    steps = cfg.vq_train.num_steps
    t0 = time.perf_counter()
    diverged = None
    if not _trained(work, steps):
        try:
            summary = train_vq(cfg, data_dir=data, workdir=work, progress=progress)
        except NonFiniteLossError as e:
            diverged = str(e)
        else:
            if summary.get("interrupted"):
                return None
    train_s = time.perf_counter() - t0
    curve = val_curve(work / "vq" / "metrics.jsonl")
    metrics: dict[str, float | None] = dict.fromkeys(METRICS)
    metrics.update(curve_metrics(curve, steps))
    result: dict[str, Any] = {"train_s": train_s, "eval_s": 0.0, "steps": steps,
                              "diverged": diverged, "metrics": metrics, "val_curve": curve,
                              "evaluator": evaluator.identity,
                              "kcb_windowed": cfg.vq.decodes_windowed}
    if diverged is None:
        measured = measure_cell(cfg, work, data, evaluator, eval_split=eval_split,
                                eval_batch=eval_batch)
        metrics.update(measured.pop("metrics"))
        result.update(measured)
    return result


def remeasure_cell(result: dict[str, Any], cfg, work: Path, data: Path, evaluator, *,
                   eval_split: str, eval_batch: int) -> dict[str, Any]:
    """A finished cell's result with its evaluation columns measured again from `W/vq/final`
    as its config decodes now; training fields (train_s, the validation curve and its columns)
    are kept, and `remeasured` records when and how the replaced numbers had been decoded.
    ValueError (before measuring anything) when `evaluator` has other weights than the cell's."""
    def weights(identity):  # the folder may have moved; its weights may not change
        return {k: v for k, v in (identity or {}).items() if k != "path"}

    if weights(result.get("evaluator")) != weights(evaluator.identity):
        raise ValueError(f"{result.get('cell')}: measured with evaluator "
                         f"{result.get('evaluator')}, this sweep has {evaluator.identity}")
    measured = measure_cell(cfg, work, data, evaluator, eval_split=eval_split,
                            eval_batch=eval_batch)
    new = json.loads(json.dumps(result))
    new["metrics"].update(measured.pop("metrics"))
    new.update(measured, evaluator=evaluator.identity)
    new["remeasured"] = {"unix": time.time(),
                         "was_kcb_windowed": recorded_windowed(result),
                         "was_metrics": result["metrics"]}
    return new
