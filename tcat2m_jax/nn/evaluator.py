"""The T2M evaluator networks (Guo et al. 2022), in Flax NNX, inference-only.

    MovementConvEncoder(input_size, hidden_size, output_size, *, rngs)
        (motions [B, T, F-4]) -> movements [B, T//4, out]
    TextEncoderBiGRUCo(word_size, pos_size, hidden_size, output_size, *, rngs)
        (word_embs [B, S, 300], pos_onehot [B, S, 15], cap_lens [B]) -> [B, out]
    MotionEncoderBiGRUCo(input_size, hidden_size, output_size, *, rngs)
        (movements [B, N, M], m_lens [B] in movement steps) -> [B, out]
    T2MEvaluator(*, dim_pose=263, ..., rngs)    the three together (EvaluatorModelWrapper)
        .motion_embeddings(motions [B, T, F], lengths [B] frames) -> [B, out]
        .text_embeddings(word_embs, pos_onehot, cap_lens) -> [B, out]
    bidirectional_gru(x [B, T, I], lengths [B], params, h0 [2, H]) -> [B, 2H]

Structure from the golden README "Evaluator modules" (facts of the official
`models/t2m_eval_modules.py` / `t2m_eval_wrapper.py`): conv k4 s2 p1 + LeakyReLU(0.2) twice then
Linear; bidirectional GRU with torch gate order (r, z, n), a learned initial hidden state, and
the head Linear(2H -> H), LayerNorm(1e-5), LeakyReLU(0.2), Linear(H -> out). The official
packs sorted variable-length sequences; here masks do the same job (the forward state stops
updating after the last valid step, the backward pass starts at the last valid step), so no
sorting is needed and embeddings come back in INPUT order (the official wrapper returns them in
descending-length order). The official Dropout layers are identity in eval and are omitted.
Motions given to `motion_embeddings` must be normalised with the evaluator's own mean/std
(`official.evaluator.load_evaluator_stats`), not the dataset Mean/Std.
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
from flax import nnx

from tcat2m_jax.nn.linear import Linear

_xavier = nnx.initializers.xavier_normal()
_zeros = nnx.initializers.zeros


def _linear(d_in: int, d_out: int, rngs: nnx.Rngs) -> Linear:
    """Linear with the official `init_weight` (xavier normal, zero bias)."""
    return Linear(d_in, d_out, kernel_init=_xavier, bias_init=_zeros, rngs=rngs)


def _check_lengths(lengths: jax.Array, batch: int, name: str) -> jax.Array:
    lengths = jnp.asarray(lengths)
    if lengths.shape != (batch,) or not jnp.issubdtype(lengths.dtype, jnp.integer):
        raise ValueError(f"{name}: expected [B={batch}] integers, got shape {lengths.shape} "
                         f"dtype {lengths.dtype}")
    return lengths


def gru_cell(x_proj: jax.Array, h: jax.Array, w_hh: jax.Array, b_hh: jax.Array) -> jax.Array:
    """One torch-convention GRU step. x_proj = x W_ih + b_ih [B, 3H] (gates r, z, n),
    h [B, H], w_hh [H, 3H], b_hh [3H] -> h' [B, H].

    r = sig(xr + hr), z = sig(xz + hz), n = tanh(xn + r * hn), h' = (1 - z) n + z h.
    """
    hh = h @ w_hh + b_hh[None, :]
    xr, xz, xn = jnp.split(x_proj, 3, axis=-1)
    hr, hz, hn = jnp.split(hh, 3, axis=-1)
    r = jax.nn.sigmoid(xr + hr)
    z = jax.nn.sigmoid(xz + hz)
    n = jnp.tanh(xn + r * hn)
    return (1.0 - z) * n + z * h


def _masked_scan(x_proj: jax.Array, valid: jax.Array, h0: jax.Array, w_hh: jax.Array,
                 b_hh: jax.Array, *, reverse: bool) -> jax.Array:
    """Run the GRU over time [B, T, 3H], keeping h where `valid` [B, T] is False -> h [B, H]."""

    def step(h, inputs):
        xp, v = inputs
        return jnp.where(v[:, None], gru_cell(xp, h, w_hh, b_hh), h), None

    h, _ = jax.lax.scan(step, h0, (jnp.swapaxes(x_proj, 0, 1), valid.T), reverse=reverse)
    return h


def bidirectional_gru(x: jax.Array, lengths: jax.Array, params: dict[str, jax.Array],
                      h0: jax.Array) -> jax.Array:
    """Final hidden states of a 1-layer bidirectional GRU over variable lengths.

    x [B, T, I], lengths [B] (valid steps, >= 1), params with `w_ih`/`w_ih_rev` [I, 3H],
    `w_hh`/`w_hh_rev` [H, 3H], `b_ih`/`b_hh`/`..._rev` [3H]; h0 [2, H] (forward, backward)
    -> concat(forward state after step len-1, backward state after step 0) [B, 2H], what
    torch returns for a packed sequence.
    """
    b, t, _ = x.shape
    valid = jnp.arange(t)[None, :] < lengths[:, None]
    out = []
    for d, suffix in enumerate(("", "_rev")):
        x_proj = x @ params["w_ih" + suffix] + params["b_ih" + suffix][None, None, :]
        h = jnp.broadcast_to(h0[d], (b, h0.shape[-1]))
        out.append(_masked_scan(x_proj, valid, h, params["w_hh" + suffix],
                                params["b_hh" + suffix], reverse=d == 1))
    return jnp.concatenate(out, axis=-1)


class BiGRU(nnx.Module):
    """torch `nn.GRU(I, H, batch_first=True, bidirectional=True)` weights, kernels [in, 3H]
    with gate blocks (r, z, n), plus the learned initial state `hidden` [2, H]."""

    def __init__(self, input_size: int, hidden_size: int, *, rngs: nnx.Rngs):
        self.hidden_size = hidden_size
        bound = 1.0 / math.sqrt(hidden_size)  # torch's GRU default init: U(-1/sqrt(H), ..)
        shapes = {}
        for suffix in ("", "_rev"):
            shapes["w_ih" + suffix] = (input_size, 3 * hidden_size)
            shapes["w_hh" + suffix] = (hidden_size, 3 * hidden_size)
            shapes["b_ih" + suffix] = (3 * hidden_size,)
            shapes["b_hh" + suffix] = (3 * hidden_size,)
        # One draw for all eight tensors (one compiled random program per module size).
        sizes = [math.prod(v) for v in shapes.values()]
        flat = jax.random.uniform(rngs.params(), (sum(sizes),), jnp.float32, -bound, bound)
        offsets = [0, *itertools.accumulate(sizes)]
        for (name, shape), lo, hi in zip(shapes.items(), offsets[:-1], offsets[1:], strict=True):
            setattr(self, name, nnx.Param(flat[lo:hi].reshape(shape)))
        self.hidden = nnx.Param(jax.random.normal(rngs.params(), (2, hidden_size)))

    def __call__(self, x: jax.Array, lengths: jax.Array) -> jax.Array:
        """x [B, T, I], lengths [B] -> [B, 2H]."""
        names = [n + s for s in ("", "_rev") for n in ("w_ih", "w_hh", "b_ih", "b_hh")]
        params = {n: getattr(self, n)[...] for n in names}
        return bidirectional_gru(x, lengths, params, self.hidden[...])


class _Head(nnx.Module):
    """Linear(2H -> H), LayerNorm(eps 1e-5), LeakyReLU(0.2), Linear(H -> out)."""

    def __init__(self, hidden_size: int, output_size: int, *, rngs: nnx.Rngs):
        self.linear1 = _linear(2 * hidden_size, hidden_size, rngs)
        self.norm = nnx.LayerNorm(hidden_size, epsilon=1e-5, use_fast_variance=False, rngs=rngs)
        self.linear2 = _linear(hidden_size, output_size, rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.linear2(jax.nn.leaky_relu(self.norm(self.linear1(x)), negative_slope=0.2))


class MovementConvEncoder(nnx.Module):
    """[B, T, input_size] -> [B, T//4, output_size]: two conv(k4, s2, p1) + LeakyReLU(0.2),
    then Linear (each conv maps T to floor(T/2))."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int, *, rngs: nnx.Rngs):
        self.input_size = input_size
        conv = dict(kernel_size=4, strides=2, padding=[(1, 1)], kernel_init=_xavier,
                    bias_init=_zeros, rngs=rngs)
        self.conv1 = nnx.Conv(input_size, hidden_size, **conv)
        self.conv2 = nnx.Conv(hidden_size, output_size, **conv)
        self.out_net = _linear(output_size, output_size, rngs)

    def __call__(self, motions: jax.Array) -> jax.Array:
        if motions.ndim != 3 or motions.shape[-1] != self.input_size:
            raise ValueError(f"motions: expected [B, T, {self.input_size}], got shape "
                             f"{motions.shape}")
        x = jax.nn.leaky_relu(self.conv1(motions), negative_slope=0.2)
        x = jax.nn.leaky_relu(self.conv2(x), negative_slope=0.2)
        return self.out_net(x)


class TextEncoderBiGRUCo(nnx.Module):
    """(word_embs [B, S, word], pos_onehot [B, S, pos], cap_lens [B]) -> [B, output_size].

    word_embs + Linear(pos_onehot) -> Linear(word -> H) -> BiGRU -> head.
    """

    def __init__(self, word_size: int = 300, pos_size: int = 15, hidden_size: int = 512,
                 output_size: int = 512, *, rngs: nnx.Rngs):
        self.word_size, self.pos_size = word_size, pos_size
        self.pos_emb = _linear(pos_size, word_size, rngs)
        self.input_emb = _linear(word_size, hidden_size, rngs)
        self.gru = BiGRU(hidden_size, hidden_size, rngs=rngs)
        self.output_net = _Head(hidden_size, output_size, rngs=rngs)

    def __call__(self, word_embs: jax.Array, pos_onehot: jax.Array,
                 cap_lens: jax.Array) -> jax.Array:
        b, s = word_embs.shape[:2]
        if word_embs.shape != (b, s, self.word_size):
            raise ValueError(f"word_embs: expected [B, S, {self.word_size}], got shape "
                             f"{word_embs.shape}")
        if pos_onehot.shape != (b, s, self.pos_size):
            raise ValueError(f"pos_onehot: expected [B, S, {self.pos_size}] = "
                             f"{(b, s, self.pos_size)}, got shape {pos_onehot.shape}")
        cap_lens = _check_lengths(cap_lens, b, "cap_lens")
        x = self.input_emb(word_embs + self.pos_emb(pos_onehot))
        return self.output_net(self.gru(x, cap_lens))


class MotionEncoderBiGRUCo(nnx.Module):
    """(movements [B, N, input_size], m_lens [B] in movement steps) -> [B, output_size]."""

    def __init__(self, input_size: int = 512, hidden_size: int = 1024, output_size: int = 512,
                 *, rngs: nnx.Rngs):
        self.input_size = input_size
        self.input_emb = _linear(input_size, hidden_size, rngs)
        self.gru = BiGRU(hidden_size, hidden_size, rngs=rngs)
        self.output_net = _Head(hidden_size, output_size, rngs=rngs)

    def __call__(self, movements: jax.Array, m_lens: jax.Array) -> jax.Array:
        if movements.ndim != 3 or movements.shape[-1] != self.input_size:
            raise ValueError(f"movements: expected [B, N, {self.input_size}], got shape "
                             f"{movements.shape}")
        m_lens = _check_lengths(m_lens, movements.shape[0], "m_lens")
        return self.output_net(self.gru(self.input_emb(movements), m_lens))


class T2MEvaluator(nnx.Module):
    """The evaluator triple with the official HumanML3D sizes as defaults (KIT: dim_pose=251).

    `unit_length` (4) is the movement encoder's time reduction; frame lengths are divided by
    it (floor) for the motion GRU.
    """

    def __init__(self, *, dim_pose: int = 263, dim_word: int = 300, dim_pos_ohot: int = 15,
                 dim_text_hidden: int = 512, dim_motion_hidden: int = 1024,
                 dim_movement_enc_hidden: int = 512, dim_movement_latent: int = 512,
                 dim_coemb_hidden: int = 512, unit_length: int = 4, rngs: nnx.Rngs):
        if dim_pose <= 4:
            raise ValueError(f"dim_pose: expected > 4 (the last 4 are foot contacts), got "
                             f"{dim_pose}")
        if unit_length != 4:
            raise ValueError(f"unit_length: the movement encoder reduces time by 4, got "
                             f"{unit_length}")
        self.dim_pose, self.unit_length = dim_pose, unit_length
        self.movement_encoder = MovementConvEncoder(dim_pose - 4, dim_movement_enc_hidden,
                                                    dim_movement_latent, rngs=rngs)
        self.motion_encoder = MotionEncoderBiGRUCo(dim_movement_latent, dim_motion_hidden,
                                                   dim_coemb_hidden, rngs=rngs)
        self.text_encoder = TextEncoderBiGRUCo(dim_word, dim_pos_ohot, dim_text_hidden,
                                               dim_coemb_hidden, rngs=rngs)

    def motion_embeddings(self, motions: jax.Array, lengths: jax.Array) -> jax.Array:
        """motions [B, T, dim_pose] normalised with the evaluator's mean/std, lengths [B]
        frames (>= unit_length) -> [B, out], in input order."""
        if motions.ndim != 3 or motions.shape[-1] != self.dim_pose:
            raise ValueError(f"motions: expected [B, T, {self.dim_pose}], got shape "
                             f"{motions.shape}")
        lengths = _check_lengths(lengths, motions.shape[0], "lengths")
        movements = self.movement_encoder(motions[..., :-4])
        return self.motion_encoder(movements, lengths // self.unit_length)

    def text_embeddings(self, word_embs: jax.Array, pos_onehot: jax.Array,
                        cap_lens: jax.Array) -> jax.Array:
        """word_embs [B, S, 300], pos_onehot [B, S, 15], cap_lens [B] -> [B, out]."""
        return self.text_encoder(word_embs, pos_onehot, cap_lens)
