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
    The fingerprint hashes the tokenizer's final step, the text encoder's identity and the
    split's clip ids, so a retrained tokenizer or another encoder never reuses stale tokens.

Batches are drawn statelessly from (seed, step): a per-epoch permutation of the clips and one
random caption per clip, so a resumed run sees the batches of an uninterrupted one. Unlike the
official loader, which re-crops the motion at random and re-tokenizes every batch, crops are not
re-drawn (the tokens are fixed per clip); this is what makes the cache possible.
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

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    def _gather(self, indices: np.ndarray, rows: np.ndarray) -> dict[str, np.ndarray]:
        return {"codes": self.codes[indices], "lengths": self.lengths[indices],
                "frames": self.frames[indices], "category": self.category[indices],
                "cond": self.text[rows]}

    def batch(self, seed: int, step: int, batch_size: int) -> dict[str, np.ndarray]:
        """`codes [B, N, Q]`, `lengths [B]` (tokens), `cond [B, E]`, `category [B]`."""
        if batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
        m = len(self)
        positions = step * batch_size + np.arange(batch_size)
        epochs = positions // m
        indices = np.empty(batch_size, np.int64)
        for epoch in np.unique(epochs):
            perm = step_rng(seed, int(epoch), _STREAM_PERM).permutation(m)
            sel = epochs == epoch
            indices[sel] = perm[positions[sel] % m]
        rng = step_rng(seed, step, _STREAM_CAPTION)
        choice = rng.integers(0, self.caption_count[indices])
        return self._gather(indices, self.caption_start[indices] + choice)

    def iter_batches(self, batch_size: int):
        """The split in fixed order (first caption of each clip), smaller last batch."""
        for first in range(0, len(self), batch_size):
            indices = np.arange(first, min(first + batch_size, len(self)))
            yield self._gather(indices, self.caption_start[indices])

    def save(self, path: Path) -> None:
        fs.save_npz(path, codes=self.codes, lengths=self.lengths, frames=self.frames,
                    category=self.category, caption_start=self.caption_start,
                    caption_count=self.caption_count, text=self.text)

    @classmethod
    def load(cls, path: Path) -> TokenSet:
        with np.load(path, allow_pickle=False) as f:
            return cls(**{k: f[k] for k in f.files})


def fingerprint(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def build_token_set(dataset, vq_model, codebook: jax.Array, text_cache, *,
                    batch_size: int = 32) -> TokenSet:
    """Tokenize every clip of `dataset` with the frozen tokenizer and encode its captions.

    Args:
      dataset: a `MotionDataset` (normalised clips).
      vq_model: the trained `RVQVAE` (eval mode).
      codebook: [Q, K, D] codebooks of the tokenizer.
      text_cache: a `TextFeatureCache` (pooled features of every caption).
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
    return TokenSet(codes=np.concatenate(codes), lengths=np.concatenate(lengths),
                    frames=np.concatenate(frames), category=np.concatenate(categories),
                    caption_start=starts, caption_count=counts, text=text)


def cached_token_set(cache_dir: Path, split: str, dataset, vq_model, codebook, text_cache, *,
                     vq_identity: str) -> TokenSet:
    """`build_token_set`, read from / written to `cache_dir` under a fingerprint."""
    ids = ",".join(clip.id for clip in dataset.clips)
    fp = fingerprint(TOKENIZATION, vq_identity, text_cache.encoder.identity, split, ids)
    path = Path(cache_dir) / f"tokens-{split}-{fp}.npz"
    if path.is_file():
        return TokenSet.load(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tokens = build_token_set(dataset, vq_model, codebook, text_cache)
    tokens.save(path)
    fs.write_text(path.with_suffix(".json"), json.dumps(
        {"split": split, "clips": len(tokens), "vq": vq_identity,
         "text_encoder": text_cache.encoder.identity}, indent=2))
    return tokens
