"""T2M evaluator networks against the official PyTorch modules (`eval_*.npz`, produced by running
`models/t2m_eval_modules.py` / `t2m_eval_wrapper.py` of Giat995/TCA-T2M @2afa644 with torch
2.13.0 CPU, golden README "Evaluator modules"), loaded through `official.evaluator`."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.nn.evaluator import (
    MotionEncoderBiGRUCo,
    MovementConvEncoder,
    T2MEvaluator,
    TextEncoderBiGRUCo,
)
from tcat2m_jax.official.evaluator import (
    import_motion_encoder,
    import_movement_encoder,
    import_text_encoder,
)

TOL = 1e-5


def _params(g, prefix="param/"):
    return {k[len(prefix):]: v for k, v in g.items() if k.startswith(prefix)}


def _abstract(cls, *args, **kwargs):
    """The module's structure without spending random init on weights the import overwrites."""
    return nnx.eval_shape(lambda: cls(*args, **kwargs, rngs=nnx.Rngs(0)))


def _err(ours, ref) -> float:
    return float(np.max(np.abs(np.asarray(ours) - ref)))


def test_movement_encoder_parity(golden):
    g = golden("eval_movement_enc")
    m = import_movement_encoder(_abstract(MovementConvEncoder, 259, 32, 24), _params(g))
    out = nnx.jit(lambda m, x: m(x))(m, jnp.asarray(g["in/motions"]))
    assert out.shape == (4, 10, 24)
    assert _err(out, g["out/movements"]) < TOL


def test_text_encoder_parity(golden):
    g = golden("eval_text_enc")
    m = import_text_encoder(_abstract(TextEncoderBiGRUCo, 300, 15, 16, 24), _params(g))
    f = nnx.jit(lambda m, w, p, n: m(w, p, n))
    out = f(m, g["in/word_embs"], g["in/pos_onehot"], g["in/cap_lens"])
    assert _err(out, g["out/text_emb"]) < TOL
    # Junk beyond each length is ignored; reversing the batch order reverses the output
    # (no sorting needed).
    junk = np.array(g["in/word_embs"])
    junk[1, 9:] = 100.0
    rev = f(m, junk[::-1], g["in/pos_onehot"][::-1], g["in/cap_lens"][::-1])
    assert _err(rev[::-1], g["out/text_emb"]) < TOL


def test_motion_encoder_parity_and_no_recompile(golden):
    g = golden("eval_motion_enc")
    m = import_motion_encoder(_abstract(MotionEncoderBiGRUCo, 24, 32, 24), _params(g))

    @nnx.jit
    @chex.assert_max_traces(n=1)
    def f(m, x, n):
        return m(x, n)

    out = f(m, g["in/movements"], g["in/m_lens"])
    assert _err(out, g["out/motion_emb"]) < TOL
    # Lengths are data (masks, not packing): other lengths reuse the compiled function.
    f(m, g["in/movements"], np.array([3, 10, 1, 7]))


def test_wrapper_motion_embeddings_in_input_order(golden):
    g = golden("eval_wrapper_motion_emb")
    ev = _abstract(T2MEvaluator, dim_pose=263, dim_text_hidden=8, dim_motion_hidden=32,
                   dim_movement_enc_hidden=32, dim_movement_latent=24, dim_coemb_hidden=24)
    p = _params(g)
    import_movement_encoder(ev.movement_encoder, p, prefix="movement_encoder.")
    import_motion_encoder(ev.motion_encoder, p, prefix="motion_encoder.")
    # The fixture has no text encoder (motion_embeddings never touches it): zeros.
    nnx.update(ev.text_encoder, jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype),
                                             nnx.state(ev.text_encoder)))
    f = nnx.jit(lambda ev, x, n: ev.motion_embeddings(x, n))
    out = f(ev, g["in/motions"], g["in/m_lens"])
    # The official returns the sorted (descending length) order aux/align_idx; we keep input order.
    np.testing.assert_array_equal(np.argsort(g["in/m_lens"])[::-1], g["aux/align_idx"])
    assert _err(np.asarray(out)[g["aux/align_idx"]], g["out/motion_emb"]) < TOL
    # The last 4 channels (foot contacts) are dropped.
    x = np.array(g["in/motions"])
    x[..., -4:] = 7.0
    assert _err(f(ev, x, g["in/m_lens"])[g["aux/align_idx"]], g["out/motion_emb"]) < TOL


def test_gru_gradients_are_finite_and_mask_blocks_padding(golden):
    g = golden("eval_motion_enc")
    m = import_motion_encoder(_abstract(MotionEncoderBiGRUCo, 24, 32, 24), _params(g))
    lens = jnp.array([10, 3, 6, 1])
    grad = jax.jit(jax.grad(lambda x: m(x, lens).sum()))(jnp.asarray(g["in/movements"]))
    assert np.isfinite(np.asarray(grad)).all()
    for b, n in enumerate(lens.tolist()):
        np.testing.assert_array_equal(np.asarray(grad[b, n:]), 0.0)
        assert np.abs(np.asarray(grad[b, :n])).sum() > 0


def test_random_init_and_errors():
    m = MotionEncoderBiGRUCo(6, 8, 5, rngs=nnx.Rngs(1))
    assert m.gru.hidden[...].shape == (2, 8)
    assert np.abs(np.asarray(m.gru.w_hh[...])).max() <= 1 / np.sqrt(8)
    with pytest.raises(ValueError, match=r"movements: expected \[B, N, 6\]"):
        m(jnp.zeros((2, 4, 5)), jnp.array([4, 4]))
    with pytest.raises(ValueError, match=r"m_lens: expected \[B=2\] integers"):
        m(jnp.zeros((2, 4, 6)), jnp.array([4.0, 4.0]))
    t = _abstract(TextEncoderBiGRUCo, 10, 15, 4, 3)
    with pytest.raises(ValueError, match="pos_onehot: expected"):
        t(jnp.zeros((1, 3, 10)), jnp.zeros((1, 3, 14)), jnp.array([3]))
    with pytest.raises(ValueError, match="dim_pose: expected > 4"):
        T2MEvaluator(dim_pose=4, rngs=nnx.Rngs(0))
