"""`train_mask(..., evaluator_run=W)` keeps `W/mask/best/` at the lowest validation FID
(train/best_checkpoint.py), on a copy of the shared tiny run's tokenizer."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tcat2m_jax.store.run_dir import load_evaluator_run, load_stage
from tcat2m_jax.train.evaluator_loop import train_evaluator
from tcat2m_jax.train.logging import read_jsonl
from tcat2m_jax.train.transformer_loop import train_mask, train_res
from tests.train.test_evaluator_loop import SMALL


@pytest.fixture(scope="module")
def setup(tiny_run, tmp_path_factory):
    root = tmp_path_factory.mktemp("best")
    config = tiny_run["config"].replace(
        evaluator=dict(SMALL, movement_steps=2, num_steps=2),
        transformer_train={"num_steps": 6, "eval_every": 2, "checkpoint_every": 2,
                           "log_every": 2})
    train_evaluator(config, data_dir=tiny_run["data"], workdir=root / "ev", progress=False)
    run = root / "run"
    for part in ("vq", "cache"):
        shutil.copytree(tiny_run["workdir"] / part, run / part)
    return {"config": config, "data": tiny_run["data"], "run": run,
            "evaluator": load_evaluator_run(root / "ev")}


@pytest.mark.parametrize("stage, train", [("mask", train_mask), ("res", train_res)])
def test_best_is_the_lowest_validation_fid(setup, stage, train):
    s = setup
    summary = train(s["config"], data_dir=s["data"], workdir=s["run"], progress=False,
                    evaluator_run=s["evaluator"])
    fids = {r["step"]: r["val/fid"] for r in read_jsonl(s["run"] / stage / "metrics.jsonl")
            if "val/fid" in r}
    assert sorted(fids) == [2, 4, 6] and all(np.isfinite(list(fids.values())))
    tops = [r["val/top3"] for r in read_jsonl(s["run"] / stage / "metrics.jsonl")
            if "val/top3" in r]
    assert len(tops) == 3 and all(0.0 <= t <= 1.0 for t in tops)
    best = json.loads((s["run"] / stage / "best" / "best.json").read_text())
    step = min(fids, key=fids.get)
    assert best["step"] == step and best["fid"] == pytest.approx(fids[step])
    assert best["evaluator"]["weights_sha256"] == s["evaluator"].identity["weights_sha256"]
    assert summary["eval"]["best_fid"] == pytest.approx(best["fid"])
    model = load_stage(s["run"], stage, "best")
    assert type(model) is type(load_stage(s["run"], stage))


def test_needs_a_generating_stage(setup):
    from tcat2m_jax.train.best_checkpoint import fid_keeper

    with pytest.raises(ValueError, match="stage 'length' generates no motion"):
        fid_keeper("length", setup["config"], None, None, None, setup["run"],
                   setup["evaluator"], lambda *a: None)


def test_r_precision_in_groups_of_32():
    from tcat2m_jax.train.best_checkpoint import r_precision_in_groups

    rng = np.random.default_rng(0)
    texts = rng.normal(size=(70, 8))
    assert r_precision_in_groups(texts, texts) == [1.0, 1.0, 1.0]  # 64 rows in 2 groups
    top = r_precision_in_groups(texts, rng.normal(size=(70, 8)))  # unrelated: near chance
    assert top[2] < 0.4  # chance 3/32 = 0.094; 0.4 is > 5 binomial sd above it at n = 64
    assert r_precision_in_groups(texts[:5], texts[:5]) == [1.0, 1.0, 1.0]  # one group of 5
