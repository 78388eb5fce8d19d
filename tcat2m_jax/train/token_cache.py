"""Motion tokens and text features of a split, computed once and cached for the transformers.

The masked and residual transformers train on the codes of the frozen tokenizer and on the
pooled features of the frozen text encoder. Both are pure functions of the data, so they are
computed once per (split, tokenizer, text encoder) and stored in `W/cache/`:

    tokens-<split>-<fingerprint>.npz
        codes [M, N, Q] int32   RVQ codes of each clip (whole clip from frame 0, cut to a multiple
                                of 4 frames and to 196 frames, tokenized at its own length), -1
                                past the clip's tokens
        lengths [M] int32       tokens per clip (frames // 4)
        frames [M] int32        frames per clip
        category [M] int32
        caption_start [M], caption_count [M] int32   rows of the clip's captions in `text`
        text [C, E] float32     pooled text feature of every caption
        with crops (`crops=True`, the train split when `random_crop` is set), also
        variant_codes [V, N, Q] int32, variant_frames [V], variant_lengths [V] (tokens) int32
                                the codes of every crop the official loader can draw (below)
        variant_start [M], single_count [M], double_count [M] int32
                                clip i's crops: rows variant_start[i] + o for the whole-unit
                                crops at offset o < single_count[i], then the one-unit-shorter
                                ones at offset o < double_count[i]
    The fingerprint hashes the tokenizer's final step, the text encoder's identity and the
    split's clip ids (and the crops), so a retrained tokenizer or another encoder never reuses
    stale tokens.

Batches are drawn statelessly from (seed, step): a per-epoch permutation of the clips and one
random caption per clip, so a resumed run sees the batches of an uninterrupted one. By default
every clip is tokenized once, from frame 0. The official loader (MoMask's `Text2MotionDataset`,
which the TCA-T2M transformers train on) instead crops each sample anew and re-tokenizes it: with
probability 2/3 the clip cut to whole units of 4 frames ("single"), else one unit shorter
("double"), starting at a uniform frame in [0, frames - crop length]. So a clip is seen at up to
four (single) or eight (double) shifts of the token grid against its motion. `random_crop`
draws the same crops from the cached variants (`crop_variants`: every start of both lengths).

Padding: a batch is padded to the longest motion (49 tokens), while the clips average half of
that, so half of every step's work is padding. `length_buckets` k > 1 (ours; 1 = the official)
splits the clips into k groups of equal size by length and draws each batch from one group
(with probability its share, every clip as often as before), cut to that group's longest clip:
the step costs about its length, and k compiled shapes replace one.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.data.sampler import step_rng
from tcat2m_jax.nn.own_length import map_at_lengths

# How clips are tokenized, part of the fingerprint: caches of the earlier padded-batch
# tokenization are not reused.
TOKENIZATION = "own-length"
_STREAM_PERM = 11
_STREAM_CAPTION = 12
_STREAM_CROP = 13
_STREAM_BUCKET = 14
DOUBLE_PROB = 1.0 / 3.0  # the official coin: choice(['single', 'single', 'double'])


@dataclass(frozen=True, eq=False)
class TokenSet:
    """The cached tokens and text features of one split (see the module docstring)."""

    codes: np.ndarray  # [M, N, Q] int32, -1 past the length
    lengths: np.ndarray  # [M] tokens
    frames: np.ndarray  # [M]
    category: np.ndarray  # [M]
    caption_start: np.ndarray  # [M]
    caption_count: np.ndarray  # [M]
    text: np.ndarray  # [C, E]
    # The crops of every clip (module docstring); None when built without them.
    variant_codes: np.ndarray | None = None  # [V, N, Q]
    variant_frames: np.ndarray | None = None  # [V]
    variant_lengths: np.ndarray | None = None  # [V] tokens
    variant_start: np.ndarray | None = None  # [M]
    single_count: np.ndarray | None = None  # [M]
    double_count: np.ndarray | None = None  # [M]

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    @property
    def has_crops(self) -> bool:
        return self.variant_codes is not None

    def _gather(self, indices: np.ndarray, rows: np.ndarray) -> dict[str, np.ndarray]:
        return {"codes": self.codes[indices], "lengths": self.lengths[indices],
                "frames": self.frames[indices], "category": self.category[indices],
                "cond": self.text[rows]}

    def _crop(self, batch: dict[str, np.ndarray], indices: np.ndarray, seed: int, step: int
              ) -> dict[str, np.ndarray]:
        """`batch` with each clip's codes replaced by one of its crops, drawn as the official
        loader draws them (the coin, then a uniform start)."""
        if not self.has_crops:
            raise ValueError("random_crop: this token set was built without the crops "
                             "(cached_token_set(..., crops=True))")
        rng = step_rng(seed, step, _STREAM_CROP)
        double = rng.random(len(indices)) < DOUBLE_PROB
        count = np.where(double, self.double_count[indices], self.single_count[indices])
        offset = np.minimum((rng.random(len(indices)) * count).astype(np.int64), count - 1)
        rows = self.variant_start[indices] + np.where(double, self.single_count[indices], 0) \
            + offset
        return {**batch, "codes": self.variant_codes[rows], "frames": self.variant_frames[rows],
                "lengths": self.variant_lengths[rows]}

    def length_buckets(self, buckets: int) -> list[np.ndarray]:
        """The clip indices in `buckets` groups of (about) equal size by token length, shortest
        first, each sorted."""
        if buckets < 1 or buckets > len(self):
            raise ValueError(f"length_buckets: expected 1..{len(self)} (the clips), got {buckets}")
        order = np.argsort(self.lengths, kind="stable")
        return [np.sort(part) for part in np.array_split(order, buckets)]

    def _epoch_indices(self, seed: int, step: int, batch_size: int) -> np.ndarray:
        """Step `step`'s clips: consecutive slices of a per-epoch permutation of all clips."""
        m = len(self)
        positions = step * batch_size + np.arange(batch_size)
        epochs = positions // m
        indices = np.empty(batch_size, np.int64)
        for epoch in np.unique(epochs):
            perm = step_rng(seed, int(epoch), _STREAM_PERM).permutation(m)
            sel = epochs == epoch
            indices[sel] = perm[positions[sel] % m]
        return indices

    def _bucket_indices(self, seed: int, step: int, batch_size: int, buckets: int
                        ) -> tuple[np.ndarray, int]:
        """Step `step`'s clips, all from one length bucket (drawn with probability its share of
        the clips, so every clip is drawn as often), and the bucket's longest clip in tokens."""
        groups = self.length_buckets(buckets)
        sizes = np.array([len(g) for g in groups])
        if sizes.min() < batch_size:
            raise ValueError(f"length_buckets={buckets}: the smallest bucket holds {sizes.min()} "
                             f"clips, fewer than the batch of {batch_size}; use fewer buckets")
        rng = step_rng(seed, step, _STREAM_BUCKET)
        group = groups[int(rng.choice(len(groups), p=sizes / sizes.sum()))]
        return rng.choice(group, size=batch_size, replace=False), int(self.lengths[group].max())

    def batch(self, seed: int, step: int, batch_size: int, *, random_crop: bool = False,
              length_buckets: int = 1) -> dict[str, np.ndarray]:
        """`codes [B, N, Q]`, `lengths [B]` (tokens), `cond [B, E]`, `category [B]`;
        `random_crop`: the codes of a crop of each clip (module docstring); `length_buckets`
        > 1: the clips of one length bucket (`length_buckets()`), N cut to its longest."""
        if batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
        n = self.codes.shape[1]
        if length_buckets == 1:
            indices = self._epoch_indices(seed, step, batch_size)
        else:
            indices, n = self._bucket_indices(seed, step, batch_size, length_buckets)
        rng = step_rng(seed, step, _STREAM_CAPTION)
        choice = rng.integers(0, self.caption_count[indices])
        batch = self._gather(indices, self.caption_start[indices] + choice)
        if random_crop:
            batch = self._crop(batch, indices, seed, step)
        return {**batch, "codes": batch["codes"][:, :n]}

    def iter_batches(self, batch_size: int):
        """The split in fixed order (first caption of each clip), smaller last batch."""
        for first in range(0, len(self), batch_size):
            indices = np.arange(first, min(first + batch_size, len(self)))
            yield self._gather(indices, self.caption_start[indices])

    def save(self, path: Path) -> None:
        arrays = {k: v for k, v in vars(self).items() if v is not None}
        fs.save_npz(path, **arrays)

    @classmethod
    def load(cls, path: Path) -> TokenSet:
        with np.load(path, allow_pickle=False) as f:
            return cls(**{k: f[k] for k in f.files})


def fingerprint(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def crop_variants(frames: np.ndarray, unit: int, max_frames: int) -> np.ndarray:
    """Every crop the official loader can draw of clips of `frames` [M]: rows (clip, start,
    length) [V, 3], clip by clip, its whole-unit crops (length frames // unit * unit, at most
    `max_frames`) at every start, then its one-unit-shorter crops at every start."""
    rows = []
    for i, n in enumerate(np.asarray(frames, np.int64)):
        for length in (min(n // unit * unit, max_frames), min((n // unit - 1) * unit, max_frames)):
            if length < unit:
                raise ValueError(f"clip {i}: {n} frames, too short for a crop of whole units "
                                 f"of {unit}")
            rows += [(i, start, length) for start in range(n - length + 1)]
    return np.asarray(rows, np.int64).reshape(-1, 3)


def _tokenize_crops(dataset, tokenize, unit: int, batch_size: int) -> dict[str, np.ndarray]:
    """The codes of every crop of `dataset`'s clips (`crop_variants`), and where they are."""
    full = np.asarray([clip.motion.shape[0] for clip in dataset.clips], np.int64)
    max_frames = dataset.config.max_motion_length
    variants = crop_variants(full, unit, max_frames)
    feature_dim = dataset.clips[0].motion.shape[1]
    codes = []
    for first in range(0, len(variants), batch_size):
        rows = variants[first:first + batch_size]
        x = np.zeros((len(rows), max_frames, feature_dim), np.float32)
        for k, (i, start, length) in enumerate(rows):
            x[k, :length] = dataset.clips[i].motion[start:start + length]
        c = map_at_lengths(lambda m: tokenize(jnp.asarray(m)), x, rows[:, 2],
                           ratio=Fraction(1, unit), fill=-1)
        codes.append(c.astype(np.int32))
    per_clip = np.bincount(variants[:, 0], minlength=len(full))
    single = np.asarray([min(n // unit * unit, max_frames) for n in full])
    single_count = (full - single + 1).astype(np.int32)
    return {"variant_codes": np.concatenate(codes),
            "variant_frames": variants[:, 2].astype(np.int32),
            "variant_lengths": (variants[:, 2] // unit).astype(np.int32),
            "variant_start": np.concatenate([[0], np.cumsum(per_clip)[:-1]]).astype(np.int32),
            "single_count": single_count,
            "double_count": (per_clip - single_count).astype(np.int32)}


def build_token_set(dataset, vq_model, codebook: jax.Array, text_cache, *,
                    batch_size: int = 32, crops: bool = False) -> TokenSet:
    """Tokenize every clip of `dataset` with the frozen tokenizer and encode its captions.

    Args:
      dataset: a `MotionDataset` (normalised clips).
      vq_model: the trained `RVQVAE` (eval mode).
      codebook: [Q, K, D] codebooks of the tokenizer.
      text_cache: a `TextFeatureCache` (pooled features of every caption).
      crops: also every crop the official loader draws (module docstring).
    """
    unit = dataset.config.unit_length

    @jax.jit
    def tokenize(motion):
        return vq_model.tokenize(motion, codebook)

    codes, lengths, frames, categories = [], [], [], []
    for batch in dataset.iter_batches(batch_size):
        # Each clip at its own length (`nn.own_length`), -1 past it: [B, n_max, Q].
        c = map_at_lengths(lambda x: tokenize(jnp.asarray(x)), batch["motion"],
                           batch["length"], ratio=Fraction(1, unit), fill=-1)
        tokens = batch["length"] // unit
        codes.append(c.astype(np.int32))
        lengths.append(tokens.astype(np.int32))
        frames.append(batch["length"].astype(np.int32))
        categories.append(np.asarray(batch["category"], np.int32))
    captions = [cap.text for clip in dataset.clips for cap in clip.captions]
    counts = np.asarray([len(clip.captions) for clip in dataset.clips], np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    text = np.asarray(text_cache.pooled(captions), np.float32)
    extra = _tokenize_crops(dataset, tokenize, unit, batch_size) if crops else {}
    return TokenSet(codes=np.concatenate(codes), lengths=np.concatenate(lengths),
                    frames=np.concatenate(frames), category=np.concatenate(categories),
                    caption_start=starts, caption_count=counts, text=text, **extra)


def cached_token_set(cache_dir: Path, split: str, dataset, vq_model, codebook, text_cache, *,
                     vq_identity: str, crops: bool = False) -> TokenSet:
    """`build_token_set`, read from / written to `cache_dir` under a fingerprint."""
    ids = ",".join(clip.id for clip in dataset.clips)
    tokenization = TOKENIZATION + ("+crops" if crops else "")
    fp = fingerprint(tokenization, vq_identity, text_cache.encoder.identity, split, ids)
    path = Path(cache_dir) / f"tokens-{split}-{fp}.npz"
    if path.is_file():
        return TokenSet.load(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tokens = build_token_set(dataset, vq_model, codebook, text_cache, crops=crops)
    tokens.save(path)
    fs.write_text(path.with_suffix(".json"), json.dumps(
        {"split": split, "clips": len(tokens), "crops": crops, "vq": vq_identity,
         "text_encoder": text_cache.encoder.identity}, indent=2))
    return tokens
