"""Learning curves of a run directory as PNG plots: `tcat2m plot RUN [--out DIR]`.

    plot_run(run_dir, out_dir=None) -> list[Path]     one `<stage>.png` per trained stage
    curve_panels(records) -> list[(name, steps, values)]

Each stage's `metrics.jsonl` (`train/logging.py`) becomes one picture: a panel per validation
metric (`val/*`: the tokenizer's MPJPE root-aligned and global, L1, perplexity; the
transformers' masked-token loss and accuracy; the evaluator's R-precision), the best-checkpoint
FID when training with an evaluator (`best/*`), and the training loss beside them. Drawn with
Pillow (already a dependency for the GIFs): axes, ticks, the last value written on each panel.
"""

from __future__ import annotations

import math
from pathlib import Path

from tcat2m_jax import fs
from tcat2m_jax.train.logging import read_jsonl

# A stage's log: W/<stage>/metrics.jsonl; the evaluator trains in two phases, each its own log.
STAGES = ("vq", "mask", "res", "length", "evaluator/movement", "evaluator/match")
# Training scalars drawn beside the validation ones (the rest of train/* is diagnostics).
TRAIN_KEYS = ("train/loss", "train/recon", "train/tcc", "train/acc")
PANEL_W, PANEL_H, COLUMNS = 420, 260, 3
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 64, 16, 30, 36


def curve_panels(records: list[dict]) -> list[tuple[str, list[int], list[float]]]:
    """(metric, steps, values) for each validation / best / main training metric present, in
    that order; non-numeric values (a NaN written as a string) are skipped."""
    keys: list[str] = []
    for r in records:
        keys += [k for k in r if k not in keys]
    wanted = sorted(k for k in keys if k.startswith(("val/", "best/")))
    wanted += [k for k in TRAIN_KEYS if k in keys]
    panels = []
    for key in wanted:
        pts = [(int(r["step"]), float(r[key])) for r in records
               if isinstance(r.get(key), int | float) and math.isfinite(float(r[key]))]
        if pts:
            panels.append((key, [p[0] for p in pts], [p[1] for p in pts]))
    return panels


def _ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.2e}"


def _draw_panel(draw, x0: int, y0: int, name: str, steps: list[int], values: list[float],
                font, *, step_range: tuple[int, int]) -> None:
    left, top = x0 + MARGIN_L, y0 + MARGIN_T
    right, bottom = x0 + PANEL_W - MARGIN_R, y0 + PANEL_H - MARGIN_B
    draw.rectangle([left, top, right, bottom], outline=(120, 120, 120))
    draw.text((left, y0 + 8), f"{name}   last {_fmt(values[-1])} @ {steps[-1]}",
              fill=(0, 0, 0), font=font)
    s_lo, s_hi = step_range  # the stage's, so that panels line up
    v_lo, v_hi = min(values), max(values)
    if v_hi == v_lo:
        v_lo, v_hi = v_lo - 0.5 * (abs(v_lo) or 1.0), v_hi + 0.5 * (abs(v_hi) or 1.0)
    s_span = (s_hi - s_lo) or 1

    def xy(s, v):
        return (left + (s - s_lo) / s_span * (right - left),
                bottom - (v - v_lo) / (v_hi - v_lo) * (bottom - top))

    for t in _ticks(v_lo, v_hi):
        _, y = xy(s_lo, t)
        draw.line([left - 4, y, left, y], fill=(120, 120, 120))
        draw.line([left, y, right, y], fill=(235, 235, 235))
        draw.text((x0 + 4, y - 6), _fmt(t), fill=(60, 60, 60), font=font)
    for t in _ticks(s_lo, s_hi):
        x, _ = xy(t, v_lo)
        draw.line([x, bottom, x, bottom + 4], fill=(120, 120, 120))
        draw.text((x - 12, bottom + 8), str(int(t)), fill=(60, 60, 60), font=font)
    pts = [xy(s, v) for s, v in zip(steps, values, strict=True)]
    if len(pts) > 1:
        draw.line(pts, fill=(31, 97, 180), width=2)
    for x, y in pts if len(pts) <= 40 else pts[-1:]:
        draw.ellipse([x - 2.5, y - 2.5, x + 2.5, y + 2.5], fill=(31, 97, 180))


def plot_stage(metrics_path: Path, out_path: Path, *, title: str) -> Path | None:
    """One stage's curves to `out_path` (PNG); None when its log has no numeric metric."""
    from PIL import Image, ImageDraw, ImageFont

    panels = curve_panels(read_jsonl(metrics_path))
    if not panels:
        return None
    rows = -(-len(panels) // COLUMNS)
    image = Image.new("RGB", (COLUMNS * PANEL_W, rows * PANEL_H + 28), "white")
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=12)
    step_range = (min(min(p[1]) for p in panels), max(max(p[1]) for p in panels))
    draw.text((8, 6), title, fill=(0, 0, 0), font=ImageFont.load_default(size=15))
    for i, (name, steps, values) in enumerate(panels):
        _draw_panel(draw, (i % COLUMNS) * PANEL_W, 28 + (i // COLUMNS) * PANEL_H, name, steps,
                    values, font, step_range=step_range)
    with fs.replacing(out_path) as tmp:
        image.save(tmp, format="PNG")
    return out_path


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """`<out_dir>/<stage>.png` (default `RUN/plots/`) for every stage of `run_dir` with a
    `metrics.jsonl`; FileNotFoundError naming the folder when there is none."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    logs = [(s, run_dir / s / "metrics.jsonl") for s in STAGES
            if (run_dir / s / "metrics.jsonl").is_file()]
    if not logs:
        raise FileNotFoundError(f"{run_dir}: no training log (expected <stage>/metrics.jsonl "
                                f"for a stage of {', '.join(STAGES)})")
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    if out.is_symlink():
        raise ValueError(f"--out {out}: a symbolic link; give a real folder")
    written = []
    for stage, path in logs:
        png = plot_stage(path, out / f"{stage.replace('/', '_')}.png",
                         title=f"{run_dir.name}: {stage} ({path})")
        if png is not None:
            written.append(png)
    return written
