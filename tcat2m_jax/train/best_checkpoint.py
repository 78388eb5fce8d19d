"""Keeping the best transformer checkpoint by an evaluator's FID on the validation split.

    fid_keeper(stage, config, model_def, val_set, val_dataset, workdir, evaluator_run,
               export) -> eval_fn(state, step) -> {"fid", "best_fid", "top1", "top3"}

As the official MoMask trainers keep `net_best_fid.tar`: at every validation the stage's current
parameters generate the validation clips and the evaluator's FID against the ground truth is
computed; when it is the lowest so far, `export(state, W/<stage>/best)` writes the module in the
`final/` format and `W/<stage>/best/best.json` records the step and the FID (read back on
resume, so the best survives restarts). What is generated, as in the anchors' evaluation:
- `mask`: base-layer codes by MaskGIT decoding (config.generation's steps, guidance, top-k),
  decoded with the base layer alone (residual layers are not trained yet);
- `res`: the ground-truth base codes of the clips, residual layers by the current residual
  transformer, decoded with all layers.
Lengths are the clips' own, each clip decoded at its own (`nn.own_length`). FID compares the
embedding distributions of the generated and the ground-truth validation clips
(evaluator-normalised, zero past each length); R-precision (top-1, top-3) matches each clip's
first caption to its generated motion among groups of 32 as the protocol does, so the curve
shows text agreement beside FID.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax import fs
from tcat2m_jax.config import Config
from tcat2m_jax.eval import metrics
from tcat2m_jax.eval.protocol import motion_embeddings_jit
from tcat2m_jax.nn.model_state import merge_model
from tcat2m_jax.nn.own_length import independent_rows, map_at_lengths

BEST_FILE = "best.json"
GROUP = 32  # R-precision among 32 candidates, as the evaluation protocol
_GEN_SEED = 97


def _gt_embeddings(val_dataset, evaluator_run, batch: int) -> np.ndarray:
    from tcat2m_jax.eval.run_eval import to_evaluator_space

    out = []
    for b in val_dataset.iter_batches(batch):
        raw = np.asarray(val_dataset.denormalize(b["motion"]), np.float32)
        x = to_evaluator_space(raw, b["length"], evaluator_run.mean, evaluator_run.std)
        out.append(np.asarray(motion_embeddings_jit(evaluator_run.evaluator, x,
                                                    np.asarray(b["length"], np.int32))))
    return np.concatenate(out)


def _text_embeddings(val_dataset, evaluator_run, max_text_len: int) -> np.ndarray:
    """The evaluator's embedding [M, D] of each val clip's first caption (the one the token
    set's `iter_batches` conditions on)."""
    from tcat2m_jax.eval.protocol import text_embeddings_jit

    tokens = [clip.captions[0].tokens for clip in val_dataset.clips]
    vectorizer = evaluator_run.vectorizer(tokens)
    out = []
    for first in range(0, len(tokens), GROUP):
        words, pos, lens = vectorizer.encode_batch(tokens[first:first + GROUP],
                                                   max_text_len=max_text_len)
        out.append(np.asarray(text_embeddings_jit(evaluator_run.evaluator, words, pos, lens)))
    return np.concatenate(out)


def r_precision_in_groups(texts: np.ndarray, motions: np.ndarray) -> list[float]:
    """Top-1..3 rates of matching text i to motion i among groups of `GROUP` consecutive rows
    (the protocol's batches of 32; a last smaller group is dropped, as the protocol does; a
    split of fewer than 32 clips is one group)."""
    group = min(GROUP, len(texts))
    n = len(texts) // group * group
    counts = sum(metrics.r_precision(texts[i:i + group], motions[i:i + group])
                 for i in range(0, n, group))
    return [float(c) / n for c in counts]


def fid_keeper(stage: str, config: Config, model_def, val_set, val_dataset, workdir: Path,
               evaluator_run, export: Callable[[Any, Path], None]
               ) -> Callable[[Any, int], dict[str, float]]:
    from tcat2m_jax.eval.run_eval import to_evaluator_space
    from tcat2m_jax.ops.sampling import masked_decode, residual_decode
    from tcat2m_jax.store.run_dir import load_vq

    if stage not in ("mask", "res"):
        raise ValueError(f"best checkpoint by FID: stage {stage!r} generates no motion")
    if evaluator_run.evaluator.dim_pose != config.data.feature_dim:
        raise ValueError(f"--evaluator-run {evaluator_run.final_dir}: the evaluator reads "
                         f"{evaluator_run.evaluator.dim_pose}-dim features, the run has "
                         f"{config.data.feature_dim}")
    vq_model, codebooks = load_vq(workdir)
    vq_split = nnx.split(vq_model)
    vq_mean = np.asarray(vq_model.mean[...], np.float32)[None, None]
    vq_std = np.asarray(vq_model.std[...], np.float32)[None, None]
    g, vq = config.generation, config.vq
    bs = config.stage_train(stage).batch_size
    gt = _gt_embeddings(val_dataset, evaluator_run, bs)
    gt_stats = metrics.activation_statistics(gt)

    @jax.jit
    def generate(params, model_state, batch, key):
        model = merge_model(model_def, params, model_state)
        model.eval()
        codes, lengths, cond = batch["codes"], batch["lengths"], batch["cond"]
        if stage == "mask":
            base = masked_decode(key, model.decode_fn(cond), lengths, seq_len=codes.shape[1],
                                 **g.base_kwargs())
            out = jnp.full(codes.shape, -1, jnp.int32).at[..., 0].set(base)
        else:
            out = residual_decode(key, model.decode_fn(cond), jnp.maximum(codes[..., 0], 0),
                                  lengths, num_quantizers=vq.num_quantizers,
                                  num_codes=vq.num_codes, **g.residual_kwargs())
        valid = jnp.arange(codes.shape[1])[None, :, None] < lengths[:, None, None]
        return jnp.where(valid, out, -1)

    @jax.jit
    def decode(codes):
        return nnx.merge(*vq_split).decode_codes(codes, codebooks.codebook)

    batches = list(val_set.iter_batches(bs))
    texts = _text_embeddings(val_dataset, evaluator_run, config.eval.max_text_len)
    unit = config.data.unit_length
    best_path = workdir / stage / "best"
    best = json.loads((best_path / BEST_FILE).read_text()) if (best_path / BEST_FILE).is_file() \
        else None

    def eval_fn(state, step: int) -> dict[str, float]:
        nonlocal best
        embs = []
        for i, b in enumerate(batches):
            codes = np.asarray(generate(state.params, state.model_state, b,
                                        jax.random.key(_GEN_SEED + i)))
            frames = np.asarray(b["lengths"], np.int32) * unit
            feats = map_at_lengths(decode, codes, b["lengths"], ratio=unit,  # each alone
                                   rows_independent=independent_rows(vq))
            x = to_evaluator_space(feats * vq_std + vq_mean, frames, evaluator_run.mean,
                                   evaluator_run.std)
            embs.append(np.asarray(motion_embeddings_jit(evaluator_run.evaluator, x, frames)))
        emb = np.concatenate(embs)
        fid = metrics.frechet_distance(*gt_stats, *metrics.activation_statistics(emb))
        top = r_precision_in_groups(texts, emb)
        if best is None or fid < best["fid"]:
            export(state, best_path)
            best = {"step": int(step), "fid": float(fid),
                    "evaluator": evaluator_run.identity}
            fs.write_text(best_path / BEST_FILE, json.dumps(best, indent=2))
        return {"fid": float(fid), "best_fid": float(best["fid"]), "top1": top[0],
                "top3": top[2]}

    return eval_fn
