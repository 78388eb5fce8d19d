"""Reader for the HumanML3D / KIT-ML dataset layout and the batches training draws from it.

Layout (docs/design.md section 2)::

    DATA/new_joint_vecs/ID.npy   [T, F] features (F = 263 HumanML3D, 251 KIT-ML)
    DATA/texts/ID.txt            captions (`captions.py`)
    DATA/Mean.npy, DATA/Std.npy  [F] normalisation
    DATA/train.txt, val.txt, test.txt, ...  one id per line

Filters, as in the official HumanML3D / MoMask text-motion loaders: a motion file with fewer than
`min_motion_length` frames (40; KIT 24) or with `max_clip_length` (200) frames or more is dropped
with all its captions (the official `len(motion) < min or len(motion) >= 200`); captions whose
start/end are not both 0 select a sub-clip `[int(start*fps), int(end*fps))`, filtered the same
way, which becomes its own clip with id `ID:first-stop` (captions of the same span are merged).
Every dropped clip or caption line is recorded in `dataset.skipped[reason]` as `(id, detail)`;
nothing is dropped silently. Reasons: `SKIP_REASONS`; a motion file that is not a `.npy` array of
real floats (truncated, random bytes, pickled, an `.npz`, a complex, integer or structured dtype)
is `unreadable_motion`. `Mean.npy`, `Std.npy` and the split file are read strictly: an error
naming the file. Split ids must be plain file names (no `/`, `\\`, `..`): they become paths.

Batches are host numpy arrays, drawn statelessly from `(seed, step)` so that a resumed run gets
exactly the batches of an uninterrupted one:
- `vq_batch`: random `window_size` (64) frame windows, uniform over all windows of all clips
  with at least that many frames (as the official VQ loader, which draws uniformly over window
  positions); `vq_batch_from_indices` / `vq_category_batch` for category-grouped batches
  (`sampler.py`), each occurrence of a clip with its own random window.
- `text_motion_batch`: whole clips for the transformers, in a per-epoch permutation (each clip
  once per epoch), one random caption each, the length cut to a multiple of `unit_length` (4)
  with a random start (the official loaders' crop), zero-padded to `max_motion_length` (196).
  (The official "double" coin that sometimes drops one more unit is not reproduced.)
- `iter_batches`: the split in fixed order for evaluation and token caching.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from tcat2m_jax.config import DataConfig
from tcat2m_jax.data.captions import Caption, clip_id, group_by_span, read_caption_file
from tcat2m_jax.data.categories import (
    CategoryMap,
    derive_categories,
    load_category_file,
    read_clip_captions,
)
from tcat2m_jax.data.sampler import Layout, category_batch, step_rng
from tcat2m_jax.formats.npy import MAX_ABS, MIN_STD, check_magnitude, read_float_array

logger = logging.getLogger(__name__)

SkipReason = Literal[
    "missing_motion", "unreadable_motion", "empty", "non_finite", "wrong_width", "too_short",
    "too_long", "no_captions", "bad_caption_line",
]
SKIP_REASONS: tuple[str, ...] = get_args(SkipReason)

# Separate random streams of one (seed, step).
_STREAM_VQ = 1
_STREAM_WINDOWS = 2
_STREAM_EPOCH = 3
_STREAM_TEXT = 4
_STREAM_EVAL = 5


@dataclass(frozen=True, kw_only=True, eq=False)
class Clip:
    """One clip: a motion file or a captioned sub-clip of one."""

    id: str  # file id, or `ID:first-stop` for a sub-clip
    source_id: str
    motion: np.ndarray  # [T, F] float32, normalised
    captions: tuple[Caption, ...]
    category: str
    category_id: int

    @property
    def length(self) -> int:
        return int(self.motion.shape[0])


def feature_bias_std(std: np.ndarray, feat_bias: float, *, joints_num: int) -> np.ndarray:
    """The normalisation std with the root (dims 0:4: angular velocity, linear velocity x/z,
    height) and the 4 foot contacts divided by `feat_bias`, so that in normalised space (and in
    every loss taken there) they weigh `feat_bias` times more: MoMask's tokenizer recipe
    (`feat_bias` 5, `data/t2m_dataset.py` of EricGuo5513/momask-codes, whose normalisation the
    transformers reuse). Without it the reconstruction's root trajectory drifts: the walk
    glides instead of travelling with its steps (docs/quality.md)."""
    if feat_bias == 1.0:
        return std
    out = np.array(std, np.float32, copy=True)
    out[:4] /= feat_bias
    contacts = 4 + (joints_num - 1) * 9 + joints_num * 3  # root, ric, rot6d, local velocities
    out[contacts:contacts + 4] /= feat_bias
    return out


def _load_stat(path: Path, feature_dim: int) -> np.ndarray:
    value = read_float_array(path, what="dataset normalisation file")
    if value.shape != (feature_dim,):
        raise ValueError(f"dataset normalisation file {path}: expected shape ({feature_dim},), "
                         f"got {value.shape}")
    check_magnitude(value, path, what="dataset normalisation file")
    return value.astype(np.float32)


def _read_split(data_dir: Path, split: str) -> list[str]:
    path = data_dir / f"{split}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"dataset split {split!r}: no split file {path}")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"dataset split file {path}: not UTF-8 text ({e})") from None
    ids = []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            ids.append(_check_id(line.strip(), f"{path}:{number}"))
    return list(dict.fromkeys(ids))  # drop repeated ids, keep order


def _check_id(clip: str, where: str) -> str:
    """`clip` if it is a plain file name (it is joined into paths), else ValueError."""
    if clip in (".", "..") or any(c in clip for c in ("/", "\\", "\0")):
        raise ValueError(f"dataset split file {where}: id {clip!r} is not a plain file name "
                         "(ids name files in new_joint_vecs/ and texts/; no '/', '\\' or '..')")
    return clip


class MotionDataset:
    """The clips of one split; build with `MotionDataset.load(data_dir, config, split)`."""

    def __init__(self, *, clips: list[Clip], mean: np.ndarray, std: np.ndarray,
                 config: DataConfig, split: str, data_dir: Path, category_map: CategoryMap,
                 skipped: dict[str, list[tuple[str, str]]], num_ids: int,
                 unmapped: int = 0):
        self.clips = clips
        self.mean = mean
        self.std = std
        self.config = config
        self.split = split
        self.data_dir = data_dir
        self.category_map = category_map
        self.skipped = skipped
        self.num_ids = num_ids
        self.unmapped = unmapped
        self.categories = np.asarray([c.category_id for c in clips], np.int32)
        self.lengths = np.asarray([c.length for c in clips], np.int64)
        # Clips long enough for a VQ window, and the number of window positions of each.
        self.window_indices = np.flatnonzero(self.lengths >= config.window_size)
        self._window_counts = self.lengths[self.window_indices] - config.window_size + 1
        self._epoch_cache: dict[tuple[int, int], np.ndarray] = {}

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def load(cls, data_dir: str | Path, config: DataConfig, split: str = "train"
             ) -> MotionDataset:
        """Read `split` of the dataset at `data_dir`; see the module docstring for the rules."""
        data_dir = Path(data_dir)
        if not data_dir.is_dir():
            raise FileNotFoundError(f"data directory {data_dir}: not found")
        F = config.feature_dim
        mean = _load_stat(data_dir / "Mean.npy", F)
        std = _load_stat(data_dir / "Std.npy", F)
        if np.any(std <= MIN_STD):  # a tinier std turns any motion into inf once normalised
            raise ValueError(f"dataset normalisation file {data_dir / 'Std.npy'}: entries "
                             f"{np.flatnonzero(std <= MIN_STD)[:8].tolist()} are <= "
                             f"{MIN_STD:g}")
        std = feature_bias_std(std, config.feat_bias, joints_num=config.joints_num)
        ids = _read_split(data_dir, split)

        if config.category_file is not None:
            cmap = load_category_file(config.category_file)
        else:
            all_captions, _ = read_clip_captions(data_dir, fps=config.fps)
            cmap = derive_categories(all_captions, num_categories=config.num_categories)

        skipped: dict[str, list[tuple[str, str]]] = {r: [] for r in SKIP_REASONS}
        clips: list[Clip] = []
        unmapped = 0
        lo, hi = config.min_motion_length, config.max_clip_length

        def length_ok(cid: str, n: int) -> bool:
            if n < lo:
                skipped["too_short"].append((cid, f"{n} frames < min_motion_length={lo}"))
                return False
            if n >= hi:
                skipped["too_long"].append((cid, f"{n} frames >= max_clip_length={hi}"))
                return False
            return True

        for source in ids:
            motion = cls._read_motion(data_dir, source, F, skipped)
            if motion is None or not length_ok(source, motion.shape[0]):
                continue
            text_path = data_dir / "texts" / f"{source}.txt"
            if not text_path.is_file():
                skipped["no_captions"].append((source, f"no caption file {text_path}"))
                continue
            captions, errors = read_caption_file(text_path)
            for e in errors:
                skipped["bad_caption_line"].append((source, str(e)))
            if not captions:
                skipped["no_captions"].append((source, f"no valid caption line in {text_path}"))
                continue
            normalised = ((motion - mean) / std).astype(np.float32)
            for span, group in group_by_span(captions, config.fps).items():
                cid = clip_id(source, span)
                if span is None:
                    part = normalised
                else:
                    part = normalised[span[0] : span[1]]
                    if not length_ok(cid, part.shape[0]):
                        continue
                if cid not in cmap.clips:
                    unmapped += 1
                name = cmap.category_of(cid)
                clips.append(Clip(id=cid, source_id=source, motion=part, captions=tuple(group),
                                  category=name, category_id=cmap.id_of(name)))

        dataset = cls(clips=clips, mean=mean, std=std, config=config, split=split,
                      data_dir=data_dir, category_map=cmap, skipped=skipped, num_ids=len(ids),
                      unmapped=unmapped)
        if any(skipped.values()) or unmapped:
            logger.warning("%s", dataset.summary)
        return dataset

    @staticmethod
    def _read_motion(data_dir: Path, source: str, F: int,
                     skipped: dict[str, list[tuple[str, str]]]) -> np.ndarray | None:
        path = data_dir / "new_joint_vecs" / f"{source}.npy"
        if not path.is_file():
            skipped["missing_motion"].append((source, f"no motion file {path}"))
            return None
        try:
            motion = read_float_array(path, what="motion")
        except ValueError as e:
            skipped["unreadable_motion"].append((source, str(e)))
            return None
        if motion.ndim != 2 or motion.shape[1] != F:
            if motion.size == 0:
                skipped["empty"].append((source, f"{path}: shape {motion.shape}"))
            else:
                skipped["wrong_width"].append(
                    (source, f"{path}: expected shape [T, {F}], got {motion.shape}"))
            return None
        if motion.shape[0] == 0:
            skipped["empty"].append((source, f"{path}: 0 frames"))
            return None
        bad = ~np.all(np.isfinite(motion), axis=1)
        if bad.any():
            skipped["non_finite"].append(
                (source, f"{path}: NaN/inf in {int(bad.sum())} of {motion.shape[0]} frames"))
            return None
        huge = np.abs(motion).max(axis=1) > MAX_ABS
        if huge.any():
            skipped["non_finite"].append(
                (source, f"{path}: values beyond +-{MAX_ABS:g} in {int(huge.sum())} of "
                         f"{motion.shape[0]} frames"))
            return None
        return motion.astype(np.float32)

    # -- inspection ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, index: int) -> Clip:
        return self.clips[index]

    @property
    def num_categories(self) -> int:
        """Number of category ids (named categories plus `other`)."""
        return len(self.category_map.names)

    @property
    def summary(self) -> str:
        """One line: ids read, clips kept, skips by reason."""
        subclips = sum(1 for c in self.clips if c.id != c.source_id)
        skips = ", ".join(f"{r} {len(v)}" for r, v in self.skipped.items() if v) or "none"
        extra = f"; {self.unmapped} clips not in the category file -> other" if self.unmapped \
            else ""
        return (f"{self.config.dataset} {self.split} ({self.data_dir}): {self.num_ids} ids -> "
                f"{len(self.clips)} clips ({subclips} sub-clips), "
                f"{len(self.category_map.names)} categories; skipped: {skips}{extra}")

    def shortage(self) -> str:
        """Why there are too few clips, for an error's last words: clips kept, the longest,
        and every skip reason with its count and first case."""
        longest = f", the longest {int(self.lengths.max())} frames" if len(self) else ""
        reasons = [f"{r} {len(v)} (first: {v[0][1]})" for r, v in self.skipped.items() if v]
        skips = "; ".join(reasons) or "none"
        return (f"{len(self)} clips from {self.num_ids} ids in {self.split}.txt{longest}; "
                f"skipped: {skips}")

    # -- normalisation ------------------------------------------------------------------------

    def _stat(self, stat: np.ndarray, x) -> np.ndarray:
        # Explicit leading axes: `[..., F] * [F]` would trip jax_numpy_rank_promotion="raise".
        return stat.reshape((1,) * (x.ndim - 1) + (-1,))

    def normalize(self, x):
        """`(x - mean) / std` for features `[..., F]` (numpy or jax)."""
        return (x - self._stat(self.mean, x)) / self._stat(self.std, x)

    def denormalize(self, x):
        """`x * std + mean` for normalised features `[..., F]` (numpy or jax)."""
        return x * self._stat(self.std, x) + self._stat(self.mean, x)

    # -- VQ batches ---------------------------------------------------------------------------

    @staticmethod
    def _check_batch_size(batch_size: int) -> None:
        if not isinstance(batch_size, int | np.integer) or batch_size < 1:
            raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")

    def _check_windows(self) -> None:
        if self.window_indices.size == 0:
            raise ValueError(f"dataset {self.split}: no clip has >= window_size="
                             f"{self.config.window_size} frames; {self.shortage()}")

    def vq_batch(self, seed: int, step: int, batch_size: int) -> dict[str, np.ndarray]:
        """Random windows: `motion [B, W, F]` float32, `category [B]` int32, `index [B]`,
        `start [B]`; uniform over all window positions of all long-enough clips."""
        self._check_batch_size(batch_size)
        self._check_windows()
        rng = step_rng(seed, step, _STREAM_VQ)
        flat = rng.integers(0, int(self._window_counts.sum()), size=batch_size)
        ends = np.cumsum(self._window_counts)
        which = np.searchsorted(ends, flat, side="right")
        starts = flat - (ends[which] - self._window_counts[which])
        return self._windows(self.window_indices[which], starts)

    def vq_batch_from_indices(self, indices: np.ndarray, seed: int, step: int
                              ) -> dict[str, np.ndarray]:
        """Windows of the given clips (indices into the dataset), each at its own random start."""
        indices = np.asarray(indices)
        if indices.ndim != 1 or not np.issubdtype(indices.dtype, np.integer):
            raise ValueError(f"indices: expected a 1-D integer array, got shape {indices.shape} "
                             f"dtype {indices.dtype}")
        if indices.size and (indices.min() < 0 or indices.max() >= len(self)):
            raise ValueError(f"indices: expected values in [0, {len(self)}), got "
                             f"[{indices.min()}, {indices.max()}]")
        short = indices[self.lengths[indices] < self.config.window_size]
        if short.size:
            raise ValueError(f"indices: clip {self.clips[short[0]].id!r} has "
                             f"{self.lengths[short[0]]} frames < window_size="
                             f"{self.config.window_size}; sample from dataset.window_indices")
        rng = step_rng(seed, step, _STREAM_WINDOWS)
        starts = rng.integers(0, self.lengths[indices] - self.config.window_size + 1)
        return self._windows(indices, starts)

    def vq_category_batch(self, seed: int, step: int, batch_size: int, *,
                          cycle_length: int = 2, group_size: int | None = None,
                          layout: Layout = "category") -> dict[str, np.ndarray]:
        """`vq_batch_from_indices` of a `sampler.category_batch` over the clips long enough for
        a window, plus `cycles [P, L]` int32 (batch-local)."""
        self._check_windows()
        local, cycles = category_batch(
            self.categories[self.window_indices], batch_size, seed=seed, step=step,
            cycle_length=cycle_length, group_size=group_size, layout=layout)
        batch = self.vq_batch_from_indices(self.window_indices[local], seed, step)
        batch["cycles"] = cycles
        return batch

    def _windows(self, indices: np.ndarray, starts: np.ndarray) -> dict[str, np.ndarray]:
        W = self.config.window_size
        motion = np.stack([self.clips[i].motion[s : s + W] for i, s in zip(indices, starts,
                                                                            strict=True)])
        return {"motion": motion.astype(np.float32), "category": self.categories[indices],
                "index": indices.astype(np.int64), "start": np.asarray(starts, np.int64)}

    # -- text-motion batches ------------------------------------------------------------------

    def _epoch_permutation(self, seed: int, epoch: int) -> np.ndarray:
        key = (seed, epoch)
        if key not in self._epoch_cache:
            if len(self._epoch_cache) > 4:
                self._epoch_cache.clear()
            self._epoch_cache[key] = step_rng(seed, epoch, _STREAM_EPOCH).permutation(len(self))
        return self._epoch_cache[key]

    def text_motion_batch(self, seed: int, step: int, batch_size: int) -> dict:
        """`motion [B, 196, F]` zero-padded, `length [B]` int32, `caption` list[str], `tokens`
        list of token tuples, `category [B]` int32, `index [B]`; clips of a per-epoch
        permutation (`(seed, step)` decides everything)."""
        self._check_batch_size(batch_size)
        if len(self) == 0:
            raise ValueError(f"dataset {self.split}: no clips")
        rng = step_rng(seed, step, _STREAM_TEXT)  # also validates seed and step
        positions = step * batch_size + np.arange(batch_size)
        indices = np.asarray([self._epoch_permutation(seed, int(p // len(self)))[p % len(self)]
                              for p in positions], np.int64)
        choices = [int(rng.integers(len(self.clips[i].captions))) for i in indices]
        lengths = self._cut_lengths(indices)
        starts = rng.integers(0, self.lengths[indices] - lengths + 1)
        return self._text_batch(indices, choices, lengths, starts)

    def iter_batches(self, batch_size: int, *, seed: int = 0, drop_last: bool = False,
                     order: np.ndarray | None = None) -> Iterator[dict]:
        """The split in fixed order (or in `order`, a permutation of the clip indices), as
        `text_motion_batch` dicts; crops start at frame 0 and the caption of each clip is fixed
        by `seed`. The last batch is smaller unless `drop_last`."""
        self._check_batch_size(batch_size)
        rng = step_rng(seed, 0, _STREAM_EVAL)
        choices = [int(rng.integers(len(c.captions))) for c in self.clips]
        if order is None:
            order = np.arange(len(self), dtype=np.int64)
        order = np.asarray(order, np.int64)
        if sorted(order.tolist()) != list(range(len(self))):
            raise ValueError(f"order: expected a permutation of range({len(self)})")
        stop = len(self) - len(self) % batch_size if drop_last else len(self)
        for first in range(0, stop, batch_size):
            indices = order[first:min(first + batch_size, len(self))]
            lengths = self._cut_lengths(indices)
            yield self._text_batch(indices, [choices[i] for i in indices], lengths,
                                   np.zeros_like(lengths))

    def _cut_lengths(self, indices: np.ndarray) -> np.ndarray:
        unit = self.config.unit_length
        return np.minimum(self.lengths[indices] // unit * unit, self.config.max_motion_length)

    def _text_batch(self, indices, choices, lengths, starts) -> dict:
        B, T, F = len(indices), self.config.max_motion_length, self.config.feature_dim
        motion = np.zeros((B, T, F), np.float32)
        for b, (i, n, s) in enumerate(zip(indices, lengths, starts, strict=True)):
            motion[b, :n] = self.clips[i].motion[s : s + n]
        captions = [self.clips[i].captions[k] for i, k in zip(indices, choices, strict=True)]
        return {"motion": motion, "length": lengths.astype(np.int32),
                "caption": [c.text for c in captions], "tokens": [c.tokens for c in captions],
                "category": self.categories[indices], "index": indices}
