"""Importer of the official evaluator checkpoint layout (`movement_encoder.` /
`motion_encoder.` / `text_encoder.` prefixes, as in `eval_wrapper_motion_emb.npz`)."""

from __future__ import annotations

import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.formats.torch_zip import CheckpointError, read_torch_file, write_torch_file
from tcat2m_jax.nn.evaluator import MotionEncoderBiGRUCo, T2MEvaluator
from tcat2m_jax.official.evaluator import (
    import_evaluator,
    import_motion_encoder,
    load_evaluator,
    load_evaluator_stats,
    normalize_for_evaluator,
    read_evaluator_checkpoint,
)
from tests.conftest import GOLDEN
from tests.fixtures.release_checkpoints import rebuild

SIZES = dict(dim_pose=263, dim_text_hidden=16, dim_motion_hidden=32, dim_movement_enc_hidden=32,
             dim_movement_latent=24, dim_coemb_hidden=24)


def _tiny():
    return nnx.eval_shape(lambda: T2MEvaluator(**SIZES, rngs=nnx.Rngs(0)))


def _state(golden):
    w = golden("eval_wrapper_motion_emb")
    t = golden("eval_text_enc")
    state = {k[len("param/"):]: v for k, v in w.items() if k.startswith("param/")}
    state.update({"text_encoder." + k[len("param/"):]: v for k, v in t.items()
                  if k.startswith("param/")})
    return state, w, t


def test_import_full_evaluator_from_npz(golden, tmp_path):
    state, w, t = _state(golden)
    path = tmp_path / "evaluator.npz"
    np.savez(path, **state)
    assert set(read_evaluator_checkpoint(path)) == set(state)
    ev = load_evaluator(path, **SIZES)
    emb = np.asarray(nnx.jit(lambda ev, x, n: ev.motion_embeddings(x, n))(
        ev, w["in/motions"], w["in/m_lens"]))
    np.testing.assert_allclose(emb[w["aux/align_idx"]], w["out/motion_emb"], atol=1e-5)
    txt = np.asarray(nnx.jit(lambda ev, *a: ev.text_embeddings(*a))(
        ev, t["in/word_embs"], t["in/pos_onehot"], t["in/cap_lens"]))
    np.testing.assert_allclose(txt, t["out/text_emb"], atol=1e-5)


def test_strict_and_shape_errors(golden):
    state, _, _ = _state(golden)
    extra = dict(state, **{"motion_encoder.bogus": np.zeros(1)})
    with pytest.raises(ValueError, match=r"unused keys under 'motion_encoder.': \['motion_enc"):
        import_evaluator(_tiny(), extra)
    import_evaluator(_tiny(), extra, strict=False)
    missing = {k: v for k, v in state.items() if k != "motion_encoder.hidden"}
    with pytest.raises(KeyError, match="missing key 'motion_encoder.hidden'"):
        import_evaluator(_tiny(), missing)
    with pytest.raises(ValueError, match=r"'input_emb.weight' has shape \(32, 24\), expected"):
        import_motion_encoder(nnx.eval_shape(lambda: MotionEncoderBiGRUCo(20, 32, 24,
                                                                          rngs=nnx.Rngs(0))),
                              {k[len("motion_encoder."):]: v for k, v in state.items()
                               if k.startswith("motion_encoder.")})


def test_official_tar_layout(golden, tmp_path):
    """finest.tar as the T2M evaluator's trainer saves it, written by torch
    (tests/fixtures/torch/release/evaluator.tar): the three state_dicts under their names, plus
    the two Adam `optimizer.state_dict()`s, `epoch` and `iter`, which the importer ignores."""
    state, w, _ = _state(golden)
    path = rebuild("evaluator.tar", tmp_path / "finest.tar", GOLDEN)
    assert {"opt_text_encoder", "opt_motion_encoder", "epoch", "iter"} <= set(
        read_torch_file(path))
    flat = read_evaluator_checkpoint(path)
    assert set(flat) == set(state)
    ev = load_evaluator(path, **SIZES)
    emb = np.asarray(nnx.jit(lambda ev, x, n: ev.motion_embeddings(x, n))(
        ev, w["in/motions"], w["in/m_lens"]))
    np.testing.assert_allclose(emb[w["aux/align_idx"]], w["out/motion_emb"], atol=1e-5)
    write_torch_file(tmp_path / "other.tar", {"movement_encoder": {}})
    with pytest.raises(CheckpointError, match=r"no entries \['text_encoder', 'motion_encoder'\]"):
        read_evaluator_checkpoint(tmp_path / "other.tar")


def test_missing_checkpoint_message(tmp_path):
    with pytest.raises(FileNotFoundError, match="finest.tar"):
        read_evaluator_checkpoint(tmp_path / "finest.tar")


def test_evaluator_stats(shared_data, tmp_path):
    d = shared_data / "humanml3d" / "evaluator"
    mean, std = load_evaluator_stats(d / "eval_t2m_mean.npy", d / "eval_t2m_std.npy",
                                     dim_pose=263)
    assert mean.shape == std.shape == (263,) and mean.dtype == np.float32
    # Not the dataset statistics.
    assert np.abs(mean - np.load(shared_data / "humanml3d" / "Mean.npy")).max() > 1e-3
    x = np.random.default_rng(0).normal(size=(2, 5, 263)).astype(np.float32)
    np.testing.assert_allclose(np.asarray(normalize_for_evaluator(x, mean, std)),
                               (x - mean) / std, rtol=1e-6)
    with pytest.raises(FileNotFoundError, match="evaluator std file not found"):
        load_evaluator_stats(d / "eval_t2m_mean.npy", tmp_path / "nope.npy")
    with pytest.raises(ValueError, match=r"expected a \[251\] vector"):
        load_evaluator_stats(d / "eval_t2m_mean.npy", d / "eval_t2m_std.npy", dim_pose=251)
