"""`train_evaluator` / `load_evaluator_run` (train/evaluator_loop.py) on a tiny synthetic set.

A few hundred steps at small sizes: the contrastive loss must fall and the validation
R-precision (24 clips, two of each action, in two batches of 12) must beat chance (3/12 for
top-3) by a margin sized from its measured spread (see the test); the exported evaluator
reloads with the same weights."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcat2m_jax.config import load_config
from tcat2m_jax.store.run_dir import load_evaluator_run, weights_digest
from tcat2m_jax.train.evaluator_loop import train_evaluator
from tcat2m_jax.train.logging import read_jsonl

pytestmark = pytest.mark.slow  # training runs (the fast tier leaves them out)

SMALL = dict(dim_text_hidden=32, dim_motion_hidden=32, dim_movement_enc_hidden=32,
             dim_movement_latent=32, dim_coemb_hidden=32, batch_size=12, movement_steps=30,
             num_steps=200, learning_rate=2e-3, log_every=10, checkpoint_every=100,
             eval_every=200)


def small_config():
    return load_config("tiny").replace(evaluator=SMALL)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    root = tmp_path_factory.mktemp("evaluator")
    write_synthetic_dataset(root / "data", clips_per_category=15, seed=2)
    summary = train_evaluator(small_config(), data_dir=root / "data", workdir=root / "run",
                              progress=False)
    return {"root": root, "summary": summary}


def test_loss_falls_and_r_precision_beats_chance(trained):
    """Validation top-3 >= 0.5 (12 of 24). Sized from its spread: over 9 trainings (data and
    training seeds 0-5 at the tests' `-O0`, 0-2 at XLA's default level) this setup scored
    top-3 0.667-0.958, mean 0.833, sd 0.116, so 0.5 is 2.9 sd below the mean and 4 clips below
    the lowest seen (the earlier 12 clips, one per action, scored 0.667-0.917 and one flipped
    clip decided a threshold of 8/12). An evaluator at chance (top-3 1/4 per clip) reaches
    12/24 with probability 0.7% (binomial), one that learned nothing therefore fails."""
    rows = [r for r in read_jsonl(trained["root"] / "run" / "evaluator" / "match" /
                                  "metrics.jsonl") if "train/loss" in r]
    first, last = rows[0]["train/loss"], rows[-1]["train/loss"]
    assert last < 0.5 * first, (first, last)
    val = trained["summary"]["eval"]
    assert val["batch"] == 12.0 and trained["summary"]["dataset"]["val_clips"] == 24
    assert val["top3"] >= 0.5, val  # chance: 3 / 12
    movement = read_jsonl(trained["root"] / "run" / "evaluator" / "movement" / "metrics.jsonl")
    assert movement[-1]["train/loss"] < movement[0]["train/loss"]


def test_exported_evaluator_reloads(trained):
    run = load_evaluator_run(trained["root"] / "run")
    meta = json.loads((run.final_dir / "meta.json").read_text())
    from flax import nnx

    assert weights_digest(nnx.state(run.evaluator, nnx.Param)) == meta["weights_sha256"]
    assert run.identity["weights_sha256"] == trained["summary"]["identity"]["weights_sha256"]
    assert run.evaluator.dim_pose == 263 and run.mean.shape == run.std.shape == (263,)
    assert meta["word_vectors"]["kind"] == "minilm_input"
    vec = run.vectorizer([["walk/VERB", "forward/ADV"]])
    assert vec.dim == meta["sizes"]["dim_word"] == 384


def test_done_run_resumes_without_training(trained):
    again = train_evaluator(small_config(), data_dir=trained["root"] / "data",
                            workdir=trained["root"] / "run", progress=False)
    assert again["start_step"] == again["final_step"] == SMALL["num_steps"]
    assert again["identity"] == trained["summary"]["identity"]


def test_only_the_evaluator_settings_block_resuming(trained):
    """A tokenizer or transformer setting changed since the evaluator trained: it resumes (as
    done); a changed evaluator setting is refused with the field named."""
    changed = small_config().replace(tcc={"variance_eps": 1e-3}, vq={"width": 64},
                                     transformer_train={"learning_rate": 1e-4})
    again = train_evaluator(changed, data_dir=trained["root"] / "data",
                            workdir=trained["root"] / "run", progress=False)
    assert again["start_step"] == again["final_step"] == SMALL["num_steps"]
    other = small_config().replace(evaluator={"dim_text_hidden": 64})
    with pytest.raises(ValueError, match="evaluator.dim_text_hidden: saved 32, given 64"):
        train_evaluator(other, data_dir=trained["root"] / "data",
                        workdir=trained["root"] / "run", progress=False)


def test_missing_and_incompatible_runs(trained, tmp_path):
    with pytest.raises(FileNotFoundError, match="no trained evaluator .*tcat2m train-evaluator"):
        load_evaluator_run(tmp_path)
    final = tmp_path / "evaluator" / "final"
    final.mkdir(parents=True)
    for name in ("mean.npy", "std.npy"):
        np.save(final / name, np.ones(263, np.float32))
    (final / "state").mkdir()
    (final / "meta.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="format 'something-else'"):
        load_evaluator_run(tmp_path)


def test_too_small_train_split(tmp_path):
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "d", clips_per_category=1, seed=0,
                            categories=("walk", "run"))
    with pytest.raises(ValueError, match="fewer than evaluator.batch_size=12"):
        train_evaluator(small_config(), data_dir=tmp_path / "d", workdir=tmp_path / "w",
                        progress=False)
