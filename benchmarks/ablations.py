"""The paper's ablation tables (3, 4, 5) on the synthetic data: one resumable grid of tokenizers.

Run: `python benchmarks/ablations.py --grid paper --out DIR [--seeds 3] [--groups G,...]
[--cells PATTERN] [--shard i/n] [--evaluator RUN] [--data DIR]`; `--list` prints the cells,
`--report` rewrites DIR/results.json, DIR/ablations.md and DIR/plots/ from the cell files alone,
`--smoke` runs a 2-step tiny grid in a temporary folder (CI), `--remeasure` measures the finished
cells again whose whole test clips were decoded with the KCB on whole clips (training kept).

Cells are config overrides (`_ablation_grid.VARIANTS`: Table 3's components, the TCC of the
paper against that of the released code, Table 4's loss types, cycle lengths and codebook
shapes, the TCC weight) x seeds, each a tokenizer trained at the grid's size and measured with
one evaluator (`_ablation_cell.run_cell`): reconstruction FID and MPJPE, Kendall's tau and phase
accuracy of its latents, its validation MPJPE curve. No cell trains the transformers.

The work folder::

    DIR/grid.json            the grid (size, variants, seeds); a rerun must name the same grid
    DIR/data/                the synthetic split (unless --data)
    DIR/evaluator_run/       the evaluator, trained once for the grid (unless --evaluator)
    DIR/runs/<cell>/         each cell's run directory (checkpoints dropped once it is done)
    DIR/cells/<cell>.json    each finished cell's result, written atomically
    DIR/results.json, DIR/ablations.md, DIR/plots/<table>.png

Resumable: a finished cell (its JSON exists) is never rerun; an unfinished one resumes from its
checkpoints; a killed sweep (even `kill -9`) continues at the first unfinished cell. Processes
(or machines sharing DIR) split the grid with `--shard i/n` or `--cells`; the data and the
evaluator are made by whichever comes first, the others wait for them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import _ablation_grid as grid
import _ablation_report as report
import _common  # noqa: F401 - the benchmarks' malloc settings, before any computation
from _ablation_cell import (
    is_stale,
    recorded_windowed,
    remeasure_cell,
    run_cell,
    write_json_atomic,
)

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="the paper's ablation tables, resumable grid")
    p.add_argument("--grid", choices=sorted(grid.GRIDS), default="paper")
    p.add_argument("--out", default=None, help="work folder (results, cells, runs)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per variant (default 3; "
                   "--smoke 2)")
    p.add_argument("--groups", default=None,
                   help=f"comma-separated tables to run (default all of the grid's): "
                        f"{', '.join(grid.GROUP_NAMES)}")
    p.add_argument("--cells", default=None, help="glob of cell names (comma-separated), e.g. "
                   "'full__*,no_tcc__*'")
    p.add_argument("--shard", default=None, help="i/n: every n-th selected cell from i")
    p.add_argument("--evaluator", default=None, metavar="RUN",
                   help="an evaluator run directory trained on the same data (default: train "
                        "one in DIR/evaluator_run)")
    p.add_argument("--data", default=None, help="an existing synthetic split (default: write "
                   "the grid's in DIR/data)")
    p.add_argument("--vq-steps", type=int, default=None,
                   help="tokenizer steps per cell instead of the grid's (another grid: use "
                        "another --out)")
    p.add_argument("--remeasure", action="store_true",
                   help="measure again the finished cells whose whole test clips were decoded "
                        "otherwise than their config decodes now (the KCB on whole clips, "
                        "before vq.kcb_windowed); training is not rerun")
    p.add_argument("--list", action="store_true", help="print the cells and exit")
    p.add_argument("--report", action="store_true",
                   help="rewrite results.json, ablations.md and plots from DIR's JSON alone")
    p.add_argument("--smoke", action="store_true", help="the 2-step tiny grid (CI)")
    args = p.parse_args(argv)
    if args.smoke:
        args.grid = "smoke"
    if args.seeds is None:
        args.seeds = 2 if args.grid == "smoke" else 3
    return args


def _size(args) -> grid.GridSize:
    size = grid.GRIDS[args.grid]
    if args.groups:
        names = [g.strip() for g in args.groups.split(",") if g.strip()]
        for g in names:
            grid.group(g)  # ValueError naming the known groups
        size = dataclasses.replace(size, groups=tuple(names))
    if args.vq_steps is not None:
        if args.vq_steps < 1:
            raise ValueError(f"--vq-steps: expected >= 1, got {args.vq_steps}")
        size = dataclasses.replace(size, vq_steps=args.vq_steps)
    return size


def manifest_of(size: grid.GridSize, seeds: int) -> dict:
    """The grid's identity (size without its tables, base config) and what it runs."""
    identity = {k: v for k, v in dataclasses.asdict(size).items() if k != "groups"}
    doc = {"size": identity, "seeds": seeds, "groups": list(size.groups),
           "variants": [dataclasses.asdict(v) for v in grid.variants_of(size)],
           "base_config": grid.base_config(size).to_dict()}
    return json.loads(json.dumps(doc))  # as grid.json reads back (tuples as lists)


def cell_sections(config: dict) -> dict:
    """What of a base config a cell depends on: the tokenizer's sections, the evaluator's and
    the evaluation's, read through `Config` (a field added to the schema since takes its
    default). A cell trains and measures a tokenizer only, so a transformer or generation
    setting changed since does not make the folder another grid."""
    from tcat2m_jax.config import Config
    from tcat2m_jax.store.run_dir import EVALUATOR_SECTIONS, STAGE_SECTIONS

    full = json.loads(json.dumps(Config.from_dict(config).to_dict()))
    keep = (*STAGE_SECTIONS["vq"], *EVALUATOR_SECTIONS, "eval")
    return {k: full[k] for k in keep if k in full}


def check_manifest(out: Path, manifest: dict) -> dict:
    """DIR/grid.json: written on the first run; a later run must describe the same grid (same
    size and base config, a variant of the same name with the same overrides); its tables,
    variants and seeds may grow. The base overrides are compared through the base config they
    give (one spelled out that the preset already had is the same grid). Returns the stored
    manifest."""
    path = out / "grid.json"
    if not path.is_file():
        write_json_atomic(path, manifest)
        return manifest
    stored = json.loads(path.read_text())

    def size_of(size):  # its overrides are judged by the base config they give
        return {k: v for k, v in size.items() if k != "base_overrides"}

    for key, read in (("size", size_of), ("base_config", cell_sections)):
        if read(stored[key]) != read(manifest[key]):
            raise SystemExit(f"{path}: this folder holds another grid ({key} differs: stored "
                             f"{json.dumps(read(stored[key]))[:300]}); use another --out")
    known = {v["name"]: v for v in stored["variants"]}
    for v in manifest["variants"]:
        ran = sorted((out / "cells").glob(f"{v['name']}__s*.json"))
        if v["name"] in known and known[v["name"]] != v and ran:
            raise SystemExit(f"{path}: variant {v['name']} was run with {known[v['name']]} "
                             f"({ran[0].name}), now {v}; use another --out")
    groups = [g for g in grid.GROUP_NAMES if g in stored["groups"] or g in manifest["groups"]]
    order = {n: i for i, n in enumerate(grid.VARIANT_NAMES)}
    # a variant none of whose cells ran takes its new definition
    merged = sorted({v["name"]: v for v in (*stored["variants"], *manifest["variants"])}.values(),
                    key=lambda v: order[v["name"]])
    grown = {"groups": groups, "variants": merged,
             "seeds": max(stored["seeds"], manifest["seeds"])}
    if any(stored[k] != v for k, v in grown.items()):
        stored.update(grown)
        write_json_atomic(path, stored)
    return stored


def _record_setup(out: Path, name: str, seconds: float) -> None:
    path = out / "grid.json"
    stored = json.loads(path.read_text())
    stored.setdefault("setup_s", {})[name] = stored.get("setup_s", {}).get(name, 0.0) + seconds
    write_json_atomic(path, stored)


def ensure_data(out: Path, size: grid.GridSize, given: str | None) -> Path:
    """The grid's split: `given`, or DIR/data written once (in a tmp folder, then renamed)."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    if given:
        return Path(given)
    data = out / "data"
    if not (data / "all.txt").is_file():
        t0 = time.perf_counter()
        tmp = Path(tempfile.mkdtemp(prefix=".data.", dir=out))
        write_synthetic_dataset(tmp, clips_per_category=size.clips_per_category,
                                seed=size.data_seed)
        try:
            os.rename(tmp, data)
        except OSError:  # another process renamed its copy first
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            _record_setup(out, "data_s", time.perf_counter() - t0)
    return data


def ensure_evaluator(out: Path, size: grid.GridSize, data: Path, given: str | None,
                     progress: bool):
    """The one evaluator of the grid: `given`, or DIR/evaluator_run trained (or resumed) here;
    when another process is training it, wait for its final."""
    from tcat2m_jax.store.run_dir import load_evaluator_run
    from tcat2m_jax.train.evaluator_loop import train_evaluator
    from tcat2m_jax.train.workdir_lock import WorkdirLockedError

    if given:
        return load_evaluator_run(given)
    run = out / "evaluator_run"
    while True:
        try:
            return load_evaluator_run(run)
        except FileNotFoundError:
            pass
        t0 = time.perf_counter()
        try:
            summary = train_evaluator(grid.base_config(size), data_dir=data, workdir=run,
                                      progress=progress)
        except WorkdirLockedError as e:
            print(f"[ablations] waiting for the evaluator ({e})", file=sys.stderr)
            time.sleep(15)
            continue
        if summary.get("interrupted"):
            raise SystemExit("[ablations] the evaluator's training was interrupted; rerun the "
                             "same command to resume")
        _record_setup(out, "evaluator_s", time.perf_counter() - t0)


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m{seconds % 60:02d}s"


def write_report(out: Path) -> dict:
    """results.json, ablations.md and plots/ from grid.json and cells/*.json."""
    manifest = json.loads((out / "grid.json").read_text())
    results = report.summarise(manifest, report.load_cells(out))
    write_json_atomic(out / "results.json", results)
    text = report.markdown(results)
    tmp = out / ".ablations.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, out / "ablations.md")
    report.plot(results, out / "plots")
    return results


def finished_cell(args, out: Path, size: grid.GridSize, cell: grid.Cell, data: Path, evaluator,
                  where: str) -> None:
    """A finished cell: kept, or with --remeasure measured again when it is stale
    (`_ablation_cell.is_stale`) and its file rewritten atomically. SystemExit when the sweep's
    evaluator is not the one the cell was measured with."""
    import jax

    path = out / "cells" / f"{cell.name}.json"
    result = json.loads(path.read_text())
    cfg = grid.cell_config(size, cell)
    if not is_stale(result, cfg):
        print(f"[ablations] cell {where} {cell.name}: done before, kept", file=sys.stderr)
        return
    if not args.remeasure:
        print(f"[ablations] cell {where} {cell.name}: done before, kept; its whole test clips "
              f"were decoded with kcb_windowed={recorded_windowed(result)}, its config now "
              f"gives {cfg.vq.decodes_windowed} (--remeasure measures it again)", file=sys.stderr)
        return
    work = out / "runs" / cell.name
    try:
        new = remeasure_cell(result, cfg, work, data, evaluator, eval_split=size.eval_split,
                             eval_batch=size.eval_batch)
    except ValueError as e:
        raise SystemExit(f"[ablations] --remeasure {path}: {e}; pass the cell's evaluator "
                         "(--evaluator)") from None
    write_json_atomic(path, new)
    jax.clear_caches()
    m, was = new["metrics"], new["remeasured"]["was_metrics"]
    print(f"[ablations] cell {where} {cell.name}: measured again in {new['eval_s']:.0f} s; "
          f"recon FID {was['recon_fid']} -> {m['recon_fid']}, MPJPE {was['mpjpe_mm']} -> "
          f"{m['mpjpe_mm']}", file=sys.stderr)


def sweep(args, out: Path, size: grid.GridSize, todo: list[grid.Cell]) -> None:
    import gc

    import jax

    from tcat2m_jax.runtime.compile_cache import enable_compilation_cache
    from tcat2m_jax.train.workdir_lock import WorkdirLockedError

    if not jax.config.jax_compilation_cache_dir:
        enable_compilation_cache(out / "xla")
    progress = not args.smoke
    data = ensure_data(out, size, args.data)
    evaluator = ensure_evaluator(out, size, data, args.evaluator, progress)
    done_here: list[float] = []
    for k, cell in enumerate(todo, 1):
        path = out / "cells" / f"{cell.name}.json"
        if path.is_file():
            finished_cell(args, out, size, cell, data, evaluator, f"{k}/{len(todo)}")
            continue
        guess = (f"expected ~{_duration(sum(done_here) / len(done_here))}" if done_here
                 else "no estimate yet")
        print(f"[ablations] cell {k}/{len(todo)} {cell.name}: {size.vq_steps} tokenizer steps, "
              f"{guess}", file=sys.stderr)
        cfg = grid.cell_config(size, cell)
        work = out / "runs" / cell.name
        t0 = time.perf_counter()
        try:
            result = run_cell(cfg, work, data, evaluator, eval_split=size.eval_split,
                              eval_batch=size.eval_batch, progress=progress)
        except WorkdirLockedError as e:  # overlapping --cells / --shard of another process
            print(f"[ablations] cell {k}/{len(todo)} {cell.name}: skipped, {e}", file=sys.stderr)
            continue
        if result is None:
            raise SystemExit(f"[ablations] {cell.name}: interrupted; rerun the same command to "
                             "resume")
        result.update(cell=cell.name, variant=cell.variant, seed=cell.seed,
                      overrides=grid.variant(size, cell.variant).overrides, pid=os.getpid(),
                      finished_unix=time.time())
        write_json_atomic(path, result)
        shutil.rmtree(work / "vq" / "checkpoints", ignore_errors=True)  # final/ stays
        # Each cell compiles programs of its own (other sizes, other losses) that no later cell
        # reuses; a sweep process that kept them all died in its 7th cell of the paper grid with
        # LLVM "Cannot allocate memory" while 22 GiB were free (most likely the kernel's limit
        # of memory maps, vm.max_map_count 65530, filled by compiled code). Drop them.
        jax.clear_caches()
        gc.collect()
        done_here.append(time.perf_counter() - t0)
        left = sum(not (out / "cells" / f"{c.name}.json").is_file() for c in todo[k:])
        m = result["metrics"]
        print(f"[ablations] cell {k}/{len(todo)} {cell.name}: done in "
              f"{_duration(done_here[-1])} (train {result['train_s']:.0f} s, eval "
              f"{result['eval_s']:.0f} s){' DIVERGED' if result['diverged'] else ''}; "
              f"recon FID {m['recon_fid']}, MPJPE {m['mpjpe_mm']}, tau {m['kendalls_tau']}; "
              f"{left} cells left here, ETA "
              f"{_duration(left * sum(done_here) / len(done_here))}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        size = _size(args)
        all_cells = grid.cells(size, args.seeds)
        shard = grid.parse_shard(args.shard) if args.shard else None
        todo = grid.select(all_cells, pattern=args.cells, shard=shard)
    except ValueError as e:
        print(f"ablations.py: {e}", file=sys.stderr)
        return 2
    if args.list:  # with --out: which are done
        for c in todo:
            v = grid.variant(size, c.variant)
            done = args.out and (Path(args.out) / "cells" / f"{c.name}.json").is_file()
            print(f"{c.name}\t{'done' if done else 'todo'}\t{json.dumps(v.overrides)}")
        return 0
    scratch = None
    if args.out is None:
        if not args.smoke:
            print("ablations.py: --out DIR is required (except with --smoke)", file=sys.stderr)
            return 2
        scratch = tempfile.mkdtemp(prefix="tcat2m_ablations_smoke_")
    out = Path(args.out or scratch)
    if args.report:
        if not (out / "grid.json").is_file():
            print(f"ablations.py: --report: no grid in {out} (grid.json missing)",
                  file=sys.stderr)
            return 2
        results = write_report(out)
        print(f"[ablations] report of {results['num_cells']} cells: {out / 'ablations.md'}",
              file=sys.stderr)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    check_manifest(out, manifest_of(size, args.seeds))
    sweep(args, out, size, todo)
    results = write_report(out)
    print(report.markdown(results), file=sys.stderr)
    print(json.dumps({"benchmark": "ablations", "smoke": bool(args.smoke), "out": str(out),
                      "cells": results["num_cells"], "expected_cells": results["expected_cells"],
                      "wall_s_this_process": time.perf_counter() - t0,
                      "wall": results["wall"]}, indent=1))
    if scratch is not None:
        shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
