"""The R-precision no evaluator can beat on a synthetic split: captions ranked by what they say.

Run: `python benchmarks/caption_ceiling.py --data D --data-seed S --clips-per-category N
[--split test] [--batch-size 32] [--batches 2000] [--seed 0] [--out JSON] [--smoke]`.

A synthetic clip's captions are drawn from templates filled from its attributes (speed, path,
side, count, ...; `data/synth_captions.py`), and many captions leave some out ("a person is
running in a circle" says neither the speed nor which way round). Within a protocol batch of 32
the clips a caption fits equally well cannot be told apart by any evaluator: the best possible
ranking of the batch's motions for caption i orders them by the caption's exact probability
given each clip's attributes (`synth_captions.caption_distribution`), ties in random order.
This measures that ranking's expected top-1 / top-3 (ties counted by their expected share)
over random batches of the split, one random caption of the clip's three each, as the protocol
draws them, beside the ranking by the action category alone. The clips' attributes are drawn
again from the dataset's seed and size (`data.synthetic.regenerate_attributes`, which checks
every clip's captions). `--smoke` (CI): a fresh 12 x 30-clip dataset (36 test clips).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import _common
import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.data.synth_captions import caption_distribution, caption_key
from tcat2m_jax.data.synthetic import (
    CAPTIONS_PER_CLIP,
    regenerate_attributes,
    write_synthetic_dataset,
)

TOP_K = 3


def expected_hits(scores: np.ndarray, k: int) -> np.ndarray:
    """scores [B, B] (row i: every motion's score for caption i, the diagonal the true one)
    -> [B, k]: the probability that the true motion ranks within top-1..k when ties are
    ordered at random: with g scores above it and e others equal to it, (k - g) / (e + 1)
    clipped to [0, 1]."""
    true = np.diag(scores)[:, None]
    above = (scores > true).sum(1)
    ties = (scores == true).sum(1) - 1
    ks = np.arange(1, k + 1)[None]
    return np.clip((ks - above[:, None]) / (ties[:, None] + 1), 0.0, 1.0)


def ceiling(data: Path, split: str, *, data_seed: int, clips_per_category: int,
            batch_size: int, batches: int, seed: int) -> dict:
    ids = (data / f"{split}.txt").read_text().split()
    if len(ids) < batch_size:
        raise SystemExit(f"--data {data}: split {split!r} has {len(ids)} clips, fewer than "
                         f"--batch-size {batch_size}")
    attrs = regenerate_attributes(data, ids, seed=data_seed,
                                  clips_per_category=clips_per_category)
    dists = [caption_distribution(*attrs[i]) for i in ids]
    keys = [[caption_key(line) for line in (data / "texts" / f"{i}.txt").read_text().splitlines()]
            for i in ids]
    cats = np.array([attrs[i][0] for i in ids])
    # like[i, c, j]: the probability of clip i's caption c given clip j's attributes.
    like = np.array([[[d.get(key, 0.0) for d in dists] for key in row] for row in keys])
    if np.any(like[np.arange(len(ids)), :, np.arange(len(ids))] <= 0):
        raise RuntimeError("a clip's own caption has probability 0 under its attributes: "
                           "caption_distribution does not match caption_lines")
    rng = np.random.default_rng(seed)
    best, action = [], []
    for _ in range(batches):
        batch = rng.choice(len(ids), batch_size, replace=False)
        # regenerate_attributes checked that each clip's file holds exactly its drawn lines.
        choice = rng.integers(0, CAPTIONS_PER_CLIP, batch_size)
        scores = like[batch[:, None], choice[:, None], batch[None, :]]          # [B, B]
        best.append(expected_hits(scores, TOP_K).mean(0))
        same = (cats[batch][:, None] == cats[batch][None, :]).astype(float)
        action.append(expected_hits(same, TOP_K).mean(0))
    best, action = np.array(best), np.array(action)

    def stats(x):  # over batches: mean, 95% interval of the mean, and of one batch
        return {f"top{k + 1}": {"mean": float(x[:, k].mean()),
                                "ci95_of_mean": float(1.96 * x[:, k].std() / np.sqrt(len(x))),
                                "batch_sd": float(x[:, k].std())} for k in range(TOP_K)}

    distinct = len({(attrs[i][0], json.dumps(dists[n], sort_keys=True))
                    for n, i in enumerate(ids)})
    return {"split": split, "clips": len(ids), "batch_size": batch_size, "batches": batches,
            "seed": seed, "clips_with_distinct_caption_distributions": distinct,
            "best_possible": stats(best), "action_only": stats(action)}


def main() -> None:
    def extra(p):
        p.add_argument("--data", default=None, help="synthetic dataset directory")
        p.add_argument("--data-seed", type=int, default=None, help="the seed it was written with")
        p.add_argument("--clips-per-category", type=int, default=None)
        p.add_argument("--split", default="test")
        p.add_argument("--batch-size", type=int, default=32)
        p.add_argument("--batches", type=int, default=2000)
        p.add_argument("--seed", type=int, default=0)

    args = _common.parse_args(__doc__.splitlines()[0], extra)
    with tempfile.TemporaryDirectory() as tmp:
        if args.smoke:
            args.data, args.data_seed, args.clips_per_category = Path(tmp) / "data", 3, 30
            write_synthetic_dataset(args.data, clips_per_category=30, seed=3)
            args.batches = 200
        elif None in (args.data, args.data_seed, args.clips_per_category):
            raise SystemExit("caption_ceiling: --data, --data-seed and --clips-per-category are "
                             "required (or --smoke)")
        result = {"benchmark": "caption_ceiling", "smoke": bool(args.smoke),
                  "data": str(args.data), "data_seed": args.data_seed,
                  "clips_per_category": args.clips_per_category,
                  **ceiling(Path(args.data), args.split, data_seed=args.data_seed,
                            clips_per_category=args.clips_per_category,
                            batch_size=args.batch_size, batches=args.batches, seed=args.seed)}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        fs.write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
