"""Where a generated walk loses its rhythm: the gait check per source, on a split's walks and runs.

Run: `python benchmarks/gait_rhythm.py --run RUN --data D [--split val] [--seed 0]
[--set generation.FIELD=VALUE ...] [--out JSON] [--plot PNG] [--smoke]`.

For every walk and run clip of the split (its first caption, its own length, at most 196
frames) it measures four sources against the train split's gait references
(`eval.run_eval.motion_check_references`, the bands `evaluate_run` uses): the ground truth; the
tokenizer's reconstruction (`Pipeline.reconstruct`); the true base layer through the residual
transformer (`Pipeline.residuals_from_base`: the masked transformer's part replaced by the
ground truth's tokens); and generation from the caption. Per source and category: the gait pass
rate and each criterion's, the median and 90th percentile of the stride-period CV (`period_cv`,
how steady the rhythm is), and for the sources with codes the share of base-layer tokens equal
to their predecessor and the longest run of one token (a held token is a held pose). `--plot`
draws d(t) = h_L - h_R of the first runs: ground truth black, reconstruction blue, generated red.
`--smoke` (CI) needs no run: the ground truth of a small fresh synthetic split against itself
replayed alternately slower and faster (the stutter the steadiness criterion exists for).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import _common
import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.eval import gait

CATEGORIES = gait.GAIT_CATEGORIES
MAX_FRAMES = 196


def clips(data: Path, split: str) -> list[dict]:
    """The split's walk and run clips: id, category, first caption, length (multiple of 4)."""
    cats = json.loads((data / "synth_categories.json").read_text())
    out = []
    for i in (data / f"{split}.txt").read_text().split():
        if cats.get(i) not in CATEGORIES:
            continue
        n = min(MAX_FRAMES, len(np.load(data / "new_joints" / f"{i}.npy"))) // 4 * 4
        text = (data / "texts" / f"{i}.txt").read_text().splitlines()[0].split("#")[0]
        out.append({"id": i, "category": cats[i], "text": text, "frames": n})
    return out


def repeats(codes: np.ndarray) -> tuple[float, int]:
    """Base-layer codes [N] (-1 past the length): share equal to their predecessor, longest
    run of one code."""
    c = codes[codes >= 0]
    longest = run = 1
    for a, b in zip(c[:-1], c[1:], strict=True):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    return float(np.mean(c[1:] == c[:-1])), longest


def summarise(references: dict, rows: list[dict]) -> dict:
    """rows: {"id", "category", "joints" [T, J, 3], optional "codes" [N, Q]} of one source.
    Per category: the summary's rates and means, the period CV's median and p90, the base-layer
    repeats, and per clip (`per_clip`, in split order) its id, measures and verdict."""
    checks = gait.MotionChecks(references, fps=20.0)
    out: dict = {}
    for row in rows:
        checks.add(row["category"], row["joints"])
    summary = checks.summary()
    for category in CATEGORIES:
        mine = [r for r in rows if r["category"] == category]
        if not mine:
            continue
        # The measures MotionChecks took of each motion (in the order added), not taken again.
        cvs = np.array([r["measures"]["period_cv"] for r in checks.gait[category]])
        entry = dict(summary[category])
        entry["period_cv_median"] = float(np.nanmedian(cvs))
        entry["period_cv_p90"] = float(np.nanpercentile(cvs, 90))
        if "codes" in mine[0]:
            reps = [repeats(r["codes"][:, 0]) for r in mine]
            entry["base_repeat_share"] = float(np.mean([r[0] for r in reps]))
            entry["base_longest_run_max"] = int(max(r[1] for r in reps))
        entry["per_clip"] = [
            {"id": r["id"], "pass": bool(m["passes"]["pass"]),
             **{k: _finite(m["measures"][k]) for k in ("stride_hz", "stride_m", "period_cv")}}
            for r, m in zip(mine, checks.gait[category], strict=True)]
        out[category] = entry
    return out


def _row(clip: dict, joints: np.ndarray, **extra) -> dict:
    """One `summarise` row: the clip's id and category, its motion `joints [T, J, 3]`, `extra`
    (e.g. `codes [N, Q]`)."""
    return {"id": clip["id"], "category": clip["category"], "joints": joints, **extra}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def plot(path: Path, curves: list[tuple[str, dict[str, np.ndarray]]]) -> None:
    """One row per clip: d(t) of each source (metres, 110 px per metre, 5 px per frame)."""
    from PIL import Image, ImageDraw

    colours = {"ground_truth": (0, 0, 0), "reconstruction": (60, 90, 255),
               "generated": (220, 0, 0)}
    w, h, x = 1000, 150, 5
    img = Image.new("RGB", (w, h * len(curves)), "white")
    draw = ImageDraw.Draw(img)
    for r, (label, sources) in enumerate(curves):
        y0 = r * h + h // 2
        draw.line([(0, y0), (w, y0)], fill=(210, 210, 210))
        for k in range(0, w, 20 * x):  # one grey line per second
            draw.line([(k, r * h), (k, r * h + h)], fill=(235, 235, 235))
        for name, joints in sources.items():
            h_l, h_r = gait.foot_heights(joints)
            d = h_l - h_r
            draw.line([(k * x, y0 - v * 110) for k, v in enumerate(d)], fill=colours[name],
                      width=2)
        draw.text((4, r * h + 2), label, fill=(0, 0, 0))
    draw.text((w - 360, 2), "black: ground truth  blue: reconstruction  red: generated",
              fill=(0, 0, 0))
    img.save(path)


def measure(args) -> dict:
    import jax

    import tcat2m_jax
    from tcat2m_jax.config import DataConfig
    from tcat2m_jax.config.overrides import apply_overrides, parse_set
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.eval.run_eval import motion_check_references

    data = Path(args.data)
    pipe = None if args.smoke else tcat2m_jax.load(args.run)
    data_config = DataConfig() if pipe is None else pipe.config.data
    # The bands `evaluate_run` holds motions to: the train split's clips, from their features.
    references = motion_check_references(MotionDataset.load(data, data_config, "train"),
                                         joints_num=data_config.joints_num)
    rows = clips(data, args.split)
    if not rows:
        raise SystemExit(f"--data {data}: no walk or run clips in split {args.split!r}")
    truth = [np.load(data / "new_joints" / f"{c['id']}.npy")[: c["frames"]] for c in rows]
    if args.smoke:
        sources = {"ground_truth": [_row(c, j) for c, j in zip(rows, truth, strict=True)],
                   "stutter": [_row(c, gait.stuttered(j, fps=20.0))
                               for c, j in zip(rows, truth, strict=True)]}
        return {"split": args.split, "clips": len(rows), "references": _refs(references),
                "sources": {k: summarise(references, v) for k, v in sources.items()}}
    if args.set:
        pipe.config = apply_overrides(pipe.config, [parse_set(x) for x in args.set],
                                      sections=("generation",))
    t = max(c["frames"] for c in rows)
    feats = np.zeros((len(rows), t, pipe.mean.shape[-1]), np.float32)
    for k, c in enumerate(rows):
        feats[k, : c["frames"]] = np.load(data / "new_joint_vecs" / f"{c['id']}.npy")[: c["frames"]]
    frames = np.array([c["frames"] for c in rows])
    texts = [c["text"] for c in rows]
    rec = pipe.reconstruct(feats, frames)
    base = pipe.residuals_from_base(pipe.encode_text(texts), feats, frames,
                                    key=jax.random.key(args.seed))
    gen = pipe.generate(texts, list(frames), seed=args.seed)
    made = {"reconstruction": rec, "true_base": base, "generated": gen}
    sources = {"ground_truth": [_row(c, j) for c, j in zip(rows, truth, strict=True)]}
    for name, motions in made.items():
        sources[name] = [_row(c, motions.motion(k)[1], codes=np.asarray(motions.codes[k]))
                         for k, c in enumerate(rows)]
    if args.plot:
        runs = [k for k, c in enumerate(rows) if c["category"] == "run"][:5]
        plot(Path(args.plot), [(f"{rows[k]['id']}: {rows[k]['text']}",
                                {"ground_truth": truth[k], "reconstruction": rec.motion(k)[1],
                                 "generated": gen.motion(k)[1]}) for k in runs])
    return {"run": str(args.run), "split": args.split, "seed": args.seed, "clips": len(rows),
            "captions": {c["id"]: c["text"] for c in rows},
            "generation": {k: getattr(pipe.config.generation, k)
                           for k in ("steps", "cond_scale", "res_cond_scale", "temperature",
                                     "topk_ratio", "choice_temperature", "decode_order")},
            "references": _refs(references),
            "sources": {k: summarise(references, v) for k, v in sources.items()}}


def _refs(references: dict) -> dict:
    return {c: r.__dict__ for c, r in references["gait"].items()}


def main() -> None:
    def extra(p):
        p.add_argument("--run", default=None, help="run directory (not needed with --smoke)")
        p.add_argument("--data", default=None, help="synthetic dataset directory")
        p.add_argument("--split", default="val")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--set", action="append", default=[], metavar="generation.FIELD=VALUE")
        p.add_argument("--plot", default=None, help="write the d(t) picture (.png)")

    args = _common.parse_args(__doc__.splitlines()[0], extra)
    with tempfile.TemporaryDirectory() as tmp:
        if args.smoke:
            from tcat2m_jax.data.synthetic import write_synthetic_dataset

            args.data = Path(tmp) / "data"
            write_synthetic_dataset(args.data, clips_per_category=10, seed=3,
                                    categories=("walk", "run", "jump"))
        elif args.run is None or args.data is None:
            sys.exit("gait_rhythm: --run and --data are required (or --smoke)")
        result = {"benchmark": "gait_rhythm", "smoke": bool(args.smoke), **measure(args)}
    text = json.dumps(result, indent=2, default=float)
    print(text)
    if args.out:
        fs.write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
