"""`tcat2m eval`: the standard evaluation of a trained run (docs/design.md section 7).

    evaluate_run(pipe, data_dir, *, evaluator, word_vectorizer, eval_config, split="test",
                 seed=0) -> dict   (pipe: a loaded `Pipeline`, `tcat2m_jax.load(run_dir)`)
    evaluate_generator(generate_fn, dataset, evaluator, *, word_vectorizer, mean, std, key,
                       eval_config, ...) -> dict   (the same for any generator of raw features)
    reconstruction_metrics(reconstruct_fn, dataset, evaluator, ...) -> dict
    evaluate_tokenizer(vq_model, codebook, config, data_dir, *, evaluator_run, ...) -> dict
    resolve_evaluator(evaluator, *, dim_pose) -> T2MEvaluator   (a module or a checkpoint path)
    find_evaluator_stats(stats_dir, dataset) -> (mean_path, std_path)

What is measured, as in the official MoMask `eval_t2m_trans_res.py` / `utils/eval_t2m.py`
(used by TCA-T2M): the split in batches of `batch_size` (drop_last), per repeat R-precision
top-1/2/3, MM-Dist, FID, Diversity and MultiModality of the generated motions and the same
(except FID) for the ground truth (`protocol.embedding_metrics`), over `repeats` repeats as
mean and 95% interval (`protocol.aggregate`). Besides: the tokenizer's reconstruction of the
ground truth (FID, R-precision, MM-Dist, MPJPE in mm over each clip's valid frames, root-aligned
per pose as the official `calculate_mpjpe` and global, with the root trajectory) and the
foot-skating ratio of the generated motions (`physics.foot_skating_ratio`, toes of the skeleton).

Evaluator inputs: motions in raw features are normalised with the *evaluator's* mean/std
(not the dataset's) and zero past each length, as the official evaluation loader pads;
captions become GloVe vectors + POS one-hots of their dataset tokens (`WordVectorizer`).
Each repeat shuffles the split afresh (as the official loader does) and draws its own caption
per clip, so the R-precision batches are new clips every repeat.

The evaluator is the official one (`finest.tar` + its stats + GloVe), or one trained on the
user's data by `tcat2m train-evaluator` (`evaluator_run=`, `store.run_dir.load_evaluator_run`).
The report names it (`result["evaluator"]`: path and SHA-256 of its weights): two reports are
comparable only when they name the same evaluator, and numbers of a self-trained evaluator are
never comparable to published ones. Protocol sizes are checked against the split before any work
(`check_protocol`). Besides the protocol: `temporal` (Kendall's tau and, on synthetic data,
the phase accuracy of the tokenizer's latents, `eval.temporal`) and, on request,
`shuffled_prompts` (the generation metrics with each batch's captions rotated by one: what
R-precision and MM-Dist look like when the text is ignored; its FID differs from the
generated one by sampling noise only, since the set of prompts is the same), the noise floor
of FID (`ground_truth.fid_halves`) and the gait and jump checks (`motion_checks`,
`eval.gait`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax import fs
from tcat2m_jax.config import Config, EvalConfig
from tcat2m_jax.data.word_vectors import WordVectorizer
from tcat2m_jax.eval import metrics, protocol
from tcat2m_jax.eval.gait import (
    FEET,
    GAIT_CATEGORIES,
    JUMP_CATEGORIES,
    MotionChecks,
    category_references,
)
from tcat2m_jax.eval.physics import foot_skating_ratio
from tcat2m_jax.motion import recover_from_ric
from tcat2m_jax.nn.evaluator import T2MEvaluator
from tcat2m_jax.nn.own_length import independent_rows, map_at_lengths

# generate_fn(key, batch) -> (raw features [B, T, F] (dataset units, not normalised), lengths [B])
RawGenerateFn = Callable[[jax.Array, Mapping[str, Any]], tuple[Any, Any]]

# Toe joints (physics.py): HumanML3D 10, 11; KIT-ML 20, 15.
FOOT_JOINTS = {22: (10, 11), 21: (20, 15)}
_STATS_NAMES = {"humanml3d": "eval_t2m", "kit": "eval_kit"}
CHECKED_CATEGORIES = (*GAIT_CATEGORIES, *JUMP_CATEGORIES)
_CAPTION_SEED_STREAM = 7  # fold-in of a repeat's key that picks its captions
_ORDER_STREAM = 8  # fold-in of a repeat's key that shuffles the split
_HALVES_STREAM = 9  # fold-in of a repeat's key that splits the ground truth in two halves
NOT_COMPARABLE = ("numbers of a self-trained evaluator: comparable only to reports naming the "
                  "same evaluator (path and weights_sha256), never to published ones")


# ---------------------------------------------------------------------------------------------
# inputs


def find_evaluator_stats(stats_dir: str | Path, dataset: str = "humanml3d"
                         ) -> tuple[Path, Path]:
    """(mean, std) .npy paths in `stats_dir`: `eval_t2m_{mean,std}.npy` (KIT `eval_kit_*`), or
    the evaluator's own `meta/{mean,std}.npy` / `{mean,std}.npy`."""
    stats_dir = Path(stats_dir)
    if not stats_dir.is_dir():
        raise FileNotFoundError(f"evaluator stats directory not found: {stats_dir}")
    prefix = _STATS_NAMES.get(dataset, "eval_t2m")
    candidates = [(f"{prefix}_mean.npy", f"{prefix}_std.npy"), ("meta/mean.npy", "meta/std.npy"),
                  ("mean.npy", "std.npy")]
    for mean, std in candidates:
        if (stats_dir / mean).is_file() and (stats_dir / std).is_file():
            return stats_dir / mean, stats_dir / std
    raise FileNotFoundError(f"evaluator stats directory {stats_dir}: none of "
                            f"{[m for m, _ in candidates]} (with the matching std file) found")


def _evaluator_sizes(state: Mapping[str, np.ndarray], source: str) -> dict[str, int]:
    """T2MEvaluator sizes from the shapes of an official-layout state (any size)."""
    def shape(name):
        if name not in state:
            raise KeyError(f"{source}: missing key {name!r}; expected a T2M evaluator "
                           "checkpoint (movement_encoder., text_encoder., motion_encoder.)")
        return np.shape(state[name])

    enc_hidden, pose, _ = shape("movement_encoder.main.0.weight")
    return dict(dim_pose=pose + 4, dim_movement_enc_hidden=enc_hidden,
                dim_movement_latent=shape("movement_encoder.main.3.weight")[0],
                dim_motion_hidden=shape("motion_encoder.gru.weight_hh_l0")[1],
                dim_coemb_hidden=shape("motion_encoder.output_net.3.weight")[0],
                dim_text_hidden=shape("text_encoder.gru.weight_hh_l0")[1],
                dim_word=shape("text_encoder.pos_emb.weight")[0],
                dim_pos_ohot=shape("text_encoder.pos_emb.weight")[1])


def resolve_evaluator(evaluator: T2MEvaluator | str | Path, *, dim_pose: int) -> T2MEvaluator:
    """A `T2MEvaluator`: given, or read from `finest.tar` / `.npz` (sizes from its shapes).
    Raises when its motion width is not `dim_pose`."""
    from tcat2m_jax.official.evaluator import import_evaluator, read_evaluator_checkpoint

    if isinstance(evaluator, str | Path):
        path = Path(evaluator)
        if not path.is_file():
            raise FileNotFoundError(f"evaluator checkpoint not found: {path} (the T2M "
                                    "evaluator's text_mot_match/model/finest.tar, or an .npz "
                                    "of its three state_dicts)")
        state = read_evaluator_checkpoint(path)
        sizes = _evaluator_sizes(state, str(path))
        module = nnx.eval_shape(lambda: T2MEvaluator(**sizes, rngs=nnx.Rngs(0)))
        evaluator = import_evaluator(module, state)
        source = str(path)
    elif isinstance(evaluator, T2MEvaluator):
        source = "evaluator"
    else:
        raise TypeError(f"evaluator: expected a T2MEvaluator or a checkpoint path, got "
                        f"{type(evaluator).__name__}")
    if evaluator.dim_pose != dim_pose:
        raise ValueError(f"{source}: the evaluator reads {evaluator.dim_pose}-dim motion "
                         f"features, the run's dataset has {dim_pose} (HumanML3D 263, KIT 251)")
    return evaluator


def _check_vectorizer(word_vectorizer: Any, evaluator: T2MEvaluator) -> WordVectorizer:
    if not isinstance(word_vectorizer, WordVectorizer):
        raise TypeError(f"word_vectorizer: expected a WordVectorizer (GloVe vectors, "
                        f"`WordVectorizer.from_dir(glove_dir)`), got "
                        f"{type(word_vectorizer).__name__}")
    word = evaluator.text_encoder.word_size
    if word_vectorizer.dim != word:
        raise ValueError(f"word_vectorizer: {word_vectorizer.dim}-dim vectors, the evaluator's "
                         f"text encoder reads {word} (GloVe our_vab_data.npy is 300)")
    return word_vectorizer


def to_evaluator_space(features, lengths, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Raw features [B, T, F] -> evaluator-normalised [B, T, F], zero at t >= lengths [B]."""
    features = np.asarray(features, np.float32)
    lengths = np.asarray(lengths)
    x = (features - mean.reshape(1, 1, -1)) / std.reshape(1, 1, -1)
    valid = np.arange(features.shape[1])[None, :] < lengths[:, None]  # [B, T]
    return np.where(valid[..., None], x, 0.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# jitted pieces


@functools.partial(jax.jit, static_argnames=("joints_num",))
def _joints(features, *, joints_num):
    return recover_from_ric(features, joints_num)


@functools.partial(jax.jit, static_argnames=("joints_num", "foot_joints"))
def _skating(features, lengths, *, joints_num, foot_joints):
    return foot_skating_ratio(recover_from_ric(features, joints_num), lengths=lengths,
                              foot_joints=foot_joints)


@jax.jit
def _reconstruct(split, codebooks, motion):
    """motion [B, T, F] normalised with the tokenizer's stats -> reconstruction, same space."""
    return nnx.merge(*split)(motion, codebooks, train=False)["recon"]


# ---------------------------------------------------------------------------------------------
# batches


def check_protocol(num_clips: int, cfg: EvalConfig, split: str = "test") -> int:
    """Raise before any work when the split cannot hold the protocol's sizes; returns the
    number of evaluated samples (whole batches)."""
    if num_clips < 3:
        raise ValueError(f"split {split!r}: {num_clips} usable clips, the protocol needs at "
                         "least 3 (R-precision top-3); check the dataset's split file and the "
                         "clips it skipped (lengths, captions)")
    if num_clips < cfg.batch_size:
        raise ValueError(f"split {split!r}: {num_clips} clips, fewer than one batch of "
                         f"eval.batch_size={cfg.batch_size}; pass --batch-size {num_clips} (or "
                         f"fewer; R-precision then ranks among that many candidates)")
    n = num_clips - num_clips % cfg.batch_size
    if cfg.mm_num_texts > n:
        raise ValueError(f"split {split!r}: {n} evaluated samples, fewer than "
                         f"eval.mm_num_texts={cfg.mm_num_texts}; pass --mm-num-texts {n} (or "
                         f"fewer, 0 skips MultiModality)")
    if cfg.diversity_times >= n:
        raise ValueError(f"split {split!r}: {n} evaluated samples, eval.diversity_times="
                         f"{cfg.diversity_times} needs more; pass --diversity-times {n - 1} "
                         f"(or fewer)")
    return n


def _split_batches(dataset, word_vectorizer: WordVectorizer, mean, std, cfg: EvalConfig,
                   seed: int, order: np.ndarray | None = None) -> list[dict]:
    """The split's evaluation batches: evaluator inputs plus `caption` and `raw` features."""
    out = []
    for batch in dataset.iter_batches(cfg.batch_size, seed=seed, drop_last=True, order=order):
        lengths = np.asarray(batch["length"], np.int32)
        raw = np.asarray(dataset.denormalize(batch["motion"]), np.float32)
        word_embs, pos, cap_lens = word_vectorizer.encode_batch(batch["tokens"],
                                                                max_text_len=cfg.max_text_len)
        names = dataset.category_map.names
        out.append({"word_embs": word_embs, "pos_onehot": pos, "cap_lens": cap_lens,
                    "motions": to_evaluator_space(raw, lengths, mean, std), "lengths": lengths,
                    "caption": list(batch["caption"]), "raw": raw,
                    "category": [names[int(c)] for c in batch["category"]]})
    if not out:
        raise ValueError(f"split {dataset.split!r}: {len(dataset)} clips, fewer than one batch "
                         f"of eval.batch_size={cfg.batch_size}")
    return out


def _caption_seed(key: jax.Array) -> int:
    key = jax.random.fold_in(key, _CAPTION_SEED_STREAM)
    return int(jax.random.randint(key, (), 0, 2**31 - 1))


def _order(key: jax.Array, n: int) -> np.ndarray:
    """The repeat's shuffle of the split."""
    return np.asarray(jax.random.permutation(jax.random.fold_in(key, _ORDER_STREAM), n))


# ---------------------------------------------------------------------------------------------
# the protocol over a generator


def _evaluator_generator(generate_fn: RawGenerateFn, mean, std, skating: list, n_main: int, *,
                         joints_num: int, foot_joints: tuple[int, ...],
                         checks: MotionChecks | None = None):
    """protocol.evaluate's generator: raw features -> evaluator space; the foot-skating ratios
    of the first `n_main` calls go to `skating` and their motions to `checks` (protocol.evaluate
    generates each batch once, in order, before the MultiModality generations: those are the
    evaluated motions)."""
    def generate(key, batch):
        feats, lengths = generate_fn(key, batch)
        feats = np.asarray(feats, np.float32)
        lengths = np.asarray(lengths, np.int32)
        if len(skating) < n_main:
            skating.append(np.asarray(_skating(jnp.asarray(feats), jnp.asarray(lengths),
                                               joints_num=joints_num, foot_joints=foot_joints)))
            if checks is not None:
                _check_motions(checks, feats, lengths, batch["category"], joints_num)
        return to_evaluator_space(feats, lengths, mean, std), lengths

    return generate


def _check_motions(checks: MotionChecks, feats, lengths, categories, joints_num: int) -> None:
    """Adds the gait / jump checks of raw features [B, T, F] (their valid frames)."""
    wanted = [i for i, c in enumerate(categories) if c in CHECKED_CATEGORIES]
    if not wanted:
        return
    joints = np.asarray(_joints(jnp.asarray(feats), joints_num=joints_num))   # [B, T, J, 3]
    for i in wanted:
        checks.add(categories[i], joints[i, :int(lengths[i])])


def motion_check_references(dataset, *, joints_num: int) -> dict:
    """`gait.category_references` of the clips of `dataset` (the train split: the bands the
    checks hold generated and ground-truth motions to)."""
    motions = []
    for clip in dataset.clips:
        if clip.category in CHECKED_CATEGORIES:
            raw = np.asarray(dataset.denormalize(clip.motion[None]), np.float32)
            joints = np.asarray(_joints(jnp.asarray(raw), joints_num=joints_num))[0]
            motions.append((clip.category, joints))
    return category_references(motions, fps=dataset.config.fps, feet=FEET[joints_num])


def _train_references(data_dir: Path, config: Config) -> dict | None:
    """`motion_check_references` of the train split of `data_dir`, or None without one."""
    from tcat2m_jax.data.dataset import MotionDataset

    if not (data_dir / "train.txt").is_file():
        return None
    return motion_check_references(MotionDataset.load(data_dir, config.data, "train"),
                                   joints_num=config.data.joints_num)


def evaluate_generator(generate_fn: RawGenerateFn, dataset, evaluator: T2MEvaluator, *,
                       word_vectorizer: WordVectorizer, mean, std, key: jax.Array,
                       eval_config: EvalConfig, joints_num: int, progress: bool = False,
                       label: str = "repeats", check_references: dict | None = None
                       ) -> dict[str, Any]:
    """The protocol for `generate_fn(key, batch) -> (raw features [B, T, F], lengths [B])`
    over `dataset` (a `MotionDataset`); batches carry `caption`, `lengths`, `raw` (ground
    truth features) besides the evaluator inputs.

    Returns {"generation": {metric: {"mean", "conf95"}}, "ground_truth": {...},
    "repeats": [per-repeat dicts]}; generation metrics: top1-3, matching_score, fid,
    diversity, multimodality (when eval_config.mm_num_texts > 0), foot_skating_ratio; ground
    truth: top1-3, matching_score, diversity, foot_skating_ratio. Each repeat shuffles the
    split (`_order`); `progress` prints one line per repeat with an ETA. Ground truth also
    has `fid_halves`: FID between two random halves of the split's ground truth (n/2 clips
    each), the noise floor of FID at this sample size. With `check_references`
    (`motion_check_references`), "motion_checks" holds the gait and jump checks
    (`eval.gait`) of the generated motions and of the ground truth, over all repeats."""
    from tcat2m_jax.runtime.progress import Progress

    cfg = eval_config
    check_protocol(len(dataset), cfg, dataset.split)
    foot_joints = FOOT_JOINTS[joints_num]
    per_repeat = []
    checks = gt_checks = None
    if check_references is not None:
        fps, feet = dataset.config.fps, FEET[joints_num]
        checks = MotionChecks(check_references, fps=fps, feet=feet)
        gt_checks = MotionChecks(check_references, fps=fps, feet=feet)
    bar = Progress(cfg.repeats) if progress else None
    for r in range(cfg.repeats):
        rkey = jax.random.fold_in(key, r)
        batches = _split_batches(dataset, word_vectorizer, mean, std, cfg, _caption_seed(rkey),
                                 _order(rkey, len(dataset)))
        gt_skating = float(np.concatenate([np.asarray(_skating(
            jnp.asarray(b["raw"]), jnp.asarray(b["lengths"]), joints_num=joints_num,
            foot_joints=foot_joints)) for b in batches]).mean())
        if gt_checks is not None and r == 0:  # the ground truth is the same every repeat
            for b in batches:
                _check_motions(gt_checks, b["raw"], b["lengths"], b["category"], joints_num)
        skating: list[np.ndarray] = []
        generate = _evaluator_generator(generate_fn, mean, std, skating, len(batches),
                                        joints_num=joints_num, foot_joints=foot_joints,
                                        checks=checks)
        _, (result,) = protocol.evaluate(
            generate, batches, evaluator, key=rkey, repeats=1,
            diversity_times=cfg.diversity_times, mm_num_texts=cfg.mm_num_texts,
            mm_repeats=cfg.mm_repeats, mm_times=cfg.mm_times)
        result["foot_skating_ratio"] = float(np.concatenate(skating).mean())
        result["gt_foot_skating_ratio"] = gt_skating
        result["gt_fid_halves"] = _fid_halves(evaluator, batches, rkey)
        per_repeat.append(result)
        if bar is not None:
            bar.update(r + 1, f"{label}: FID {result['fid']:.3f} top3 {result['top3']:.3f}",
                       force=True)
    if bar is not None:
        bar.close()
    aggregated = protocol.aggregate(per_repeat)
    generation, ground_truth = {}, {}
    for name, (mean_value, conf) in aggregated.items():
        entry = {"mean": mean_value, "conf95": conf}
        if name.startswith("gt_"):
            ground_truth[name[3:]] = entry
        else:
            generation[name] = entry
    out = {"generation": generation, "ground_truth": ground_truth, "repeats": per_repeat}
    if checks is not None:
        out["motion_checks"] = {"generated": checks.summary(), "ground_truth": gt_checks.summary()}
    return out


def _fid_halves(evaluator, batches: list[dict], key: jax.Array) -> float:
    """FID between two random halves of the ground-truth embeddings of `batches`."""
    emb = np.concatenate([np.asarray(protocol.motion_embeddings_jit(
        evaluator, b["motions"], b["lengths"])) for b in batches])
    perm = np.asarray(jax.random.permutation(jax.random.fold_in(key, _HALVES_STREAM), len(emb)))
    half = len(emb) // 2
    a, b = emb[perm[:half]], emb[perm[half:2 * half]]
    return float(metrics.frechet_distance(*metrics.activation_statistics(a),
                                          *metrics.activation_statistics(b)))


def reconstruction_metrics(reconstruct_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
                           dataset,
                           evaluator: T2MEvaluator, *, word_vectorizer: WordVectorizer, mean,
                           std, key: jax.Array, eval_config: EvalConfig, joints_num: int,
                           checks: MotionChecks | None = None) -> dict[str, float]:
    """Tokenizer reconstruction of the split: `reconstruct_fn(raw [B, T, F], lengths [B]) ->
    raw [B, T, F]` (valid up to each length).
    Returns fid, top1-3, matching_score, diversity (of the reconstructions), mpjpe_mm (each
    pose's root moved to the origin) and mpjpe_global_mm (with the root trajectory: what makes
    a walk travel instead of glide). `checks` (a `MotionChecks`) collects the gait and jump
    checks of the reconstructions."""
    batches = _split_batches(dataset, word_vectorizer, mean, std, eval_config,
                             _caption_seed(key))
    texts, recons, gts, errors, global_errors = [], [], [], [], []
    text_fn, motion_fn = protocol.text_embeddings_jit, protocol.motion_embeddings_jit
    for b in batches:
        recon = np.asarray(reconstruct_fn(b["raw"], b["lengths"]), np.float32)
        texts.append(np.asarray(text_fn(evaluator, b["word_embs"], b["pos_onehot"],
                                        b["cap_lens"])))
        gts.append(np.asarray(motion_fn(evaluator, b["motions"], b["lengths"])))
        recons.append(np.asarray(motion_fn(
            evaluator, to_evaluator_space(recon, b["lengths"], mean, std), b["lengths"])))
        j_gt = _joints(jnp.asarray(b["raw"]), joints_num=joints_num)        # [B, T, J, 3]
        j_rec = _joints(jnp.asarray(recon), joints_num=joints_num)
        valid = np.arange(j_gt.shape[1])[None, :] < b["lengths"][:, None]   # [B, T]
        for out_list, err in ((errors, metrics.mpjpe(j_gt, j_rec)),
                              (global_errors, jnp.linalg.norm(j_rec - j_gt, axis=-1).mean(-1))):
            out_list.append((np.asarray(err) * valid).sum(axis=1) / valid.sum(axis=1))  # [B] m
        if checks is not None:
            _check_motions(checks, recon, b["lengths"], b["category"], joints_num)
    out = protocol.embedding_metrics(texts, recons, gts, key=key,
                                     diversity_times=eval_config.diversity_times)
    out = {k: v for k, v in out.items() if not k.startswith("gt_")}
    out["mpjpe_mm"] = float(1000.0 * np.concatenate(errors).mean())
    out["mpjpe_global_mm"] = float(1000.0 * np.concatenate(global_errors).mean())
    return out


def evaluate_tokenizer(vq_model, codebook, config: Config, data_dir: str | Path, *, evaluator_run,
                       eval_config: EvalConfig, split: str = "val", seed: int = 0,
                       motion_checks: bool = True, references: dict | None = None
                       ) -> dict[str, Any]:
    """The tokenizer alone (`vq_model`, an `RVQVAE` in eval mode, its `codebook [Q, K, D]` and
    the run's `config`) on `split` of `data_dir`, measured with the self-trained
    `evaluator_run`: the reconstruction's metrics (`reconstruction_metrics`) and, with
    `motion_checks`, its gait and jump checks ("motion_checks") against the train split's
    bands. For a tokenizer's learning curve (one call per checkpoint) and its ceiling.
    `references`: those bands (`motion_check_references` of the train split), computed from
    `data_dir` when None; a curve passes them once for all its checkpoints."""
    from types import SimpleNamespace

    from tcat2m_jax.data.dataset import MotionDataset

    data_dir = Path(data_dir)
    dataset = MotionDataset.load(data_dir, config.data, split)
    evaluator, mean, std, vectorizer, _ = _self_trained(evaluator_run, dataset,
                                                        config.data.feature_dim)
    if motion_checks and references is None:
        references = _train_references(data_dir, config)
    checks = None if not motion_checks or references is None else MotionChecks(
        references, fps=dataset.config.fps, feet=FEET[config.data.joints_num])
    reconstruct = _tokenizer_reconstructor(SimpleNamespace(vq_model=vq_model, codebook=codebook))
    key = jax.random.fold_in(jax.random.key(seed), 1)
    out = reconstruction_metrics(reconstruct, dataset, evaluator, word_vectorizer=vectorizer,
                                 mean=mean, std=std, key=key, eval_config=eval_config,
                                 joints_num=config.data.joints_num, checks=checks)
    return {"reconstruction": out, "motion_checks": None if checks is None else checks.summary()}


# ---------------------------------------------------------------------------------------------
# a trained run


def _pipeline_generator(pipe, *, shuffle: bool = False, true_base: bool = False
                        ) -> RawGenerateFn:
    """Generates each batch from its captions (`shuffle`: rotated by one within the batch).
    `true_base`: only the residual layers, on the ground truth's base-layer tokens
    (`Pipeline.residuals_from_base`): what generation reaches when the masked transformer's
    tokens are the true ones."""
    cond_cache: dict[tuple[str, ...], np.ndarray] = {}

    def generate(key, batch):
        captions = tuple(batch["caption"])
        if shuffle:
            captions = captions[1:] + captions[:1]
        if captions not in cond_cache:
            cond_cache[captions] = pipe.encode_text(list(captions))
        if true_base:
            feats = pipe.residuals_from_base(cond_cache[captions], batch["raw"],
                                             batch["lengths"], key=key).features
        else:
            # bucket=False: every batch at the full 49 tokens, one compiled program for the
            # split (bucketing would compile one per bucket and row count).
            _, feats = pipe.generate_from_features(cond_cache[captions], batch["lengths"],
                                                   key=key, bucket=False)
        return feats, batch["lengths"]

    return generate


def _tokenizer_reconstructor(pipe) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Raw features [B, T, F], lengths [B] -> the tokenizer's reconstruction (nearest codes, no
    dropout), raw, each clip at its own length (`nn.own_length`: a padded clip is not the
    input the tokenizer trained on)."""
    model = pipe.vq_model
    vq_mean = np.asarray(model.mean[...], np.float32).reshape(1, 1, -1)
    vq_std = np.asarray(model.std[...], np.float32).reshape(1, 1, -1)
    split = nnx.split(model)

    def reconstruct(raw, lengths):
        recon = map_at_lengths(lambda x: _reconstruct(split, pipe.codebook, jnp.asarray(x)),
                               (raw - vq_mean) / vq_std, lengths,
                               rows_independent=independent_rows(model.config))
        return recon * vq_std + vq_mean

    return reconstruct


def evaluate_run(pipe, data_dir: str | Path, *,
                 evaluator: T2MEvaluator | str | Path | None = None,
                 word_vectorizer: WordVectorizer | None = None, eval_config: EvalConfig,
                 split: str = "test", seed: int = 0, evaluator_run=None,
                 shuffled_baseline: bool = False, progress: bool = False,
                 motion_checks: bool = True, true_base: bool = False) -> dict[str, Any]:
    """Evaluate the trained run `pipe` (a `Pipeline`, `tcat2m_jax.load(run_dir)`) on `split`
    of the dataset in `data_dir`: its generator, and its tokenizer's reconstruction.

    The evaluator, one of:
    - `evaluator`: a `T2MEvaluator` or its checkpoint path (`finest.tar` / `.npz`; default
      `eval_config.evaluator_checkpoint`); its mean/std come from `eval_config.evaluator_mean`
      / `evaluator_std`; word_vectorizer: GloVe vectors (`WordVectorizer.from_dir`);
    - `evaluator_run`: a self-trained one (`store.run_dir.load_evaluator_run(W)`), with its own
      mean/std and word vectors.
    Returns {"generation", "ground_truth", "reconstruction", "temporal", "repeats", "split",
    "num_samples", "seed", "eval_config", "generation_settings" (`pipe.config.generation`, the
    sampling the generated motions used), "evaluator"} (+ "shuffled_prompts" on request; see
    `evaluate_generator`), and "motion_checks" (gait of walks and runs, apex of jumps, against
    the bands of the train split's ground truth) when `motion_checks` and the dataset has a
    train split. `true_base`: also "true_base", the generation metrics (and its gait and jump
    checks under "motion_checks") of residual layers generated on the ground truth's base-layer
    tokens: the masked transformer isolated (`Pipeline.residuals_from_base`)."""
    from tcat2m_jax.data.dataset import MotionDataset

    data_dir = Path(data_dir)
    if not isinstance(eval_config, EvalConfig):
        raise TypeError(f"eval_config: expected an EvalConfig, got {type(eval_config).__name__}")
    if not data_dir.is_dir():
        raise FileNotFoundError(f"dataset directory not found: {data_dir}")
    config: Config = pipe.config
    dim_pose, joints_num = config.data.feature_dim, config.data.joints_num
    dataset = MotionDataset.load(data_dir, config.data, split)
    if dataset.config.feature_dim != dim_pose:
        raise ValueError(f"{data_dir}: {dataset.config.feature_dim}-dim features, the run has "
                         f"{dim_pose}")
    num = check_protocol(len(dataset), eval_config, split)
    if evaluator_run is not None:
        evaluator, mean, std, word_vectorizer, identity = _self_trained(evaluator_run, dataset,
                                                                        dim_pose)
    else:
        evaluator, mean, std, word_vectorizer, identity = _official(
            evaluator, word_vectorizer, eval_config, dim_pose)
    key = jax.random.key(seed)
    common = dict(word_vectorizer=word_vectorizer, mean=mean, std=std, eval_config=eval_config,
                  joints_num=joints_num)
    references = _train_references(data_dir, config) if motion_checks else None
    out = evaluate_generator(_pipeline_generator(pipe), dataset, evaluator,
                             key=jax.random.fold_in(key, 0), progress=progress,
                             check_references=references, **common)
    if shuffled_baseline:
        out["shuffled_prompts"] = evaluate_generator(
            _pipeline_generator(pipe, shuffle=True), dataset, evaluator,
            key=jax.random.fold_in(key, 0), progress=progress, label="shuffled", **common
        )["generation"]
    if true_base:
        tb = evaluate_generator(_pipeline_generator(pipe, true_base=True), dataset, evaluator,
                                key=jax.random.fold_in(key, 0), progress=progress,
                                label="true base", check_references=references, **common)
        out["true_base"] = tb["generation"]
        if "motion_checks" in tb:
            out["motion_checks"]["true_base"] = tb["motion_checks"]["generated"]
    rec_checks = None
    if references is not None:
        rec_checks = MotionChecks(references, fps=dataset.config.fps, feet=FEET[joints_num])
    out["reconstruction"] = reconstruction_metrics(_tokenizer_reconstructor(pipe), dataset,
                                                   evaluator, key=jax.random.fold_in(key, 1),
                                                   checks=rec_checks, **common)
    if rec_checks is not None and "motion_checks" in out:
        out["motion_checks"]["reconstruction"] = rec_checks.summary()
    out["temporal"] = _tokenizer_temporal(pipe.vq_model, dataset)
    out.update(split=split, num_samples=num, seed=seed, eval_config=_as_dict(eval_config),
               generation_settings=_as_dict(config.generation), evaluator=identity)
    return out


def _self_trained(evaluator_run, dataset, dim_pose: int):
    if evaluator_run.evaluator.dim_pose != dim_pose:
        raise ValueError(f"--evaluator-run {evaluator_run.final_dir}: the evaluator reads "
                         f"{evaluator_run.evaluator.dim_pose}-dim motion features, the run's "
                         f"dataset has {dim_pose}; train one on this dataset")
    tokens = [c.tokens for clip in dataset.clips for c in clip.captions]
    vectorizer = _check_vectorizer(evaluator_run.vectorizer(tokens), evaluator_run.evaluator)
    identity = {**evaluator_run.identity, "kind": "self-trained", "note": NOT_COMPARABLE}
    return evaluator_run.evaluator, evaluator_run.mean, evaluator_run.std, vectorizer, identity


def _official(evaluator, word_vectorizer, eval_config: EvalConfig, dim_pose: int):
    from tcat2m_jax.nn.text import file_digest
    from tcat2m_jax.official.evaluator import load_evaluator_stats

    source = evaluator if evaluator is not None else _required(eval_config,
                                                               "evaluator_checkpoint")
    module = resolve_evaluator(source, dim_pose=dim_pose)
    word_vectorizer = _check_vectorizer(word_vectorizer, module)
    # Checked there: float32 [dim_pose] vectors, std > 0.
    mean, std = load_evaluator_stats(_required(eval_config, "evaluator_mean"),
                                     _required(eval_config, "evaluator_std"), dim_pose=dim_pose)
    identity = {"kind": "given", "path": "<module>"}
    if isinstance(source, str | Path):
        identity = {"kind": "official checkpoint", "path": str(Path(source).resolve()),
                    "weights_sha256": file_digest(source)}
    return module, mean, std, word_vectorizer, identity


def _tokenizer_temporal(vq_model, dataset) -> dict[str, Any]:
    from tcat2m_jax.eval.temporal import tokenizer_alignment

    try:
        return tokenizer_alignment(vq_model, dataset)
    except ValueError as e:  # e.g. no category with two clips in a tiny split
        return {"skipped": str(e)}


def _required(cfg: EvalConfig, name: str) -> str:
    value = getattr(cfg, name)
    if value is None:
        raise ValueError(f"eval_config.{name}: expected a path (the T2M evaluator's files), "
                         "got None")
    return value


def _as_dict(cfg) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(cfg)


def format_report(result: Mapping[str, Any]) -> str:
    """Human-readable lines: the evaluator, generation and ground truth `mean +- conf95`,
    reconstruction, temporal alignment."""
    lines = [f"split {result.get('split')} ({result.get('num_samples')} samples, "
             f"{len(result['repeats'])} repeats, batches of "
             f"{result.get('eval_config', {}).get('batch_size')})"]
    ev = result.get("evaluator")
    if ev:
        lines.append(f"evaluator: {ev.get('kind')} {ev.get('path')} "
                     f"(weights {ev.get('weights_sha256', '?')})")
        if ev.get("note"):
            lines.append(f"  {ev['note']}")
    settings = result.get("generation_settings")
    if settings:
        lines.append("sampling: " + ", ".join(f"{k} {v}" for k, v in settings.items()))
    for section in ("generation", "ground_truth", "shuffled_prompts", "true_base"):
        if section not in result:
            continue
        lines.append(f"{section}:")
        lines += [f"  {k}: {v['mean']:.4f} +- {v['conf95']:.4f}"
                  for k, v in result[section].items()]
    if "reconstruction" in result:
        lines.append("reconstruction:")
        lines += [f"  {k}: {v:.4f}" for k, v in result["reconstruction"].items()]
    if result.get("motion_checks"):
        lines.append("motion checks (eval.gait; bands of the train split's ground truth):")
        lines += motion_check_lines(result["motion_checks"], prefix="  ")
    temporal = result.get("temporal")
    if temporal:
        lines.append("temporal (tokenizer latents, same-action pairs):")
        if "skipped" in temporal:
            lines.append(f"  skipped: {temporal['skipped']}")
        else:
            lines.append(f"  kendalls_tau: {temporal['kendalls_tau']:.4f}")
            if temporal.get("phase_accuracy") is not None:
                lines.append(f"  phase_accuracy: {temporal['phase_accuracy']:.4f} (within "
                             f"{temporal['phase_tolerance']} of the true phase)")
    return "\n".join(lines)


def motion_check_lines(checks: Mapping[str, Any], *, prefix: str = "") -> list[str]:
    """One line per checked category: the pass rates of the generated motions, of the
    tokenizer's reconstructions (when measured) and of the ground truth (`evaluate_run`'s
    "motion_checks")."""
    gen, gt, rec = checks["generated"], checks["ground_truth"], checks.get("reconstruction")
    true_base = checks.get("true_base")
    lines = []
    for category in sorted(set(gen) | set(gt)):
        what = ("root apex >= 0.8 x the ground truth's mean apex" if category == "jump" else
                "feet alternate, lift, steady stride frequency and length in the ground "
                "truth's band")

        def rate(entry):
            return "n/a" if entry is None else f"{entry['pass_rate']:.3f} of {entry['samples']}"
        recon = "" if rec is None else f", reconstruction {rate(rec.get(category))}"
        if true_base is not None:
            recon += f", true base layer {rate(true_base.get(category))}"
        lines.append(f"{prefix}{category}: generated {rate(gen.get(category))}{recon}, "
                     f"ground truth {rate(gt.get(category))} ({what})")
    return lines


def write_json(result: Mapping[str, Any], path: str | Path, *, overwrite: bool = False) -> Path:
    """`result` as JSON at `path`; FileExistsError when something is there, unless
    `overwrite` (a symlink there is replaced, never written through)."""
    path = Path(path)
    if fs.taken(path) and not overwrite:
        raise FileExistsError(f"{path}: exists; pass --overwrite (overwrite=True) to replace it")
    return fs.write_text(path, json.dumps(result, indent=2, default=float))
