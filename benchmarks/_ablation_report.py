"""The ablation grid's report, from its JSON alone: aggregates, effects, markdown, plots.

    load_cells(out) -> {cell name: result}          DIR/cells/*.json
    summarise(manifest, cells) -> results            the content of DIR/results.json
    markdown(results) -> str                         DIR/ablations.md
    plot(results, out_dir) -> [Path]                 DIR/plots/<group>.png (Pillow)

Every number of the markdown comes from `results` (itself a pure function of the manifest and the
cell files), so `--report` rewrites the same table without training. Per variant and metric:
mean over the seeds with the Student-t 95% interval (`_seed_stats.seed_summary`). Per
non-reference row of a table: the difference to the reference row with its Welch 95% interval
and quality.py's 1.96 column (`_seed_stats.compare`), and where the paper claims the reference
is better, a verdict: agrees / disagrees / no difference beyond the seed interval (Welch).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from _ablation_cell import METRICS
from _ablation_grid import PAPER, group
from _seed_stats import compare, seed_summary

# The metrics whose differences the effects table lists.
EFFECT_METRICS = ("recon_fid", "mpjpe_mm", "kendalls_tau", "phase_accuracy",
                  "val_mpjpe_peak_late")
NO_DIFF = "no difference beyond the seed interval"


def load_cells(out: Path) -> dict[str, dict[str, Any]]:
    cells = {}
    for path in sorted((Path(out) / "cells").glob("*.json")):
        cells[path.stem] = json.loads(path.read_text())
    return cells


def verdict(diff: dict[str, Any], *, lower_is_better: bool, claimed: bool) -> str:
    """The effect of a row against the reference: with a paper claim (reference better),
    agrees / disagrees / no difference; without one, better / worse / no difference."""
    if diff["difference"] is None:
        return "n/a (not measured)"
    if diff["exceeds_welch_t95"] is None:
        return "n/a (fewer than 2 seeds)"
    if not diff["exceeds_welch_t95"]:
        return NO_DIFF
    row_worse = (diff["difference"] > 0) == lower_is_better
    if claimed:
        return "agrees" if row_worse else "disagrees"
    return "no paper claim; row " + ("worse" if row_worse else "better")


def summarise(manifest: dict[str, Any], cells: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Aggregates over seeds per variant, the effects per table, the wall time."""
    variants = manifest["variants"]
    aggregates = {}
    for v in variants:
        runs = [c for c in cells.values() if c["variant"] == v["name"]]
        aggregates[v["name"]] = {
            "seeds": sorted(c["seed"] for c in runs),
            "diverged": sorted(c["seed"] for c in runs if c["diverged"]),
            "metrics": {m: seed_summary([c["metrics"][m] for c in runs
                                         if c["metrics"].get(m) is not None])
                        for m in METRICS}}
    names = {v["name"] for v in variants}
    tables = []
    for gname in manifest["groups"]:
        g = group(gname)
        effects = []
        for row in g.rows:
            if row == g.reference or row not in names:
                continue
            for m in EFFECT_METRICS:
                d = compare(aggregates[row]["metrics"][m], aggregates[g.reference]["metrics"][m])
                claimed = row in g.claims.get(m, ())
                effects.append({"row": row, "metric": m, **d, "paper_claims_reference_better":
                                claimed, "verdict": verdict(d, lower_is_better=METRICS[m][1],
                                                            claimed=claimed)})
        tables.append({"group": gname, "title": g.title, "reference": g.reference,
                       "rows": [r for r in g.rows if r in names], "effects": effects})
    evaluators = sorted({c["evaluator"].get("weights_sha256", "?") for c in cells.values()})
    wall = {"cells_train_s": sum(c["train_s"] for c in cells.values()),
            "cells_eval_s": sum(c["eval_s"] for c in cells.values()),
            "setup_s": manifest.get("setup_s", {})}
    wall["total_s"] = (wall["cells_train_s"] + wall["cells_eval_s"]
                       + sum(wall["setup_s"].values()))
    return {"manifest": manifest, "num_cells": len(cells),
            "expected_cells": len(variants) * manifest["seeds"], "evaluators": evaluators,
            "aggregates": aggregates, "tables": tables, "wall": wall,
            "cells": {k: cells[k] for k in sorted(cells)}}


def _fmt(s: dict[str, Any]) -> str:
    if s["mean"] is None:
        return "-"
    text = f"{s['mean']:.4g}"
    if s["t95"] is not None:
        text += f" ± {s['t95']:.2g}"
    return text + f" (n={s['n']})"


def _paper(variant: str, metric: str) -> str:
    value = PAPER.get((variant, metric))
    return "-" if value is None else f"{value:g}"


def markdown(results: dict[str, Any]) -> str:
    """The report (see the module docstring); deterministic in `results`."""
    man = results["manifest"]
    titles = {v["name"]: v["title"] for v in man["variants"]}
    size = man["size"]
    wall = results["wall"]
    lines = [
        f"Grid `{size['name']}`: tokenizer of `{size['config']}` + "
        f"{json.dumps(size['base_overrides'])}, {size['vq_steps']} steps, "
        f"{size['clips_per_category']} synthetic clips per action "
        f"(data seed {size['data_seed']}), measured on the `{size['eval_split']}` split; "
        f"{results['num_cells']} of {results['expected_cells']} cells "
        f"({man['seeds']} seeds per variant). No cell trains the transformers: generation "
        "FID is not measured here.", "",
        f"Evaluator (weights sha256): {', '.join(results['evaluators']) or '-'}"
        + (" (MIXED: these cells were measured with different evaluators and do not compare)"
           if len(results["evaluators"]) > 1 else "") + ".", "",
        f"Wall time: cells {wall['cells_train_s'] / 60:.1f} min training + "
        f"{wall['cells_eval_s'] / 60:.1f} min evaluation, setup "
        + (", ".join(f"{k} {v / 60:.1f} min" for k, v in sorted(wall["setup_s"].items()))
           or "-") + f"; total {wall['total_s'] / 60:.1f} min.", "",
        "Values: mean ± Student-t 95% interval over seeds (n = finite seeds). Paper: HumanML3D "
        "numbers quoted in issue 33 (not comparable in scale: another dataset and evaluator; "
        "only the directions compare).", ""]
    cols = ("recon_fid", "mpjpe_mm", "mpjpe_global_mm", "kendalls_tau", "phase_accuracy",
            "val_mpjpe_peak_late")
    for t in results["tables"]:
        lines += [f"### {t['title']}", "",
                  "| variant | " + " | ".join(
                      METRICS[c][0] + (" | paper" if c in ("recon_fid", "kendalls_tau") else "")
                      for c in cols) + " | diverged seeds |",
                  "| --- " * (len(cols) + 4) + "|"]
        for row in t["rows"]:
            agg = results["aggregates"][row]
            cells_ = []
            for c in cols:
                cells_.append(_fmt(agg["metrics"][c]))
                if c in ("recon_fid", "kendalls_tau"):
                    cells_.append(_paper(row, c))
            mark = " (reference)" if row == t["reference"] else ""
            lines.append(f"| {titles[row]}{mark} | " + " | ".join(cells_)
                         + f" | {agg['diverged'] or '-'} |")
        lines += ["", "| row - reference | metric | difference | Welch 95% | beyond 1.96 "
                  "(quality.py)? | paper | verdict |", "| --- " * 7 + "|"]
        for e in t["effects"]:
            d = "-" if e["difference"] is None else f"{e['difference']:+.3g}"
            w = "-" if e["welch_t95"] is None else f"±{e['welch_t95']:.2g}"
            q = "-" if e["exceeds_interval"] is None else ("yes" if e["exceeds_interval"]
                                                           else "no")
            claim = "reference better" if e["paper_claims_reference_better"] else "-"
            lines.append(f"| {titles[e['row']]} | {METRICS[e['metric']][0]} | {d} | {w} | {q} "
                         f"| {claim} | {e['verdict']} |")
        lines.append("")
    contra = [(t["title"], e) for t in results["tables"] for e in t["effects"]
              if e["verdict"] == "disagrees"]
    lines += ["### Where this grid contradicts the paper", ""]
    lines += [f"- {title}: {titles[e['row']]}, {METRICS[e['metric']][0]} "
              f"{e['difference']:+.3g} (Welch ±{e['welch_t95']:.2g}) against the paper's claim "
              "that the reference is better." for title, e in contra] or ["- nowhere beyond "
                                                                           "the seed interval."]
    return "\n".join(lines) + "\n"


# -- plots --------------------------------------------------------------------------------------

PANEL_W, PANEL_H = 360, 240
ML, MR, MT, MB = 58, 12, 28, 60
SEED_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189))


def _axis_range(values: list[float]) -> tuple[float, float]:
    """A value axis spanning `values` with 8% margins (no point or line on the black axes);
    a single value gets a unit span."""
    lo, hi = min(values), max(values)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    pad = 0.08 * (hi - lo)
    return lo - pad, hi + pad


def _panel(draw, x0: int, y0: int, metric: str, rows: list[str], agg: dict[str, Any]) -> None:
    label, lower = METRICS[metric]
    draw.rectangle([x0, y0, x0 + PANEL_W - 1, y0 + PANEL_H - 1], outline=(200, 200, 200))
    draw.text((x0 + ML, y0 + 8), f"{label} ({'lower' if lower else 'higher'} is better)",
              fill=(0, 0, 0))
    values = [v for r in rows for v in agg[r]["metrics"][metric]["values"]]
    bounds = [b for r in rows for s in [agg[r]["metrics"][metric]] if s["t95"] is not None
              for b in (s["mean"] - s["t95"], s["mean"] + s["t95"])]
    if not values:
        draw.text((x0 + ML, y0 + PANEL_H // 2), "no values", fill=(120, 120, 120))
        return
    lo, hi = _axis_range(values + bounds)
    x_l, x_r, y_t, y_b = x0 + ML, x0 + PANEL_W - MR, y0 + MT, y0 + PANEL_H - MB

    def y(v: float) -> float:
        return y_b - (v - lo) / (hi - lo) * (y_b - y_t)

    draw.line([x_l, y_t, x_l, y_b], fill=(0, 0, 0))
    draw.line([x_l, y_b, x_r, y_b], fill=(0, 0, 0))
    for i in range(4):
        v = lo + (hi - lo) * i / 3
        draw.line([x_l - 3, y(v), x_l, y(v)], fill=(0, 0, 0))
        draw.text((x0 + 4, y(v) - 6), f"{v:.3g}", fill=(0, 0, 0))
    step = (x_r - x_l) / max(1, len(rows))
    for i, r in enumerate(rows):
        cx = x_l + step * (i + 0.5)
        s = agg[r]["metrics"][metric]
        for j, (seed, v) in enumerate(zip(agg[r]["seeds"], s["values"], strict=False)):
            colour = SEED_COLOURS[seed % len(SEED_COLOURS)]
            px = cx - 8 + 16 * j / max(1, len(s["values"]) - 1)
            draw.ellipse([px - 3, y(v) - 3, px + 3, y(v) + 3], fill=colour)
        if s["mean"] is not None:
            draw.line([cx - 12, y(s["mean"]), cx + 12, y(s["mean"])], fill=(0, 0, 0), width=2)
            if s["t95"] is not None:
                draw.line([cx, y(s["mean"] - s["t95"]), cx, y(s["mean"] + s["t95"])],
                          fill=(0, 0, 0))
        name = r if len(r) <= 12 else r[:11] + "."
        draw.text((cx - 3 * len(name), y_b + 6 + 12 * (i % 2)), name, fill=(0, 0, 0))


ROW_COLOURS = ((0, 0, 0), (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
               (148, 103, 189), (140, 86, 75))


def mean_curves(results: dict[str, Any], rows: list[str]) -> dict[str, list[tuple[int, float]]]:
    """Per row: the validation MPJPE curve averaged over its seeds, step by step."""
    out = {}
    for r in rows:
        by_step: dict[int, list[float]] = {}
        for c in results["cells"].values():
            if c["variant"] == r:
                for step, v in c["val_curve"]:
                    by_step.setdefault(int(step), []).append(float(v))
        out[r] = [(s, sum(v) / len(v)) for s, v in sorted(by_step.items())]
    return out


def _curves(draw, x0: int, y0: int, w: int, h: int, curves: dict[str, list]) -> None:
    """Mean validation MPJPE against step, one line per row, its name at its end."""
    pts = [p for c in curves.values() for p in c]
    draw.text((x0 + ML, y0 + 8), "val MPJPE (mm, 64-frame windows), mean over seeds",
              fill=(0, 0, 0))
    if not pts:
        return
    s_lo, s_hi = min(p[0] for p in pts), max(p[0] for p in pts)
    v_lo, v_hi = _axis_range([p[1] for p in pts])
    s_hi = max(s_hi, s_lo + 1)
    x_l, x_r, y_t, y_b = x0 + ML, x0 + w - 150, y0 + MT, y0 + h - 30

    def xy(s, v):
        return (x_l + (s - s_lo) / (s_hi - s_lo) * (x_r - x_l),
                y_b - (v - v_lo) / (v_hi - v_lo) * (y_b - y_t))

    draw.line([x_l, y_t, x_l, y_b], fill=(0, 0, 0))
    draw.line([x_l, y_b, x_r, y_b], fill=(0, 0, 0))
    for v in (v_lo, (v_lo + v_hi) / 2, v_hi):
        draw.text((x0 + 4, xy(s_lo, v)[1] - 6), f"{v:.3g}", fill=(0, 0, 0))
    for s in (s_lo, s_hi):
        draw.text((xy(s, v_lo)[0] - 8, y_b + 6), str(s), fill=(0, 0, 0))
    for i, (row, c) in enumerate(curves.items()):
        colour = ROW_COLOURS[i % len(ROW_COLOURS)]
        if len(c) > 1:
            draw.line([xy(s, v) for s, v in c], fill=colour, width=2)
        if c:
            draw.text((x_r + 6, y_t + 14 * i), row, fill=colour)


def plot(results: dict[str, Any], out_dir: Path) -> list[Path]:
    """One PNG per table: a panel per metric, each seed a dot, the mean a bar with its t
    interval; below them the validation curves of its rows."""
    from PIL import Image, ImageDraw

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = ("recon_fid", "mpjpe_mm", "mpjpe_global_mm", "kendalls_tau", "phase_accuracy",
               "val_mpjpe_peak_late")
    cols = 3
    paths = []
    for t in results["tables"]:
        rows = 2
        img = Image.new("RGB", (cols * PANEL_W, (rows + 1) * PANEL_H + 24), (255, 255, 255))
        draw = ImageDraw.Draw(img)
        draw.text((8, 6), f"{t['title']} (reference: {t['reference']}; dots: seeds, bar: mean "
                  "± t95)", fill=(0, 0, 0))
        for k, m in enumerate(metrics):
            _panel(draw, (k % cols) * PANEL_W, 24 + (k // cols) * PANEL_H, m, t["rows"],
                   results["aggregates"])
        _curves(draw, 0, 24 + rows * PANEL_H, cols * PANEL_W, PANEL_H,
                mean_curves(results, t["rows"]))
        path = out_dir / f"{t['group']}.png"
        img.save(path)
        paths.append(path)
    return paths
