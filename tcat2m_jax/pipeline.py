"""The Python API: load a trained run, turn text into motion, edit, make long sequences.

    pipe = tcat2m_jax.load("runs/demo/run")
    motions = pipe.generate(["a person walks forward"], lengths=[120], seed=0)
    motions.joints[0]      # [T, J, 3] metres, y up
    motions.save("out/")   # features .npy, joints .npy, .gif animation, .bvh

Generation (docs/design.md section 5) is one jitted function per token-length bucket: base-layer
MaskGIT decoding with classifier-free guidance (`ops.sampling.masked_decode`, the conditioned and
unconditioned passes in one batched call), residual layers 1..Q-1 (`ops.sampling.residual_decode`),
the VQ decoder and KCB, de-normalisation and `recover_from_ric`. Requests are grouped by length
into buckets of `BUCKET` tokens, so a batch of short motions does not pay for 49 tokens.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.config import (
    MAX_PROMPT_CHARS,
    Config,
    GenerationConfig,
    check_num_samples,
    check_prompt,
    check_seed,
)
from tcat2m_jax.motion import recover_from_ric
from tcat2m_jax.nn.own_length import independent_rows, map_at_lengths
from tcat2m_jax.ops.sampling import masked_decode, masked_inpaint, residual_decode
from tcat2m_jax.store.run_dir import check_stage_configs, load_run, read_run_config

BUCKET = 8  # tokens (32 frames)
__all__ = ["BUCKET", "MAX_PROMPT_CHARS", "Motions", "Pipeline", "check_prompt",
           "check_stage_configs", "load", "read_run_config"]


@dataclass(frozen=True, eq=False)
class Motions:
    """Generated motions. Arrays are padded to the longest; `lengths` gives each one's frames."""

    texts: list[str]
    lengths: np.ndarray  # [B] frames
    features: np.ndarray  # [B, T, F] de-normalised HumanML3D/KIT features (0 past the length)
    joints: np.ndarray  # [B, T, J, 3] metres
    codes: np.ndarray  # [B, N, Q] RVQ codes (-1 past the length)
    fps: float
    skeleton: str

    def __len__(self) -> int:
        return len(self.texts)

    def motion(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """`(features [T_i, F], joints [T_i, J, 3])` of sample `i`, cut to its length."""
        n = int(self.lengths[i])
        return self.features[i, :n], self.joints[i, :n]

    def save(self, out_dir: str | Path, *, render: bool = True, bvh: bool = True,
             prefix: str = "sample", overwrite: bool = False, formats=None,
             body_model=None, **export_options) -> list[dict[str, str]]:
        """Write `PREFIXii_SLUG.npy` (features), `_joints.npy`, `.gif`, `.bvh` and merge their
        entries into `index.json` (`export/folder.py`); returns the entries written now.

        `formats` (e.g. `"bvh,smpl,mesh,gif,mp4,npy"`, `export/__init__.py`) replaces the
        `render` / `bvh` switches; `body_model` (a path to an SMPL-family `.npz` or a loaded
        `BodyModel`) is needed for "mesh"; `export_options` (`names`, `branches`, `scale`, `up`,
        `gender`, `clean_feet`, `keep_root`) are those of `export.EXPORT_OPTIONS`.
        FileExistsError before anything is written when one of the files exists, unless
        `overwrite`; each motion's files are written all or nothing."""
        from tcat2m_jax.export import (
            check_export_options,
            export_motion,
            parse_formats,
        )
        from tcat2m_jax.export.folder import check_bundle, merge_index, sample_stem

        if formats is None:
            formats = ("npy",) + ("gif",) * render + ("bvh",) * bvh
        formats = parse_formats(formats)
        export_options = check_export_options(**export_options)
        if isinstance(body_model, (str, Path)):
            from tcat2m_jax.motion.body_model import load_body_model

            body_model = load_body_model(body_model)
        if "mesh" in formats and body_model is None:
            raise ValueError("formats 'mesh': needs body_model (an SMPL / SMPL-H / SMPL-X .npz)")
        # Nothing is written before every file is checked: none exists unless `overwrite`,
        # none leaves `out_dir`, a damaged index is refused.
        out = check_bundle(out_dir, self.texts, prefix=prefix, formats=formats,
                           overwrite=overwrite)
        out.mkdir(parents=True, exist_ok=True)  # OUT itself may be a symlink: the user's choice
        written = []
        try:
            for i, text in enumerate(self.texts):
                features, joints = self.motion(i)
                stem = sample_stem(out, prefix, i, text)
                written.append(export_motion(stem, joints=joints, features=features,
                                             formats=formats, skeleton=self.skeleton,
                                             fps=self.fps, text=text, body_model=body_model,
                                             **export_options))
        finally:  # the motions written before an error are listed too
            if written:
                merge_index(out, written)
        return written


def _bucket(tokens: int, n_max: int) -> int:
    return min(n_max, BUCKET * math.ceil(tokens / BUCKET))


class Pipeline:
    """A trained run: tokenizer, masked + residual transformers, length estimator, text encoder."""

    def __init__(self, *, config: Config, vq_model, codebook: jax.Array, mask_model, res_model,
                 length_model=None, text_encoder):
        self.config = config
        self.text_encoder = text_encoder
        self.codebook = jnp.asarray(codebook)
        self._vq = nnx.split(vq_model)
        self._mask = nnx.split(mask_model)
        self._res = nnx.split(res_model)
        self._length = None if length_model is None else nnx.split(length_model)
        self.num_codes = mask_model.num_codes
        self.num_quantizers = int(self.codebook.shape[0])
        data = config.data
        self.unit = data.unit_length
        self.n_max = data.max_motion_length // data.unit_length
        self.mean = np.asarray(vq_model.mean[...])
        self.std = np.asarray(vq_model.std[...])

    @property
    def vq_model(self):
        """The tokenizer (`RVQVAE`, eval mode); `self.codebook` [Q, K, D] its codebooks."""
        return nnx.merge(*self._vq)

    # -- inputs ------------------------------------------------------------------------------

    def _check_texts(self, texts: Sequence[str] | str) -> list[str]:
        if isinstance(texts, str):
            texts = [texts]
        texts = list(texts)
        if not texts:
            raise ValueError("texts: expected at least one prompt, got an empty list")
        for i, t in enumerate(texts):
            check_prompt(t, name=f"texts[{i}]")
        return texts

    def check_length(self, frames, *, name: str = "length") -> int:
        """Round to the nearest multiple of 4 frames and check [min, max] motion length."""
        return self.config.data.check_frames(frames, name=name)

    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        return np.asarray(self.text_encoder.encode(list(texts))[2], np.float32)

    def estimate_lengths(self, cond: np.ndarray, key: jax.Array) -> np.ndarray:
        """Frames per prompt sampled from the length estimator, clipped to the valid range."""
        if self._length is None:
            raise ValueError("lengths: this run has no trained length estimator "
                             "(`tcat2m train-length`); pass lengths explicitly")
        frames = np.asarray(_estimate(self._length, jnp.asarray(cond), key, unit=self.unit))
        data = self.config.data
        return np.clip(frames, data.min_motion_length, data.max_motion_length).astype(np.int32)

    # -- generation --------------------------------------------------------------------------

    def settings(self, *, steps: int | None = None, cond_scale: float | None = None,
                 res_cond_scale: float | None = None, temperature: float | None = None,
                 topk_ratio: float | None = None, gumbel_sample: bool | None = None,
                 choice_temperature: float | None = None) -> GenerationConfig:
        """The run's generation settings (`config.generation`: the paper's unless the run's
        config says otherwise) with the given ones replaced; None keeps a setting.

        steps: MaskGIT iterations of the base layer (10); cond_scale: classifier-free guidance
        of the masked transformer (4, KIT 2); res_cond_scale: guidance of the residual one (5);
        temperature: sampling temperature, 0 takes the most likely code (1); topk_ratio: the
        fraction of the smallest logits filtered out before sampling (0.9); gumbel_sample:
        base-layer codes by Gumbel-max (True) or `jax.random.categorical` (False);
        choice_temperature: annealed Gumbel noise on the confidences that decide which tokens a
        step keeps, 0 keeps the most confident (MoMask's, 0; MaskGIT's 4.5)."""
        if gumbel_sample is not None and not isinstance(gumbel_sample, bool | np.bool_):
            raise ValueError(f"gumbel_sample: expected True or False, got {gumbel_sample!r}")
        changes = {"steps": steps, "cond_scale": cond_scale, "res_cond_scale": res_cond_scale,
                   "temperature": temperature, "topk_ratio": topk_ratio,
                   "choice_temperature": choice_temperature}
        changes = {k: v for k, v in changes.items() if v is not None}
        for name, value in changes.items():
            if isinstance(value, bool) or not isinstance(value, int | float | np.number) \
                    or not math.isfinite(value):
                raise ValueError(f"{name}: expected a finite number, got {value!r}")
        if "steps" in changes and int(changes["steps"]) != changes["steps"]:
            raise ValueError(f"steps: expected an integer, got {changes['steps']!r}")
        changes = {k: int(v) if k == "steps" else float(v) for k, v in changes.items()}
        if gumbel_sample is not None:
            changes["gumbel_sample"] = bool(gumbel_sample)
        try:
            return dataclasses.replace(self.config.generation, **changes)
        except ValueError as e:  # "config generation.steps: expected >= 1, got 0" -> "steps: ..."
            raise ValueError(str(e).removeprefix("config generation.")) from None

    def _sample_codes(self, key, cond, tokens, *, seq_len, g: GenerationConfig, codes=None,
                      fixed=None):
        tokens = np.asarray(tokens, np.int32)
        return _sample(self._mask, self._res, key, jnp.asarray(cond), jnp.asarray(tokens),
                       None if codes is None else jnp.asarray(codes),
                       None if fixed is None else jnp.asarray(fixed),
                       equal_lengths=bool(np.all(tokens == tokens[0])),
                       seq_len=seq_len, generation=g, num_quantizers=self.num_quantizers,
                       num_codes=self.num_codes)

    def _decode(self, codes: np.ndarray, tokens) -> np.ndarray:
        """codes [B, N, Q] (-1 past the length), tokens [B] -> de-normalised features
        [B, 4N, F], each row decoded at its own length (`nn.own_length`), 0 past it."""
        feats = map_at_lengths(lambda c: _decode(self._vq, self.codebook, jnp.asarray(c)),
                               codes, tokens, ratio=self.unit,
                               rows_independent=independent_rows(self.config.vq))
        t = np.arange(feats.shape[1])[None, :, None]
        return np.where(t < np.asarray(tokens).reshape(-1, 1, 1) * self.unit,
                        feats * self.std + self.mean, 0.0).astype(np.float32)

    def _tokenize(self, norm: np.ndarray, frames) -> np.ndarray:
        """Normalised features [B, T, F] valid up to frames [B] (multiples of 4) -> codes
        [B, T/4, Q], each row tokenized at its own length, -1 past it."""
        return map_at_lengths(lambda x: _tokenize(self._vq, self.codebook, jnp.asarray(x)),
                              norm, frames, ratio=Fraction(1, self.unit), fill=-1)

    def _finish(self, texts, frames, codes, feats) -> Motions:
        frames = np.asarray(frames, np.int32)
        t = np.arange(feats.shape[1])
        feats = np.where((t[None, :] < frames[:, None])[..., None], feats, 0.0)
        joints = np.asarray(recover_from_ric(jnp.asarray(feats, jnp.float32),
                                             self.config.data.joints_num))
        return Motions(texts=list(texts), lengths=frames, features=feats.astype(np.float32),
                       joints=joints, codes=codes, fps=self.config.data.fps,
                       skeleton=self.config.data.dataset)

    def generate(self, texts: Sequence[str] | str, lengths: Sequence[float] | None = None, *,
                 seed: int = 0, num_samples: int = 1, **settings) -> Motions:
        """Motions for `texts` (each repeated `num_samples` times), `lengths` in frames or None
        (sampled from the length estimator). `settings`: generation settings to change for this
        call (`steps`, `cond_scale`, `res_cond_scale`, `temperature`, `topk_ratio`,
        `choice_temperature`; see
        `Pipeline.settings`)."""
        g = self.settings(**settings)
        texts = self._check_texts(texts)
        seed = check_seed(seed)
        num_samples = check_num_samples(num_samples, len(texts))
        if lengths is not None:
            lengths = list(lengths) if not isinstance(lengths, (int, float)) else [lengths]
            if len(lengths) != len(texts):
                raise ValueError(f"lengths: expected {len(texts)} values (one per prompt), got "
                                 f"{len(lengths)}")
            lengths = [self.check_length(x, name=f"lengths[{i}]") for i, x in enumerate(lengths)]
        texts = [t for t in texts for _ in range(num_samples)]
        key = jax.random.key(seed)
        cond = self.encode_text(texts)
        if lengths is None:
            frames = self.estimate_lengths(cond, jax.random.fold_in(key, 1))
        else:
            frames = np.repeat(np.asarray(lengths, np.int32), num_samples)
        codes, feats = self.generate_from_features(cond, frames, key=key, settings=g)
        return self._finish(texts, frames, codes, feats)

    def generate_from_features(self, cond: np.ndarray, frames: np.ndarray, *,
                               key: jax.Array, bucket: bool = True,
                               settings: GenerationConfig | None = None
                               ) -> tuple[np.ndarray, np.ndarray]:
        """Text features cond [B, E] and frames [B] (multiples of 4) -> (codes [B, N, Q] with
        -1 past each length, de-normalised features [B, 4N, F]).

        Rows are grouped by length into buckets of `BUCKET` tokens; each bucket runs the
        transformers only over its own length (`bucket=False`: every row at the full 49
        tokens, the reference the benchmark compares against). `settings`: the generation
        settings (default: the run's)."""
        g = self.config.generation if settings is None else settings
        tokens = np.asarray(frames, np.int32) // self.unit
        codes = np.full((len(tokens), self.n_max, self.num_quantizers), -1, np.int32)
        if bucket:
            buckets = np.asarray([_bucket(int(t), self.n_max) for t in tokens])
        else:
            buckets = np.full(len(tokens), self.n_max)
        for n in np.unique(buckets):  # one compiled program per bucket, not per length
            rows = np.flatnonzero(buckets == n)
            c = self._sample_codes(jax.random.fold_in(key, int(n)), cond[rows], tokens[rows],
                                   seq_len=int(n), g=g)
            codes[rows, :n] = np.asarray(c)
        codes = np.where(np.arange(self.n_max)[None, :, None] < tokens[:, None, None], codes, -1)
        return codes, self._decode(codes, tokens)

    def _motion_batch(self, features, frames) -> tuple[np.ndarray, np.ndarray]:
        """`features` [B, T, F] (T a multiple of 4) and `frames` [B] (multiples of 4 in
        [4, T]) checked: (features float32, frames int32)."""
        feats = np.asarray(features, np.float32)
        frames = np.asarray(frames)
        if feats.ndim != 3 or feats.shape[1] % self.unit or feats.shape[2] != self.mean.shape[-1]:
            raise ValueError(f"features: expected [B, T, {self.mean.shape[-1]}] with T a "
                             f"multiple of {self.unit}, got {feats.shape}")
        if (frames.shape != (feats.shape[0],) or not np.issubdtype(frames.dtype, np.integer)
                or np.any(frames % self.unit) or np.any(frames < self.unit)
                or np.any(frames > feats.shape[1])):
            raise ValueError(f"frames: expected {feats.shape[0]} integers, multiples of "
                             f"{self.unit} in [{self.unit}, {feats.shape[1]}], got {frames}")
        return feats, frames.astype(np.int32)

    def reconstruct(self, features: np.ndarray, frames: np.ndarray) -> Motions:
        """The tokenizer's reconstruction of motions `features` [B, T, F] (de-normalised, T a
        multiple of 4, row b valid up to `frames[b]`, multiples of 4): each row tokenized and
        decoded at its own length. What the codes keep of a motion (the ceiling of
        generation); `Motions.codes` holds the codes, -1 past each length."""
        feats, frames = self._motion_batch(features, frames)
        codes = self._tokenize((feats - self.mean) / self.std, frames)
        return self._finish([""] * len(frames), frames, codes,
                            self._decode(codes, frames // self.unit))

    def residuals_from_base(self, cond: np.ndarray, features: np.ndarray, frames: np.ndarray,
                            *, key: jax.Array, settings: GenerationConfig | None = None
                            ) -> Motions:
        """The residual transformer alone: the base layer of `features` [B, T, F] (de-normalised,
        as for `reconstruct`) as the tokenizer codes it, residual layers 1..Q-1 generated from
        text features `cond` [B, E], decoded at each row's length. `Motions.codes` [B, T/4, Q]
        (-1 past each length): generation with the masked transformer's part replaced by the
        ground truth's tokens, which isolates it."""
        g = self.config.generation if settings is None else settings
        feats, frames = self._motion_batch(features, frames)
        tokens = frames // self.unit
        base = self._tokenize((feats - self.mean) / self.std, frames)[..., 0]  # -1 past lengths
        valid = np.arange(base.shape[1])[None, :] < tokens[:, None]
        codes = np.asarray(_residuals(self._res, key, jnp.asarray(cond), jnp.asarray(base),
                                      jnp.asarray(tokens), generation=g,
                                      num_quantizers=self.num_quantizers,
                                      num_codes=self.num_codes))
        codes = np.where(valid[..., None], codes, -1)
        return self._finish([""] * len(frames), frames, codes, self._decode(codes, tokens))

    def edit(self, features: np.ndarray, text: str, *, start: int, end: int,
             seed: int = 0, **settings) -> Motions:
        """Regenerate frames [start, end) of `features` ([T, F], de-normalised) from `text`.

        The result has all T frames: those outside [start, end) are the input's, exactly. The
        transformers see one window of W = min(T // 4 * 4, max_motion_length) frames that holds
        the range (the first such window that starts at frame 0 or ends at `end`); its tokens
        outside the range are kept exactly and are the result's `codes` [1, W / 4, Q]. The
        range must fit in one window (`end - start <= W`). `settings` as for `generate`.
        """
        g = self.settings(**settings)
        (text,) = self._check_texts([text])
        seed = check_seed(seed)
        data = self.config.data
        features = _real_features(features, data.feature_dim)
        total = features.shape[0]
        window = min(total // self.unit * self.unit, data.max_motion_length)
        if window < data.min_motion_length:
            raise ValueError(f"features: {total} frames, expected at least "
                             f"{data.min_motion_length}")
        for name, value in (("start", start), ("end", end)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"{name}: expected an integer frame, got {value!r}")
        if not (0 <= start < end <= total):
            raise ValueError(f"start/end: expected 0 <= start < end <= {total} (the motion's "
                             f"frames), got start={start}, end={end}")
        if end - start > window:
            raise ValueError(f"start/end: the edited range has {end - start} frames, at most "
                             f"{window} fit in one generation window (max_motion_length="
                             f"{data.max_motion_length})")
        first = max(0, end - window)  # the window [first, first + window) holds the range
        tokens = window // self.unit
        norm = (features[first:first + window] - self.mean) / self.std
        codes = np.asarray(_tokenize(self._vq, self.codebook, jnp.asarray(norm[None])))
        t0, t1 = (start - first) // self.unit, -(-(end - first) // self.unit)
        fixed = np.ones((1, tokens), bool)
        fixed[0, t0:t1] = False
        cond = self.encode_text([text])
        new = np.asarray(self._sample_codes(jax.random.key(seed), cond, np.asarray([tokens]),
                                            seq_len=tokens, g=g, codes=codes, fixed=fixed))
        new = np.where(fixed[..., None], codes, new)  # token-exact outside the range
        decoded = self._decode(new, [tokens])[0]
        feats = features.copy()
        feats[start:end] = decoded[start - first:end - first]
        return self._finish([text], [total], new, feats[None])

    def generate_long(self, texts: Sequence[str], lengths: Sequence[float], *, seed: int = 0,
                      transition_tokens: int = 2, **settings) -> Motions:
        """One motion from several prompts: segments generated per prompt, then
        `transition_tokens` tokens between consecutive segments inpainted (conditioned on the
        mean text feature of the two neighbours), then residual layers and decoding of the whole.
        `settings` as for `generate`.
        """
        g = self.settings(**settings)
        texts = self._check_texts(texts)
        seed = check_seed(seed)
        lengths = [lengths] if isinstance(lengths, int | float) else list(lengths)
        if len(lengths) != len(texts):
            raise ValueError(f"lengths: expected {len(texts)} values, got {len(lengths)}")
        if transition_tokens < 1:
            raise ValueError(f"transition_tokens: expected >= 1, got {transition_tokens}")
        frames = [self.check_length(x, name=f"lengths[{i}]") for i, x in enumerate(lengths)]
        seg = self.generate(texts, frames, seed=seed, **settings)
        cond = self.encode_text(texts)
        pieces, fixed_parts = [], []
        for i, f in enumerate(frames):
            if i:
                pieces.append(np.zeros(transition_tokens, np.int32))
                fixed_parts.append(np.zeros(transition_tokens, bool))
            pieces.append(seg.codes[i, : f // self.unit, 0])
            fixed_parts.append(np.ones(f // self.unit, bool))
        base = np.concatenate(pieces)[None]
        fixed = np.concatenate(fixed_parts)[None]
        total = base.shape[1]
        key = jax.random.fold_in(jax.random.key(seed), 7)
        mean_cond = cond.mean(axis=0, keepdims=True)
        base = np.asarray(_inpaint_base(self._mask, key, jnp.asarray(mean_cond),
                                        jnp.asarray(base), jnp.asarray(fixed),
                                        jnp.asarray([total]), generation=g))
        codes = np.asarray(_residuals(self._res, jax.random.fold_in(key, 1),
                                      jnp.asarray(mean_cond), jnp.asarray(base),
                                      jnp.asarray([total]), generation=g,
                                      num_quantizers=self.num_quantizers,
                                      num_codes=self.num_codes))
        codes = np.where(codes >= self.num_codes, -1, codes)
        feats = self._decode(codes, [total])
        return self._finish([" / ".join(texts)], [total * self.unit], codes, feats)


def _real_features(features, feature_dim: int) -> np.ndarray:
    """`features` as float32 [T, feature_dim]; ValueError for another shape, a complex or
    non-numeric dtype, or NaN/inf."""
    array = np.asarray(features)
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"features: dtype {array.dtype}, expected real numbers (a complex "
                         "motion is not cut to its real part)")
    if array.ndim != 2 or array.shape[1] != feature_dim:
        raise ValueError(f"features: expected [T, {feature_dim}] motion features, got shape "
                         f"{array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("features: contains NaN or inf")
    return array.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# jitted pieces (modules passed as (graphdef, state) so weights are arguments, not constants)


@functools.partial(jax.jit, static_argnames=("unit",))
def _estimate(split, cond, key, *, unit):
    from tcat2m_jax.nn.length_estimator import lengths_from_logits

    model = nnx.merge(*split)
    return lengths_from_logits(key, model(cond), unit_length=unit)


@jax.jit
def _tokenize(split, codebook, motion):
    return nnx.merge(*split).tokenize(motion, codebook)


@jax.jit
def _decode(split, codebook, codes):
    return nnx.merge(*split).decode_codes(codes, codebook)


@functools.partial(jax.jit, static_argnames=("generation",))
def _inpaint_base(mask_split, key, cond, codes, fixed, lengths, *, generation: GenerationConfig):
    mask_model = nnx.merge(*mask_split)
    return masked_inpaint(key, mask_model.decode_fn(cond), codes, fixed, lengths,
                          **generation.base_kwargs())


@functools.partial(jax.jit, static_argnames=("generation", "num_quantizers", "num_codes"))
def _residuals(res_split, key, cond, base, lengths, *, generation: GenerationConfig,
               num_quantizers, num_codes):
    res_model = nnx.merge(*res_split)
    return residual_decode(key, res_model.decode_fn(cond), base, lengths,
                           num_quantizers=num_quantizers, num_codes=num_codes,
                           **generation.residual_kwargs())


@functools.partial(jax.jit, static_argnames=(
    "seq_len", "generation", "num_quantizers", "num_codes", "equal_lengths"))
def _sample(mask_split, res_split, key, cond, tokens, codes, fixed, *, seq_len,
            generation: GenerationConfig, num_quantizers, num_codes, equal_lengths):
    """Base codes by MaskGIT (or inpainting when `fixed` is given), then residual layers.
    Returns codes [B, seq_len, Q] with -1 at padded positions. `generation`: the settings (a
    static argument: one compiled program per setting). `equal_lengths`: all `tokens` are equal
    (checked by the caller on the host), see `masked_decode`."""
    mask_model = nnx.merge(*mask_split)
    k_base, k_res = jax.random.split(key)
    if fixed is None:
        base = masked_decode(k_base, mask_model.decode_fn(cond), tokens, seq_len=seq_len,
                             equal_lengths=equal_lengths, **generation.base_kwargs())
    else:
        base = masked_inpaint(k_base, mask_model.decode_fn(cond), codes[..., 0], fixed, tokens,
                              **generation.base_kwargs())
    all_codes = _residuals(res_split, k_res, cond, base, tokens, generation=generation,
                           num_quantizers=num_quantizers, num_codes=num_codes)
    valid = jnp.arange(seq_len)[None, :] < tokens[:, None]
    return jnp.where(valid[..., None], all_codes, -1)


def load(run_dir: str | Path, *, text_encoder=None) -> Pipeline:
    """A `Pipeline` for the trained run in `run_dir` (after train-vq, train-mask, train-res;
    train-length optional), read by `store.run_dir.load_run`."""
    run = load_run(run_dir, text_encoder=text_encoder)
    return Pipeline(config=run.config, vq_model=run.vq_model, codebook=run.codebooks.codebook,
                    mask_model=run.mask_model, res_model=run.res_model,
                    length_model=run.length_model, text_encoder=run.text_encoder)
