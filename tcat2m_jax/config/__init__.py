"""Frozen, keyword-only configuration dataclasses.

One dataclass per concern; `Config` composes them. `configs/*.py` expose `get_config()` that
build a `Config` (paper defaults here, overridden per setup there). Every field is validated at
construction so that a bad config fails at load time with the field's name, not deep in a jit.

Defaults follow the paper (docs/design.md sections 3-5). Switches named `official_*` reproduce the
behaviours of the released PyTorch code listed in docs/design.md section 6.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from tcat2m_jax.config.tcc import TCCLoss


def _check(cond: bool, section: str, name: str, expected: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"config {section}.{name}: expected {expected}, got {value!r}")


def check_optimizer_fields(cfg: Any, section: str) -> None:
    """The optimizer fields every training section has (`train/optimizer.py`), validated."""
    _check(cfg.learning_rate > 0, section, "learning_rate", "> 0", cfg.learning_rate)
    _check(cfg.warmup_steps >= 0, section, "warmup_steps", ">= 0", cfg.warmup_steps)
    _check(list(cfg.lr_milestones) == sorted(cfg.lr_milestones)
           and all(m >= 0 for m in cfg.lr_milestones), section, "lr_milestones",
           "increasing steps >= 0", cfg.lr_milestones)
    _check(0.0 < cfg.lr_gamma <= 1.0, section, "lr_gamma", "in (0, 1]", cfg.lr_gamma)
    for name in ("adam_b1", "adam_b2"):
        _check(0.0 <= getattr(cfg, name) < 1.0, section, name, "in [0, 1)", getattr(cfg, name))
    _check(cfg.weight_decay is None or cfg.weight_decay >= 0, section, "weight_decay",
           "None (Adam) or >= 0 (AdamW)", cfg.weight_decay)
    for name in ("grad_clip_value", "grad_clip_norm"):
        value = getattr(cfg, name)
        _check(value is None or value > 0, section, name, "None (off) or > 0", value)


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    """Dataset layout and clip filters (docs/design.md section 2)."""

    dataset: Literal["humanml3d", "kit"] = "humanml3d"
    joints_num: int = 22
    feature_dim: int = 263
    fps: float = 20.0
    min_motion_length: int = 40  # KIT: 24
    max_motion_length: int = 196  # clips are padded to this for the transformers (49 tokens)
    max_clip_length: int = 200  # longer clips are dropped
    unit_length: int = 4  # frames per token
    window_size: int = 64  # VQ training windows
    num_categories: int = 110  # KIT: 52
    category_file: str | None = None  # user-supplied id -> category JSON mapping
    # Root and foot-contact dims weigh this much more in normalised space (MoMask: 5).
    feat_bias: float = 1.0

    def __post_init__(self):
        _check(self.dataset in ("humanml3d", "kit"), "data", "dataset", "'humanml3d' or 'kit'",
               self.dataset)
        _check(self.joints_num in (21, 22), "data", "joints_num", "21 or 22", self.joints_num)
        _check(self.feature_dim == 12 * self.joints_num - 1, "data", "feature_dim",
               f"12*joints_num-1 = {12 * self.joints_num - 1}", self.feature_dim)
        _check(self.unit_length > 0, "data", "unit_length", "> 0", self.unit_length)
        _check(self.window_size % self.unit_length == 0, "data", "window_size",
               f"a multiple of unit_length={self.unit_length}", self.window_size)
        _check(0 < self.min_motion_length <= self.max_motion_length, "data",
               "min_motion_length", "0 < min <= max_motion_length", self.min_motion_length)
        _check(self.num_categories >= 1, "data", "num_categories", ">= 1", self.num_categories)
        _check(self.fps > 0, "data", "fps", "> 0", self.fps)
        _check(self.feat_bias > 0, "data", "feat_bias", "> 0", self.feat_bias)
        _check(self.max_clip_length > self.min_motion_length, "data", "max_clip_length",
               f"> min_motion_length={self.min_motion_length}", self.max_clip_length)

    def check_frames(self, frames, *, name: str = "length") -> int:
        """A requested motion length: rounded to the nearest multiple of `unit_length` and
        checked against [min_motion_length, max_motion_length]; ValueError naming `name`."""
        import math

        try:
            value = float(frames)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{name}: expected a number of frames, got {frames!r}") from None
        if isinstance(frames, bool) or not math.isfinite(value):
            raise ValueError(f"{name}: expected a finite number of frames, got {frames!r}")
        rounded = int(round(value / self.unit_length)) * self.unit_length
        lo, hi = self.min_motion_length, self.max_motion_length
        if not lo <= rounded <= hi:
            raise ValueError(
                f"{name}: {frames!r} frames (rounded to {rounded}) is outside [{lo}, {hi}] "
                f"frames ({lo / self.fps:.1f}-{hi / self.fps:.1f} s at {self.fps:g} fps)")
        return rounded


@dataclass(frozen=True, kw_only=True)
class TCCConfig(TCCLoss):
    """Temporal cycle-consistency loss (docs/design.md section 4): the loss's hyper-parameters
    (`ops.tcc_terms.TCCLoss`: loss_type, similarity, temperature, label_smoothing,
    variance_lambda, huber_delta, normalize_indices, normalize_embeddings; passed as they are to
    `ops.tcc.alignment_loss`) and how the training batch forms its cycles."""

    cycle_length: int = 2
    # "category": cycles within a category from the sampler (paper);
    # "all_pairs": every ordered pair i != j of the batch (official code).
    layout: Literal["category", "all_pairs"] = "category"

    def __post_init__(self):
        try:
            super().__post_init__()
        except ValueError as e:  # "temperature: expected > 0, ..." -> "config tcc.temperature..."
            raise ValueError(f"config tcc.{e}") from None
        _check(self.cycle_length >= 2, "tcc", "cycle_length", ">= 2", self.cycle_length)
        _check(self.layout in ("category", "all_pairs"), "tcc", "layout",
               "'category' or 'all_pairs'", self.layout)


@dataclass(frozen=True, kw_only=True)
class VQConfig:
    """TCaS-VQ-VAE architecture (docs/design.md section 3)."""

    width: int = 512
    code_dim: int = 512
    down_t: int = 2
    stride_t: int = 2
    depth: int = 3
    dilation_growth_rate: int = 3
    res_dropout: float = 0.2
    num_quantizers: int = 6
    num_codes: int = 512
    ema_decay: float = 0.99
    gumbel_temperature: float = 0.5
    quantize_dropout_prob: float = 0.2  # official recipes: 0.1
    # Dead-code reset source: "random" encoder outputs of the batch (paper) or its "first_rows"
    # (official QuantizeEMAReset; also what its first-batch initialisation uses).
    codebook_reset: Literal["random", "first_rows"] = "random"
    # Kinematic constraint block.
    use_kcb: bool = True
    kcb_layers: int = 6
    kcb_heads: int = 8
    kcb_ff_dim: int = 2048  # PyTorch nn.TransformerDecoderLayer default
    kcb_dropout: float = 0.1
    # Ours: the KCB refines a clip longer than data.window_size in overlapping windows of that
    # length, as it trains (nn/kcb.py); False: the whole clip at once.
    kcb_windowed: bool = True
    # Official-code behaviours (docs/design.md section 6), off by default.
    official_tcc_on_residual: bool = False  # TCC sees z_e - z_q instead of z_e
    official_tcc_channels_as_time: bool = False  # TCC aligns channels, time as embedding
    official_kcb_normalized: bool = False  # KCB FK on normalised features, fixed floor
    official_kcb_batch_attention: bool = False  # KCB attends over the batch axis
    # The official RVQ sums one straight-through output per layer: d z_q / d z_e = num_active*I
    # (found while porting; not in docs/design.md section 6). Default: identity.
    official_straight_through_per_layer: bool = False

    def __post_init__(self):
        for name in ("width", "code_dim", "num_quantizers", "num_codes", "depth"):
            _check(getattr(self, name) >= 1, "vq", name, ">= 1", getattr(self, name))
        _check(0.0 <= self.quantize_dropout_prob < 1.0, "vq", "quantize_dropout_prob",
               "in [0, 1)", self.quantize_dropout_prob)
        _check(0.0 < self.ema_decay < 1.0, "vq", "ema_decay", "in (0, 1)", self.ema_decay)
        _check(self.codebook_reset in ("random", "first_rows"), "vq", "codebook_reset",
               "'random' or 'first_rows'", self.codebook_reset)
        _check(self.gumbel_temperature >= 0, "vq", "gumbel_temperature", ">= 0",
               self.gumbel_temperature)
        _check(self.code_dim % self.kcb_heads == 0 or not self.use_kcb, "vq", "kcb_heads",
               f"a divisor of code_dim={self.code_dim}", self.kcb_heads)

    @property
    def decodes_windowed(self) -> bool:
        """Whether a clip longer than the training window is refined in windows of that length
        (a KCB with `kcb_windowed`); without a KCB there is nothing to window, and the official
        batch-axis attention mixes clips, not frames (nn/kcb.py)."""
        return self.use_kcb and self.kcb_windowed and not self.official_kcb_batch_attention


@dataclass(frozen=True, kw_only=True)
class VQTrainConfig:
    """Tokenizer optimisation (docs/design.md section 3)."""

    batch_size: int = 256
    num_steps: int = 300_000
    learning_rate: float = 2e-4
    warmup_steps: int = 2000
    lr_milestones: tuple[int, ...] = (150_000, 250_000)
    lr_gamma: float = 0.1
    weight_decay: float | None = 0.0  # AdamW without decay (None: Adam)
    adam_b1: float = 0.9
    adam_b2: float = 0.99
    grad_clip_value: float | None = 0.1  # per element, as the official clip_grad_value_
    grad_clip_norm: float | None = None
    recon_weight: float = 1.0
    ric_weight: float = 0.5
    root_weight: float = 0.0  # ours (ops/losses.py root_drift); the official code has none
    commit_weight: float = 0.02
    tcc_weight: float = 0.1
    seed: int = 0
    log_every: int = 50
    checkpoint_every: int = 1000
    eval_every: int = 1000
    eval_windows: int = 256  # validation windows (fixed across evaluations)
    keep_checkpoints: int = 3

    def __post_init__(self):
        _check(self.batch_size >= 1, "vq_train", "batch_size", ">= 1", self.batch_size)
        _check(self.num_steps >= 1, "vq_train", "num_steps", ">= 1", self.num_steps)
        check_optimizer_fields(self, "vq_train")
        for name in ("recon_weight", "ric_weight", "root_weight", "commit_weight",
                     "tcc_weight"):
            _check(getattr(self, name) >= 0, "vq_train", name, ">= 0", getattr(self, name))
        for name in ("log_every", "checkpoint_every", "eval_every", "eval_windows",
                     "keep_checkpoints"):
            _check(getattr(self, name) >= 1, "vq_train", name, ">= 1", getattr(self, name))


@dataclass(frozen=True, kw_only=True)
class TransformerConfig:
    """Masked and residual transformers (docs/design.md section 5)."""

    latent_dim: int = 384
    num_layers: int = 6
    num_heads: int = 6
    ff_dim: int = 1024
    dropout: float = 0.2
    cond_drop_prob: float = 0.1
    # The residual transformer's own (official residual recipe: cdp 0.2, MoMask README and the
    # release's `tres_..._cdp0.2_sw` name; the masked transformer's is 0.1).
    res_cond_drop_prob: float = 0.2
    text_condition: Literal["pooled", "sequence"] = "pooled"
    share_weight: bool = True  # residual transformer, as in the official recipe
    activation: Literal["gelu", "relu"] = "gelu"  # exact-erf GELU, as the official layers
    norm_first: bool = False  # post-norm, as the official nn.TransformerEncoderLayer
    layer_norm_eps: float = 1e-5
    # Ours: rotary positions (nn/rotary.py) on the motion tokens' queries and keys in every
    # self-attention, beside the added sinusoidal ones; False = the official transformers.
    rotary: bool = False

    def __post_init__(self):
        _check(self.latent_dim % self.num_heads == 0, "transformer", "latent_dim",
               f"a multiple of num_heads={self.num_heads}", self.latent_dim)
        for name in ("latent_dim", "num_layers", "num_heads", "ff_dim"):
            _check(getattr(self, name) >= 1, "transformer", name, ">= 1", getattr(self, name))
        _check(0.0 <= self.dropout < 1.0, "transformer", "dropout", "in [0, 1)", self.dropout)
        _check(0.0 <= self.cond_drop_prob < 1.0, "transformer", "cond_drop_prob", "in [0, 1)",
               self.cond_drop_prob)
        _check(0.0 <= self.res_cond_drop_prob < 1.0, "transformer", "res_cond_drop_prob",
               "in [0, 1)", self.res_cond_drop_prob)
        _check(self.text_condition in ("pooled", "sequence"), "transformer", "text_condition",
               "'pooled' or 'sequence'", self.text_condition)
        _check(self.activation in ("gelu", "relu"), "transformer", "activation",
               "'gelu' or 'relu'", self.activation)
        _check(self.layer_norm_eps > 0, "transformer", "layer_norm_eps", "> 0",
               self.layer_norm_eps)


@dataclass(frozen=True, kw_only=True)
class TransformerTrainConfig:
    """Masked / residual transformer and length estimator optimisation (the official recipe:
    AdamW(0.9, 0.99), decay 1e-5, warm-up then x0.1 at the milestone, no clipping)."""

    batch_size: int = 64  # KIT: 32
    num_steps: int = 100_000
    learning_rate: float = 2e-4
    warmup_steps: int = 2000
    lr_milestones: tuple[int, ...] = (50_000,)
    lr_gamma: float = 0.1
    weight_decay: float | None = 1e-5  # AdamW (None: Adam)
    adam_b1: float = 0.9
    adam_b2: float = 0.99
    grad_clip_value: float | None = None
    grad_clip_norm: float | None = None
    # The official loader's crops (train/token_cache.py): each sample the clip cut to whole
    # units or one unit shorter, from a random start, so the token grid shifts against the
    # motion; False: every clip tokenized once from frame 0.
    random_crop: bool = False
    # Ours (train/token_cache.py): each batch drawn from one of this many equal groups of clips
    # by length and padded to that group's longest, not to the longest motion; 1: the official.
    length_buckets: int = 1
    seed: int = 0
    log_every: int = 50
    checkpoint_every: int = 1000
    eval_every: int = 1000
    keep_checkpoints: int = 3

    def __post_init__(self):
        for name in ("batch_size", "num_steps", "log_every", "checkpoint_every", "eval_every",
                     "keep_checkpoints", "length_buckets"):
            _check(getattr(self, name) >= 1, "transformer_train", name, ">= 1",
                   getattr(self, name))
        check_optimizer_fields(self, "transformer_train")


MAX_TIME_STEPS = 1000  # MaskGIT iterations: more than the 49 tokens of a motion buy nothing
MAX_GUIDANCE = 100.0  # |cond_scale|: the paper uses 2-5, serve allows [0, 20]
MAX_TEMPERATURE = 100.0


@dataclass(frozen=True, kw_only=True)
class GenerationConfig:
    steps: int = 10
    cond_scale: float = 4.0  # KIT: 2
    res_cond_scale: float = 5.0
    temperature: float = 1.0
    topk_ratio: float = 0.9  # keep the top 10% of logits
    # Base-layer sampling: Gumbel-max (True, counter-hash noise, ~4x cheaper on CPU) or
    # jax.random.categorical (False, MoMask's default multinomial path); same distribution.
    gumbel_sample: bool = True
    # Which tokens a decoding step keeps: 0 re-masks the least confident (MoMask); tau > 0 adds
    # annealed Gumbel noise to their log-confidence first (MaskGIT's choice temperature, 4.5 in
    # its paper), so a step does not keep the same confident code at neighbouring positions.
    choice_temperature: float = 0.0
    # "confidence" (MoMask) or "left_to_right": see ops.sampling.masked_inpaint's `order`.
    decode_order: Literal["confidence", "left_to_right"] = "confidence"

    def __post_init__(self):
        # Upper bounds: past them a value is a typo, and a huge guidance scale overflows the
        # logits to inf (1e308) while a motion would still be written.
        _check(1 <= self.steps <= MAX_TIME_STEPS, "generation", "steps",
               f"in [1, {MAX_TIME_STEPS}]", self.steps)
        _check(0.0 <= self.topk_ratio < 1.0, "generation", "topk_ratio", "in [0, 1)",
               self.topk_ratio)
        _check(0 <= self.temperature <= MAX_TEMPERATURE, "generation", "temperature",
               f"in [0, {MAX_TEMPERATURE:g}]", self.temperature)
        _check(0 <= self.choice_temperature <= MAX_TEMPERATURE, "generation",
               "choice_temperature", f"in [0, {MAX_TEMPERATURE:g}]", self.choice_temperature)
        _check(self.decode_order in ("confidence", "left_to_right"), "generation",
               "decode_order", "'confidence' or 'left_to_right'", self.decode_order)
        for name in ("cond_scale", "res_cond_scale"):
            _check(-MAX_GUIDANCE <= getattr(self, name) <= MAX_GUIDANCE, "generation", name,
                   f"in [-{MAX_GUIDANCE:g}, {MAX_GUIDANCE:g}]", getattr(self, name))

    def base_kwargs(self) -> dict[str, Any]:
        """The keywords of `ops.sampling.masked_decode` / `masked_inpaint` these settings set."""
        return dict(steps=self.steps, cond_scale=self.cond_scale, temperature=self.temperature,
                    topk_ratio=self.topk_ratio, gumbel=self.gumbel_sample,
                    choice_temperature=self.choice_temperature, order=self.decode_order)

    def residual_kwargs(self) -> dict[str, Any]:
        """The keywords of `ops.sampling.residual_decode` these settings set."""
        return dict(cond_scale=self.res_cond_scale, temperature=self.temperature,
                    topk_ratio=self.topk_ratio)


@dataclass(frozen=True, kw_only=True)
class TextConfig:
    """Text encoder (docs/design.md section 7; `tcat2m_jax.nn.text.get_text_encoder`)."""

    encoder: str = "minilm"  # "minilm" (offline default, E=384) or "clip" (E=512)
    weights: str | None = None  # path to user-supplied weights (CLIP: OpenAI .pt or HF folder)
    cache_dir: str | None = None  # TextFeatureCache root; None: encode without caching

    def __post_init__(self):
        _check(isinstance(self.encoder, str) and bool(self.encoder), "text", "encoder",
               "a registered encoder name such as 'minilm' or 'clip'", self.encoder)
        _check(self.weights is None or (isinstance(self.weights, str) and bool(self.weights)),
               "text", "weights", "None or a non-empty path", self.weights)
        _check(self.cache_dir is None or (isinstance(self.cache_dir, str)
                                          and bool(self.cache_dir)),
               "text", "cache_dir", "None or a non-empty path", self.cache_dir)


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """`tcat2m eval` (docs/design.md section 7; `tcat2m_jax.eval.run_eval`).

    Protocol numbers from the official MoMask `eval_t2m_trans_res.py` / `utils/eval_t2m.py`
    (used by TCA-T2M): 20 repeats, test batches of 32 (drop_last), Diversity over 300 pairs,
    MultiModality from the first 3 batches (96 texts) generated 30 times each, 10 pairs.
    Paths are user-supplied: the evaluator `finest.tar` (or an `.npz` of its state_dicts),
    its own mean/std (`eval_t2m_mean.npy` / `eval_t2m_std.npy`), the GloVe folder.
    """

    repeats: int = 20
    batch_size: int = 32
    diversity_times: int = 300
    mm_num_texts: int = 96  # 0 skips MultiModality
    mm_repeats: int = 30
    mm_times: int = 10
    max_text_len: int = 20  # GloVe tokens per caption (official)
    evaluator_checkpoint: str | None = None
    evaluator_mean: str | None = None
    evaluator_std: str | None = None
    glove_dir: str | None = None

    def __post_init__(self):
        for name in ("repeats", "diversity_times", "max_text_len"):
            _check(getattr(self, name) >= 1, "eval", name, ">= 1", getattr(self, name))
        # R-precision top-3 ranks each text among the batch's motions: it needs 3 of them.
        _check(self.batch_size >= 3, "eval", "batch_size", ">= 3 (R-precision top-3 ranks "
               "among the batch)", self.batch_size)
        _check(self.mm_num_texts >= 0, "eval", "mm_num_texts", ">= 0", self.mm_num_texts)
        _check(self.mm_times >= 1, "eval", "mm_times", ">= 1", self.mm_times)
        _check(self.mm_num_texts == 0 or self.mm_repeats > self.mm_times, "eval", "mm_repeats",
               f"> mm_times={self.mm_times}", self.mm_repeats)
        for name in ("evaluator_checkpoint", "evaluator_mean", "evaluator_std", "glove_dir"):
            value = getattr(self, name)
            _check(value is None or (isinstance(value, str) and bool(value)), "eval", name,
                   "None or a non-empty path", value)


@dataclass(frozen=True, kw_only=True)
class EvaluatorConfig:
    """A self-trained text-motion evaluator (`tcat2m train-evaluator`; Guo et al. 2022).

    Sizes of `nn.evaluator.T2MEvaluator` (defaults: the official HumanML3D evaluator's; the word
    size comes from the word vectors) and the two training phases: the movement encoder
    pre-trained as an autoencoder (`movement_steps`, L1 reconstruction of evaluator-normalised
    windows), then the text and motion encoders with the contrastive margin loss over shifted
    (mismatched) pairs (`num_steps`), the movement encoder frozen. Facts of the official
    `TextMotionMatchTrainer` (text-to-motion `networks/trainers.py`): Adam, margin 10, positives
    pulled by d^2, negatives pushed by max(margin - d, 0)^2.
    `glove_dir`: a GloVe folder (our_vab_*); None uses the vectors that ship offline (MiniLM's
    input token embeddings, `data.offline_vectors`).
    """

    dim_text_hidden: int = 512
    dim_motion_hidden: int = 1024
    dim_movement_enc_hidden: int = 512
    dim_movement_latent: int = 512
    dim_coemb_hidden: int = 512
    glove_dir: str | None = None
    batch_size: int = 32
    movement_steps: int = 20_000
    num_steps: int = 50_000
    learning_rate: float = 1e-4
    warmup_steps: int = 0  # constant rate
    lr_milestones: tuple[int, ...] = ()
    lr_gamma: float = 0.1
    weight_decay: float | None = None  # Adam, as the official trainer
    adam_b1: float = 0.9
    adam_b2: float = 0.999
    grad_clip_value: float | None = None
    grad_clip_norm: float | None = 0.5
    margin: float = 10.0
    window_size: int = 64
    max_text_len: int = 20
    seed: int = 0
    log_every: int = 50
    checkpoint_every: int = 1000
    eval_every: int = 1000
    keep_checkpoints: int = 3

    def __post_init__(self):
        for name in ("dim_text_hidden", "dim_motion_hidden", "dim_movement_enc_hidden",
                     "dim_movement_latent", "dim_coemb_hidden", "batch_size", "movement_steps",
                     "num_steps", "max_text_len", "log_every", "checkpoint_every", "eval_every",
                     "keep_checkpoints"):
            _check(getattr(self, name) >= 1, "evaluator", name, ">= 1", getattr(self, name))
        _check(self.batch_size >= 2, "evaluator", "batch_size", ">= 2 (negatives are other "
               "pairs of the batch)", self.batch_size)
        check_optimizer_fields(self, "evaluator")
        _check(self.margin > 0, "evaluator", "margin", "> 0", self.margin)
        _check(self.window_size >= 8 and self.window_size % 4 == 0, "evaluator", "window_size",
               "a multiple of 4, >= 8", self.window_size)
        _check(self.glove_dir is None or (isinstance(self.glove_dir, str)
                                          and bool(self.glove_dir)),
               "evaluator", "glove_dir", "None or a non-empty path", self.glove_dir)


@dataclass(frozen=True, kw_only=True)
class Config:
    name: str = "humanml3d"
    data: DataConfig = field(default_factory=DataConfig)
    tcc: TCCConfig = field(default_factory=TCCConfig)
    vq: VQConfig = field(default_factory=VQConfig)
    vq_train: VQTrainConfig = field(default_factory=VQTrainConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    transformer_train: TransformerTrainConfig = field(default_factory=TransformerTrainConfig)
    # The masked transformer's own schedule (the official trainers take one each); None: it
    # trains with `transformer_train`, as the residual transformer and the length estimator do.
    mask_train: TransformerTrainConfig | None = None
    generation: GenerationConfig = field(default_factory=GenerationConfig)
    text: TextConfig = field(default_factory=TextConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    evaluator: EvaluatorConfig = field(default_factory=EvaluatorConfig)

    def with_steps(self, steps: int) -> Config:
        """This config trained `steps` steps per stage (tokenizer and transformers), the
        warm-up and the learning-rate milestones scaled in proportion, so that a milestone never
        lands past the end (where it would never act) or the warm-up outlast the run."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")

        def scaled(section):
            ratio = steps / section.num_steps
            return {"num_steps": steps,
                    "warmup_steps": min(int(round(section.warmup_steps * ratio)), steps),
                    "lr_milestones": tuple(sorted({min(int(round(m * ratio)), steps)
                                                   for m in section.lr_milestones}))}

        out = self.replace(vq_train=scaled(self.vq_train),
                           transformer_train=scaled(self.transformer_train))
        if self.mask_train is not None:
            out = out.replace(mask_train=scaled(self.mask_train))
        return out

    def stage_train_section(self, stage: str) -> str:
        """The name of the training section of a transformer stage ("mask", "res", "length"):
        "mask_train" for the masked transformer when it is set, else "transformer_train"."""
        if stage not in ("mask", "res", "length"):
            raise ValueError(f"stage: expected 'mask', 'res' or 'length', got {stage!r}")
        if stage == "mask" and self.mask_train is not None:
            return "mask_train"
        return "transformer_train"

    def stage_train(self, stage: str) -> TransformerTrainConfig:
        """The training section of a transformer stage (`stage_train_section`)."""
        return getattr(self, self.stage_train_section(stage))

    def replace(self, **sections: Any) -> Config:
        """`cfg.replace(vq_train={"num_steps": 10})`: update fields of sections by dict."""
        updates = {}
        for name, value in sections.items():
            current = getattr(self, name)
            if isinstance(value, dict):
                if current is None:  # an unset optional section starts from what it stands for
                    current = OPTIONAL_SECTIONS[name][1](self)
                value = dataclasses.replace(current, **value)
            updates[name] = value
        return dataclasses.replace(self, **updates)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Config:
        """Inverse of `to_dict` (used to restore a run's config from its workdir); ValueError
        for anything but a dict of sections (a JSON list is not a config of defaults)."""
        if not isinstance(d, dict):
            raise ValueError(f"expected a JSON object of config sections, got "
                             f"{type(d).__name__}")
        sections, kinds = {}, section_types()
        for f in dataclasses.fields(cls):
            if f.name not in d:
                continue
            value = d[f.name]
            if isinstance(value, dict):
                section_cls = kinds[f.name]
                known = {sf.name: sf for sf in dataclasses.fields(section_cls)}
                unknown = set(value) - set(known)
                if unknown:
                    raise ValueError(f"config section {f.name!r}: unknown fields {sorted(unknown)}")
                value = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
                value = section_cls(**value)
            sections[f.name] = value
        return cls(**sections)


# Sections that may be None: their type, and what an unset one stands for.
OPTIONAL_SECTIONS: dict[str, tuple[type, Any]] = {
    "mask_train": (TransformerTrainConfig, lambda c: c.transformer_train),
}


def section_types() -> dict[str, type]:
    """Every section of `Config` by name: its dataclass (the optional ones' too)."""
    default = Config()
    kinds = {f.name: type(getattr(default, f.name)) for f in dataclasses.fields(Config)
             if dataclasses.is_dataclass(getattr(default, f.name))}
    return {**kinds, **{name: kind for name, (kind, _) in OPTIONAL_SECTIONS.items()}}


def load_config(name_or_path: str) -> Config:
    """A config by preset name (`tiny`, `small`, `humanml3d`, `kit`) or by path to a
    `get_config()` file. A file that does not run (a syntax error, its own exception) or whose
    `get_config()` fails or returns something else is one ValueError naming the file and the
    line, not a traceback."""
    import importlib
    import importlib.util
    from pathlib import Path

    path = Path(name_or_path)
    if path.suffix == ".py":
        if not path.is_file():
            raise FileNotFoundError(f"--config: no config file at {path}")
        spec = importlib.util.spec_from_file_location(f"_tcat2m_config_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except SyntaxError as e:
            raise ValueError(f"--config {path}:{e.lineno}: syntax error ({e.msg})") from None
        except Exception as e:  # noqa: BLE001 - the user's file: its error, named, one line
            raise ValueError(f"--config {path}:{_user_line(e, path)}: running the file raised "
                             f"{type(e).__name__}: {e}") from None
    else:
        try:
            module = importlib.import_module(f"tcat2m_jax.configs.{name_or_path}")
        except ModuleNotFoundError:
            raise ValueError(
                f"--config: unknown preset {name_or_path!r}; expected one of "
                f"'tiny', 'small', 'humanml3d', 'kit' or a path to a .py file with get_config()"
            ) from None
    if not hasattr(module, "get_config"):
        raise ValueError(f"--config: {name_or_path} defines no get_config()")
    try:
        config = module.get_config()
    except Exception as e:  # noqa: BLE001 - the user's get_config(): its error, named
        where = f"{path}:{_user_line(e, path)}" if path.suffix == ".py" else name_or_path
        raise ValueError(f"--config {where}: get_config() raised {type(e).__name__}: "
                         f"{e}") from None
    if not isinstance(config, Config):
        raise ValueError(f"--config {name_or_path}: get_config() returned "
                         f"{type(config).__name__}, expected tcat2m_jax.config.Config")
    return config


def _user_line(error: BaseException, path) -> int | str:
    """The line of `path` deepest in `error`'s traceback ('?' when it is not in it)."""
    import traceback
    from pathlib import Path

    lines = [f.lineno for f in traceback.extract_tb(error.__traceback__)
             if Path(f.filename).resolve() == Path(path).resolve()]
    return lines[-1] if lines else "?"


MAX_SEED = 2**32 - 1  # jax.random.key keeps 32 bits of a seed (x64 off): larger ones alias


def check_seed(seed, *, name: str = "seed") -> int:
    """`seed` if it is an integer in [0, MAX_SEED], else ValueError naming `name`."""
    import numbers

    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {seed!r}")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"{name}: expected an integer in [0, {MAX_SEED}] (32 bits), got {seed}")
    return int(seed)


MAX_FPS = 1000.0  # frames per second of a written motion (BVH, GIF, JSON): past it, a typo


def check_fps(fps, *, name: str = "fps") -> float:
    """`fps` as a float if it is a finite number in (0, MAX_FPS], else ValueError naming `name`."""
    import math
    import numbers

    if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not math.isfinite(fps) \
            or not 0 < fps <= MAX_FPS:
        raise ValueError(f"{name}: expected frames per second in (0, {MAX_FPS:g}], got {fps!r}")
    return float(fps)


# Motions of one generation call, all generated as one batch and held in memory (about 0.3 MB
# of features and joints each, plus their GIF and BVH on disk): more is a typo or a job to split.
MAX_SAMPLES_PER_PROMPT = 1000
MAX_MOTIONS_PER_CALL = 1000


def check_num_samples(num_samples, num_prompts: int = 1, *, name: str = "num_samples") -> int:
    """`num_samples` if it is an integer in [1, MAX_SAMPLES_PER_PROMPT] and `num_prompts *
    num_samples` motions are at most MAX_MOTIONS_PER_CALL; ValueError naming `name` otherwise."""
    import numbers

    if isinstance(num_samples, bool) or not isinstance(num_samples, numbers.Integral) \
            or not 1 <= int(num_samples) <= MAX_SAMPLES_PER_PROMPT:
        raise ValueError(f"{name}: expected an integer in [1, {MAX_SAMPLES_PER_PROMPT}] (motions "
                         f"per prompt), got {num_samples!r}")
    if num_prompts * int(num_samples) > MAX_MOTIONS_PER_CALL:
        raise ValueError(f"{name}: {num_prompts} prompt(s) x {int(num_samples)} samples = "
                         f"{num_prompts * int(num_samples)} motions, expected at most "
                         f"{MAX_MOTIONS_PER_CALL} per call (split the prompts over several "
                         "calls)")
    return int(num_samples)


# The longest prompt taken: past it the text encoders read only the first tokens (MiniLM 256,
# CLIP 77), so a longer prompt would be cut without a word. serve's own limit is lower (300).
MAX_PROMPT_CHARS = 1000

# Characters that draw nothing but are not Unicode whitespace or format characters.
_BLANKS = frozenset("\u115f\u1160\u2800\u3164\uffa0")


def check_prompt(text, *, name: str = "text") -> str:
    """`text` unchanged if it is a prompt: a string of at most `MAX_PROMPT_CHARS` characters
    with at least one visible character and no control character (NUL, escape codes; tab and
    newline are whitespace). ValueError naming `name` otherwise."""
    import unicodedata

    if not isinstance(text, str):
        raise ValueError(f"{name}: expected a prompt (a string), got {type(text).__name__}")
    controls = [c for c in text if unicodedata.category(c) == "Cc" and c not in "\t\n\r"]
    if controls:
        raise ValueError(f"{name}: contains control character {controls[0]!r} (NUL, escape "
                         "codes); expected plain text")
    if not any(unicodedata.category(c)[0] not in "ZCM" and c not in _BLANKS for c in text):
        raise ValueError(f"{name}: expected a non-empty prompt, got {text[:40]!r} (only spaces "
                         "or invisible characters)")
    if len(text) > MAX_PROMPT_CHARS:
        raise ValueError(f"{name}: {len(text)} characters, expected at most {MAX_PROMPT_CHARS} "
                         "(the text encoder would read only its first tokens)")
    return text


def read_config_json(path, *, what: str = "config") -> Config:
    """The `Config` saved in the JSON file `path` (a run's or a stage's `config.json`).

    FileNotFoundError when it is missing; ValueError naming `what` and the file when it is not
    valid JSON or holds fields `Config` rejects."""
    import json
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: not found")
    try:
        return Config.from_dict(json.loads(path.read_text()))
    except RecursionError:
        raise ValueError(f"{what} {path}: not a valid config (JSON nested too deeply)") \
            from None
    except (ValueError, TypeError, KeyError, AttributeError) as e:  # bad JSON or fields
        raise ValueError(f"{what} {path}: not a valid config ({e})") from None
