"""The modules of a run, built from its `Config`: the tokenizer and the text-to-token stages.

    build_tokenizer(config, seed=None, mean=None, std=None) -> RVQVAE
    build_stage_model(stage, config, text_dim, seed=0) -> MaskTransformer | ResidualTransformer
                                                          | LengthEstimator

Training builds them initialised; loading (`store/run_dir.py`) builds them abstractly
(`nnx.eval_shape`) and fills every array from the run directory.
"""

from __future__ import annotations

from flax import nnx

from tcat2m_jax.config import Config

STAGES = ("mask", "res", "length")  # the stages trained on the tokenizer's codes
NUM_LENGTH_CLASSES = 50  # lengths in units of 4 frames (MoMask's LengthEstimator(512, 50))


def build_tokenizer(config: Config, *, seed: int | None = None, mean=None, std=None):
    """An `RVQVAE` for `config`, initialised from `seed` (default `vq_train.seed`); `mean` /
    `std` [F]: the dataset statistics it de-normalises with (default zeros / ones)."""
    from tcat2m_jax.nn.rvq_vae import RVQVAE

    seed = config.vq_train.seed if seed is None else seed
    kwargs = {}
    if mean is not None:
        kwargs["mean"], kwargs["std"] = mean, std
    return RVQVAE(config.vq, config.data, rngs=nnx.Rngs(seed), **kwargs)


def build_stage_model(stage: str, config: Config, text_dim: int, *, seed: int = 0):
    """A fresh module of `stage` for `config` (sizes of the tokenizer and the text encoder)."""
    rngs = nnx.Rngs(seed)
    vq, tc = config.vq, config.transformer
    if stage == "mask":
        from tcat2m_jax.nn.mask_transformer import MaskTransformer

        return MaskTransformer(tc, num_codes=vq.num_codes, code_dim=vq.code_dim,
                               text_dim=text_dim, rngs=rngs)
    if stage == "res":
        from tcat2m_jax.nn.residual_transformer import ResidualTransformer

        return ResidualTransformer(tc, num_codes=vq.num_codes, code_dim=vq.code_dim,
                                   text_dim=text_dim, num_quantizers=vq.num_quantizers,
                                   rngs=rngs)
    if stage == "length":
        from tcat2m_jax.nn.length_estimator import LengthEstimator

        return LengthEstimator(text_dim, NUM_LENGTH_CLASSES, rngs=rngs)
    raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
