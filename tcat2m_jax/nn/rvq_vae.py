"""TCaS-VQ-VAE: conv encoder, residual VQ with EMA codebooks, conv decoder, optional KCB.

Public API (stable; docs/design.md section 3). B batch, T frames, N = T/4 latent steps, D code dim,
F feature dim, Q quantizers, K codes.

    model = RVQVAE(vq: VQConfig, data: DataConfig, *, rngs, mean=None, std=None)
    state = model.init_codebooks()                     # CodebookState, uninitialised
    model.encode(x [B, T, F]) -> z_e [B, N, D]          # helpers: eval mode unless train=True
    model.decode(z_q [B, N, D]) -> motion [B, T, F]    # decoder, then KCB when vq.use_kcb
    model.decode_codes(codes [B, N, Q], codebooks [Q, K, D]) -> motion [B, T, F]  (-1 = unused)
    model.tokenize(x [B, T, F], codebooks) -> codes [B, N, Q]          # eval quantization
    model(x, codebooks, *, key=None, train=False, num_active=None) -> dict:
        recon [B, T, F]      reconstruction (after KCB when enabled): the loss target is x
        decoded [B, T, F]    decoder output before KCB
        z_e [B, N, D]        encoder output
        z_q [B, N, D]        straight-through quantized latent (value = sum of code vectors;
                             d z_q / d z_e = I, or num_active * I with
                             vq.official_straight_through_per_layer as in the official code)
        codes [B, N, Q]      int32, -1 for layers >= num_active
        commit_loss []       mean over active layers of mean((r_i - sg(q_i))^2)
        perplexity []        mean over active layers
        code_counts [Q, K]   codes chosen in this batch
        residual [B, N, D]   z_e - sg(sum of code vectors) (the official "encoder output" for TCC)
        tcc_embs             what the TCC loss aligns: z_e [B, N, D] (paper) or, with
                             vq.official_tcc_on_residual, `residual`; transposed to [B, D, N]
                             with vq.official_tcc_channels_as_time (official: channels as time)
        codebook_state       the updated CodebookState (train=True and a CodebookState given:
                             first-batch init + EMA update, computed, not mutated); otherwise
                             the input state unchanged (or None when codebooks is an array)
        codebooks_used [Q, K, D]  the codebooks the codes index (before the EMA update; after
                             the first-batch initialisation)
        num_active []        int32

`codebooks` is a `tcat2m_jax.ops.quantize.CodebookState` (kept in the train state, not an nnx
param) or a plain `[Q, K, D]` array. `train=True` draws codes by Gumbel-max (temperature
vq.gumbel_temperature, needs `key`) and, given a CodebookState, returns the EMA update;
`num_active` (int, may be traced; default Q) implements quantization dropout without recompiling
(`ops.quantize.sample_num_active(key, Q, vq.quantize_dropout_prob)` samples it per step).
Dropout: with `train=False` it is off; with `train=True` it follows NNX (`model.train()`, the
default, draws from the model's `nnx.Rngs` "dropout"/default stream, so jit the step with
`nnx.jit` or carry the nnx state). The dataset mean/std live in the model as non-trainable
`Stat` variables (`model.mean`, `model.std`; not `nnx.Param`, so optimizers skip them); inputs
and outputs are normalised features. The paper-mode KCB de-normalises with them before FK, so
pass the dataset's Mean/Std (constructor or `set_normalization`) when vq.use_kcb.

Losses: `ops.losses.reconstruction_loss(out["recon"], x, joints_num=J)["total"]`
+ commit_weight * out["commit_loss"] + tcc_weight * `ops.tcc.alignment_loss(out["tcc_embs"],
cycles, ...)` (time is axis 1 in both layouts).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.config import DataConfig, VQConfig
from tcat2m_jax.nn.conv import Decoder, Encoder
from tcat2m_jax.nn.kcb import KinematicConstraintBlock
from tcat2m_jax.ops import quantize as vq_ops


class Stat(nnx.Variable):
    """A non-trainable statistic (dataset mean/std) stored with the model."""


class RVQVAE(nnx.Module):
    """The TCaS-VQ-VAE tokenizer (see the module docstring for the API)."""

    def __init__(self, vq: VQConfig, data: DataConfig, *, rngs: nnx.Rngs,
                 mean: np.ndarray | jax.Array | None = None,
                 std: np.ndarray | jax.Array | None = None):
        self.config = vq
        f = data.feature_dim
        self.feature_dim = f
        self.joints_num = data.joints_num
        self.down_factor = vq.stride_t ** vq.down_t
        conv_kw = dict(width=vq.width, down_t=vq.down_t, stride_t=vq.stride_t, depth=vq.depth,
                       dilation_growth_rate=vq.dilation_growth_rate, dropout=vq.res_dropout,
                       rngs=rngs)
        self.encoder = Encoder(f, vq.code_dim, **conv_kw)
        self.decoder = Decoder(f, vq.code_dim, **conv_kw)
        self.kcb = nnx.data(None)
        if vq.use_kcb:
            self.kcb = nnx.data(KinematicConstraintBlock(
                f, data.joints_num, vq.code_dim, num_layers=vq.kcb_layers,
                num_heads=vq.kcb_heads, ff_dim=vq.kcb_ff_dim, dropout=vq.kcb_dropout,
                official_normalized=vq.official_kcb_normalized,
                official_batch_attention=vq.official_kcb_batch_attention,
                window=data.window_size if vq.decodes_windowed else None,
                dataset=data.dataset, fps=data.fps, rngs=rngs))
        self.mean = Stat(self._stat(mean, 0.0, "mean"))
        self.std = Stat(self._stat(std, 1.0, "std"))

    def _stat(self, value, fill: float, name: str) -> jax.Array:
        if value is None:
            return jnp.full((self.feature_dim,), fill, jnp.float32)
        value = jnp.asarray(value, jnp.float32)
        if value.shape != (self.feature_dim,):
            raise ValueError(f"{name}: expected shape ({self.feature_dim},) [F], "
                             f"got {tuple(value.shape)}")
        return value

    def set_normalization(self, mean, std) -> None:
        """Store the dataset mean/std [F] (used by the KCB to de-normalise before FK)."""
        self.mean[...] = self._stat(mean, 0.0, "mean")
        self.std[...] = self._stat(std, 1.0, "std")

    def init_codebooks(self) -> vq_ops.CodebookState:
        c = self.config
        return vq_ops.ema_init(c.num_quantizers, c.num_codes, c.code_dim)

    # ------------------------------------------------------------------ pieces

    def _check_x(self, x: jax.Array) -> None:
        if x.ndim != 3 or x.shape[-1] != self.feature_dim:
            raise ValueError(f"x: expected [B, T, {self.feature_dim}] motion features, "
                             f"got shape {tuple(x.shape)}")
        if x.shape[1] % self.down_factor:
            raise ValueError(f"x: expected T a multiple of {self.down_factor} (the token unit), "
                             f"got T={x.shape[1]}")

    def _mode(self, train: bool) -> RVQVAE:
        return self if train else nnx.view(self, deterministic=True, raise_if_not_found=False)

    def encode(self, x: jax.Array, *, train: bool = False) -> jax.Array:
        """x [B, T, F] -> z_e [B, T/4, D] (dropout off unless `train`)."""
        self._check_x(x)
        return self._mode(train).encoder(x)

    def refine(self, decoded: jax.Array, *, train: bool = False) -> jax.Array:
        """KCB on decoded motion [B, T, F] (identity when the KCB is disabled)."""
        if self.kcb is None:
            return decoded
        return self._mode(train).kcb(decoded, mean=self.mean[...], std=self.std[...])

    def decode(self, z_q: jax.Array, *, train: bool = False) -> jax.Array:
        """z_q [B, N, D] -> motion [B, 4N, F] (decoder, then KCB when enabled)."""
        return self.refine(self._mode(train).decoder(z_q), train=train)

    def tokenize(self, x: jax.Array, codebooks) -> jax.Array:
        """x [B, T, F] -> codes [B, T/4, Q] (nearest codes, eval mode)."""
        books = _books(codebooks)
        _, codes, _ = vq_ops.residual_quantize(self.encode(x), books)
        return codes

    def decode_codes(self, codes: jax.Array, codebooks) -> jax.Array:
        """codes [B, N, Q'] (Q' <= Q, -1 = unused layer) -> motion [B, 4N, F] (eval mode)."""
        return self.decode(vq_ops.codes_to_latent(codes, _books(codebooks)))

    # ------------------------------------------------------------------ forward

    def __call__(self, x: jax.Array, codebooks, *, key: jax.Array | None = None,
                 train: bool = False, num_active=None) -> dict:
        """Training/eval forward; see the module docstring for the returned dict."""
        return self._mode(train)._forward(x, codebooks, key=key, train=train, num_active=num_active)

    def _forward(self, x, codebooks, *, key, train, num_active) -> dict:
        c = self.config
        self._check_x(x)
        z_e = self.encoder(x)
        state = codebooks if isinstance(codebooks, vq_ops.CodebookState) else None
        books = _books(codebooks)
        if books.shape != (c.num_quantizers, c.num_codes, c.code_dim):
            raise ValueError(f"codebooks: expected [Q, K, D] = "
                             f"{(c.num_quantizers, c.num_codes, c.code_dim)}, "
                             f"got {tuple(books.shape)}")
        temperature = c.gumbel_temperature if train else 0.0
        if train and temperature > 0 and key is None:
            raise ValueError("key: required when train=True (Gumbel code sampling)")
        n_active = jnp.asarray(c.num_quantizers if num_active is None else num_active, jnp.int32)
        if train and state is not None:
            z_q, codes, commit, new_state, aux = vq_ops.residual_quantize_ema(
                key, state, z_e, num_active=n_active, temperature=temperature,
                decay=c.ema_decay, reset=c.codebook_reset,
                per_layer_straight_through=c.official_straight_through_per_layer)
        else:
            z_q, codes, commit, aux = vq_ops.residual_quantize_with_aux(
                z_e, books, num_active=n_active, key=key if train else None,
                temperature=temperature,
                per_layer_straight_through=c.official_straight_through_per_layer)
            new_state = state
            aux = {**aux, "codebooks_used": books}
        decoded = self.decoder(z_q)
        recon = decoded if self.kcb is None else self.kcb(decoded, mean=self.mean[...],
                                                            std=self.std[...])
        residual = aux["residual"]
        tcc = residual if c.official_tcc_on_residual else z_e
        if c.official_tcc_channels_as_time:
            tcc = tcc.transpose(0, 2, 1)
        return {
            "recon": recon, "decoded": decoded, "z_e": z_e, "z_q": z_q, "codes": codes,
            "commit_loss": commit, "perplexity": aux["perplexity"],
            "code_counts": aux["code_counts"], "residual": residual, "tcc_embs": tcc,
            "codebook_state": new_state, "codebooks_used": aux["codebooks_used"],
            "num_active": n_active,
        }


def _books(codebooks) -> jax.Array:
    if isinstance(codebooks, vq_ops.CodebookState):
        return codebooks.codebook
    books = jnp.asarray(codebooks)
    if books.ndim != 3:
        raise ValueError(f"codebooks: expected a CodebookState or a [Q, K, D] array, "
                         f"got shape {tuple(books.shape)}")
    return books


def count_params(model: nnx.Module) -> int:
    """Number of trainable (`nnx.Param`) scalars."""
    return int(sum(np.prod(p.shape) for p in jax.tree.leaves(nnx.state(model, nnx.Param))))
