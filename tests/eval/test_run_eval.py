"""`evaluate_run` / `tcat2m eval` on a tiny trained run.

The run is trained for a few steps on the synthetic dataset (as tests/test_end_to_end.py); the
evaluator is a randomly initialised `T2MEvaluator` at small sizes, saved as an `.npz` in the
official `finest.tar` key layout (the importer's names, `official/evaluator.py`); the GloVe
vectors are random over the real vocabulary (`../shared/data/glove`) when present, else over
a tiny vocabulary of the synthetic captions. The numbers are meaningless; the tests check the
structure, determinism, and contracts that hold for any weights (ground truth against itself:
FID 0, MPJPE 0, the same R-precision as the ground truth)."""

from __future__ import annotations

import json
import pickle
import shutil

import jax
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax import cli
from tcat2m_jax.config import EvalConfig
from tcat2m_jax.data.word_vectors import WordVectorizer
from tcat2m_jax.eval import run_eval
from tcat2m_jax.nn.evaluator import T2MEvaluator
from tests._shared_run import EVAL  # the small eval section of the shared run

SIZES = dict(dim_pose=263, dim_text_hidden=8, dim_motion_hidden=16, dim_movement_enc_hidden=16,
             dim_movement_latent=8, dim_coemb_hidden=8)

GEN_METRICS = {"top1", "top2", "top3", "matching_score", "fid", "diversity", "multimodality",
               "foot_skating_ratio"}


def _export_evaluator(ev: T2MEvaluator) -> dict[str, np.ndarray]:
    """Our modules -> the official state_dict names and torch layouts (inverse of the
    importer's table in official/evaluator.py)."""
    out = {}

    def linear(name, lin):
        out[name + ".weight"] = np.asarray(lin.kernel[...]).T
        out[name + ".bias"] = np.asarray(lin.bias[...])

    def conv(name, c):
        out[name + ".weight"] = np.transpose(np.asarray(c.kernel[...]), (2, 1, 0))
        out[name + ".bias"] = np.asarray(c.bias[...])

    def head(prefix, h):
        linear(prefix + "output_net.0", h.linear1)
        out[prefix + "output_net.1.weight"] = np.asarray(h.norm.scale[...])
        out[prefix + "output_net.1.bias"] = np.asarray(h.norm.bias[...])
        linear(prefix + "output_net.3", h.linear2)

    def gru(prefix, g):
        for ours, theirs in (("", ""), ("_rev", "_reverse")):
            out[f"{prefix}gru.weight_ih_l0{theirs}"] = np.asarray(getattr(g, "w_ih" + ours)[...]).T
            out[f"{prefix}gru.weight_hh_l0{theirs}"] = np.asarray(getattr(g, "w_hh" + ours)[...]).T
            out[f"{prefix}gru.bias_ih_l0{theirs}"] = np.asarray(getattr(g, "b_ih" + ours)[...])
            out[f"{prefix}gru.bias_hh_l0{theirs}"] = np.asarray(getattr(g, "b_hh" + ours)[...])
        out[prefix + "hidden"] = np.asarray(g.hidden[...])[:, None, :]

    m = ev.movement_encoder
    conv("movement_encoder.main.0", m.conv1)
    conv("movement_encoder.main.3", m.conv2)
    linear("movement_encoder.out_net", m.out_net)
    t = ev.text_encoder
    linear("text_encoder.pos_emb", t.pos_emb)
    linear("text_encoder.input_emb", t.input_emb)
    gru("text_encoder.", t.gru)
    head("text_encoder.", t.output_net)
    mo = ev.motion_encoder
    linear("motion_encoder.input_emb", mo.input_emb)
    gru("motion_encoder.", mo.gru)
    head("motion_encoder.", mo.output_net)
    return out


def _glove(root, data_dir):
    """A GloVe folder with random 300-d vectors (the real vocabulary when available)."""
    from tests.conftest import SHARED_DATA

    glove = root / "glove"
    glove.mkdir()
    shared = SHARED_DATA / "glove"
    if (shared / "our_vab_words.pkl").is_file() and (shared / "our_vab_idx.pkl").is_file():
        for name in ("our_vab_words.pkl", "our_vab_idx.pkl"):
            shutil.copy(shared / name, glove / name)
        with open(glove / "our_vab_words.pkl", "rb") as f:
            n = len(pickle.load(f))
    else:
        words = {"unk", "sos", "eos"}
        for p in (data_dir / "texts").glob("*.txt"):
            for line in p.read_text().splitlines():
                parts = line.split("#")
                if len(parts) > 1:
                    words |= {tok.rpartition("/")[0] for tok in parts[1].split()}
        words = sorted(w for w in words if w)
        with open(glove / "our_vab_words.pkl", "wb") as f:
            pickle.dump(words, f)
        with open(glove / "our_vab_idx.pkl", "wb") as f:
            pickle.dump({w: i for i, w in enumerate(words)}, f)
        n = len(words)
    rng = np.random.default_rng(0)
    np.save(glove / "our_vab_data.npy", rng.normal(size=(n, 300)).astype(np.float32))
    return glove


@pytest.fixture(scope="module")
def setup(tiny_run, tmp_path_factory):
    # The session's shared trained run (tests/_shared_run.py); its config's eval section is EVAL.
    assert tiny_run["config"].eval == EvalConfig(**EVAL)
    root = tmp_path_factory.mktemp("run_eval")
    data, workdir = tiny_run["data"], tiny_run["workdir"]
    ev = T2MEvaluator(**SIZES, rngs=nnx.Rngs(0))
    ev_path = root / "evaluator.npz"
    np.savez(ev_path, **_export_evaluator(ev))
    stats = root / "stats"
    stats.mkdir()
    rng = np.random.default_rng(1)
    mean = np.load(data / "Mean.npy") + 0.01 * rng.normal(size=263)
    np.save(stats / "eval_t2m_mean.npy", mean)
    np.save(stats / "eval_t2m_std.npy", np.load(data / "Std.npy") * 1.1)
    glove = _glove(root, data)
    cfg = EvalConfig(**EVAL, evaluator_mean=str(stats / "eval_t2m_mean.npy"),
                     evaluator_std=str(stats / "eval_t2m_std.npy"))
    import tcat2m_jax

    return {"data": data, "run": workdir, "evaluator": ev, "evaluator_path": ev_path,
            "stats": stats, "glove": glove, "vectorizer": WordVectorizer.from_dir(glove),
            "cfg": cfg, "pipe": tcat2m_jax.load(workdir), "root": root}


@pytest.fixture(scope="module")
def result(setup):
    s = setup
    return run_eval.evaluate_run(s["pipe"], s["data"], evaluator=s["evaluator_path"],
                                 word_vectorizer=s["vectorizer"], eval_config=s["cfg"], seed=0,
                                 true_base=True)


def test_exported_evaluator_imports_back_exactly(setup):
    """The test's .npz is in the importer's layout: importing it gives the same embeddings."""
    ev = run_eval.resolve_evaluator(setup["evaluator_path"], dim_pose=263)
    x = np.random.default_rng(0).normal(size=(2, 16, 263)).astype(np.float32)
    n = np.array([16, 8], np.int32)
    f = nnx.jit(lambda e, x, n: e.motion_embeddings(x, n))
    np.testing.assert_array_equal(np.asarray(f(ev, x, n)), np.asarray(f(setup["evaluator"], x, n)))


def test_structure_and_finite(result):
    assert set(result["generation"]) == GEN_METRICS
    assert set(result["ground_truth"]) == {"top1", "top2", "top3", "matching_score",
                                           "diversity", "foot_skating_ratio", "fid_halves"}
    assert result["ground_truth"]["fid_halves"]["mean"] > 0  # the noise floor of FID
    # The gait / jump checks of the generated motions and of the ground truth, by category.
    checks = result["motion_checks"]
    assert set(checks) == {"generated", "ground_truth", "reconstruction", "true_base"}
    # The masked transformer isolated: residual layers on the ground truth's base layer.
    assert set(result["true_base"]) == GEN_METRICS
    for side in checks.values():
        for category, entry in side.items():
            assert category in ("walk", "run", "jump")
            assert entry["samples"] >= 1 and 0 <= entry["pass_rate"] <= 1
    for section in ("generation", "ground_truth"):
        for name, v in result[section].items():
            assert set(v) == {"mean", "conf95"}, name
            assert np.isfinite(v["mean"]) and np.isfinite(v["conf95"]) and v["conf95"] >= 0
        g = result[section]
        assert 0 <= g["top1"]["mean"] <= g["top2"]["mean"] <= g["top3"]["mean"] <= 1
    assert 0 <= result["generation"]["foot_skating_ratio"]["mean"] <= 1
    rec = result["reconstruction"]
    assert {"fid", "mpjpe_mm", "mpjpe_global_mm", "top1", "matching_score", "diversity"} <= set(rec)
    assert all(np.isfinite(v) for v in rec.values()) and rec["mpjpe_mm"] > 0
    assert len(result["repeats"]) == EVAL["repeats"]
    assert result["num_samples"] == 12 and result["split"] == "test"
    json.dumps(result)  # JSON-serialisable as written by the CLI
    # Repeats draw differently (keys fold in the repeat index).
    assert result["repeats"][0]["diversity"] != result["repeats"][1]["diversity"]


def test_ground_truth_against_itself(setup):
    """A 'generator' returning the ground truth: FID ~ 0 and the ground truth's R-precision and
    MM-Dist; an identity 'tokenizer': reconstruction FID ~ 0, MPJPE 0. Generated and ground-
    truth motions take the same path into evaluator space, or these would differ."""
    s = setup
    from tcat2m_jax.data.dataset import MotionDataset

    dataset = MotionDataset.load(s["data"], s["pipe"].config.data, "test")
    mean = np.load(s["stats"] / "eval_t2m_mean.npy").astype(np.float32)
    std = np.load(s["stats"] / "eval_t2m_std.npy").astype(np.float32)
    common = dict(word_vectorizer=s["vectorizer"], mean=mean, std=std,
                  eval_config=EvalConfig(**dict(EVAL, repeats=1)), joints_num=22)
    out = run_eval.evaluate_generator(lambda key, b: (b["raw"], b["lengths"]), dataset,
                                      s["evaluator"], key=jax.random.key(0), **common)
    (r,) = out["repeats"]
    assert abs(r["fid"]) < 1e-3
    for k in ("top1", "top2", "top3", "matching_score", "foot_skating_ratio"):
        assert r[k] == r["gt_" + k], k
    from tcat2m_jax.eval.gait import FEET, MotionChecks

    references = run_eval.motion_check_references(
        MotionDataset.load(s["data"], s["pipe"].config.data, "train"), joints_num=22)
    gt_checks = run_eval.evaluate_generator(
        lambda key, b: (b["raw"], b["lengths"]), dataset, s["evaluator"], key=jax.random.key(0),
        check_references=references, **common)["motion_checks"]
    checks = MotionChecks(references, fps=dataset.config.fps, feet=FEET[22])
    rec = run_eval.reconstruction_metrics(lambda raw, lengths: raw, dataset, s["evaluator"],
                                          key=jax.random.key(1), checks=checks, **common)
    assert abs(rec["fid"]) < 1e-3 and rec["mpjpe_mm"] == rec["mpjpe_global_mm"] == 0.0
    # The identity's gait and jump checks are the ground truth's (the same clips, one batch).
    assert checks.summary() == gt_checks["ground_truth"] == gt_checks["generated"]


def test_a_drifting_root_is_a_global_error_only(setup):
    """A 'tokenizer' that adds 1 cm per frame to the root's forward velocity: every joint moves
    with the root, so the root-aligned MPJPE stays 0 while the global one grows."""
    s = setup
    from tcat2m_jax.data.dataset import MotionDataset

    dataset = MotionDataset.load(s["data"], s["pipe"].config.data, "test")
    mean = np.load(s["stats"] / "eval_t2m_mean.npy").astype(np.float32)
    std = np.load(s["stats"] / "eval_t2m_std.npy").astype(np.float32)

    def drift(raw, lengths):
        out = raw.copy()
        out[..., 2] += 0.01   # root linear velocity (z, in the root's facing frame), m / frame
        return out

    rec = run_eval.reconstruction_metrics(
        drift, dataset, s["evaluator"], key=jax.random.key(1), word_vectorizer=s["vectorizer"],
        mean=mean, std=std, eval_config=EvalConfig(**dict(EVAL, repeats=1)), joints_num=22)
    assert rec["mpjpe_mm"] < 1e-3
    assert rec["mpjpe_global_mm"] > 50.0   # >= 1 cm x the mean frame index of ~10+ frame clips


def test_to_evaluator_space():
    mean, std = np.arange(3, dtype=np.float32), np.array([1, 2, 4], np.float32)
    x = np.ones((2, 4, 3), np.float32)
    out = run_eval.to_evaluator_space(x, np.array([4, 2]), mean, std)
    np.testing.assert_allclose(out[0], np.broadcast_to((1 - mean) / std, (4, 3)))
    np.testing.assert_array_equal(out[1, 2:], 0)


def test_input_errors(setup, tmp_path):
    s = setup
    with pytest.raises(FileNotFoundError, match="evaluator checkpoint not found: .*finest.tar"):
        run_eval.resolve_evaluator(tmp_path / "finest.tar", dim_pose=263)
    with pytest.raises(ValueError, match="reads 263-dim motion features, the run's dataset has "
                                         "251"):
        run_eval.resolve_evaluator(s["evaluator_path"], dim_pose=251)
    with pytest.raises(TypeError, match="word_vectorizer: expected a WordVectorizer"):
        run_eval.evaluate_run(s["pipe"], s["data"], evaluator=s["evaluator"],
                              word_vectorizer=None, eval_config=s["cfg"])
    small = WordVectorizer(np.zeros((1, 16), np.float32), ["unk"], {"unk": 0})
    with pytest.raises(ValueError, match="16-dim vectors, the evaluator's text encoder reads "
                                         "300"):
        run_eval.evaluate_run(s["pipe"], s["data"], evaluator=s["evaluator"],
                              word_vectorizer=small, eval_config=s["cfg"])
    with pytest.raises(ValueError, match="eval_config.evaluator_mean: expected a path"):
        run_eval.evaluate_run(s["pipe"], s["data"], evaluator=s["evaluator"],
                              word_vectorizer=s["vectorizer"], eval_config=EvalConfig(**EVAL))
    with pytest.raises(FileNotFoundError, match="none of .*eval_t2m_mean.npy"):
        run_eval.find_evaluator_stats(tmp_path, "humanml3d")
    with pytest.raises(ValueError, match="config eval.mm_repeats: expected > mm_times=10"):
        EvalConfig(mm_repeats=10)


def test_cli_eval_same_seed_same_numbers(setup, result, tmp_path, capsys):
    """The CLI on the reloaded run, 1 repeat, seed 0: repeat 0 and the reconstruction are
    exactly those of `evaluate_run` with 2 repeats (repeat r depends only on seed and r)."""
    s = setup
    out = tmp_path / "metrics.json"
    rc = cli.main(["eval", "--run", str(s["run"]), "--data", str(s["data"]), "--evaluator",
                   str(s["evaluator_path"]), "--evaluator-stats", str(s["stats"]), "--glove",
                   str(s["glove"]), "--repeats", "1", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    metrics = json.loads(out.read_text())
    assert set(metrics["generation"]) == GEN_METRICS and len(metrics["repeats"]) == 1
    assert metrics["eval_config"]["batch_size"] == EVAL["batch_size"]  # the run's eval section
    assert "fid" in capsys.readouterr().out
    assert metrics["repeats"][0] == result["repeats"][0]
    assert metrics["reconstruction"] == result["reconstruction"]


@pytest.mark.parametrize("flag, value, message", [
    ("--evaluator", "missing/finest.tar", "--evaluator"),
    ("--evaluator-stats", "missing_stats", "--evaluator-stats"),
    ("--glove", "missing_glove", "--glove"),
    ("--run", "missing_run", "--run"),
])
def test_cli_eval_errors_name_the_missing_file(setup, tmp_path, capsys, flag, value, message):
    s = setup
    args = {"--run": str(s["run"]), "--data": str(s["data"]),
            "--evaluator": str(s["evaluator_path"]), "--evaluator-stats": str(s["stats"]),
            "--glove": str(s["glove"])}
    args[flag] = str(tmp_path / value)
    argv = ["eval"] + [x for kv in args.items() for x in kv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and value in err


def test_cli_eval_missing_vectors(setup, tmp_path, capsys):
    glove = tmp_path / "glove"
    glove.mkdir()
    for name in ("our_vab_words.pkl", "our_vab_idx.pkl"):
        shutil.copy(setup["glove"] / name, glove / name)
    s = setup
    rc = cli.main(["eval", "--run", str(s["run"]), "--data", str(s["data"]), "--evaluator",
                   str(s["evaluator_path"]), "--evaluator-stats", str(s["stats"]), "--glove",
                   str(glove)])
    assert rc == 2
    assert "our_vab_data.npy" in capsys.readouterr().err
