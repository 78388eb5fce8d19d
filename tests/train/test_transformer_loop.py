"""A transformer stage of the shared tiny run trained again: interrupted, it writes no `final/`
and says so in its summary; resumed, it completes and exports."""

from __future__ import annotations

import json
import os
import shutil
import signal

import numpy as np
import pytest

from tcat2m_jax.train.checkpoint import Checkpointer
from tcat2m_jax.train.token_cache import TokenSet
from tcat2m_jax.train.transformer_loop import train_mask
from tests._shared_run import shared_config


@pytest.fixture
def run_without_mask(tiny_run, tmp_path):
    work = tmp_path / "run"
    shutil.copytree(tiny_run["workdir"], work)
    shutil.rmtree(work / "mask")
    return work


def test_interrupted_stage_writes_no_final(tiny_run, run_without_mask, monkeypatch):
    config = shared_config().replace(transformer_train={"num_steps": 3})
    original = TokenSet.batch

    def interrupting(self, seed, step, batch_size, **kwargs):
        if step == 1:  # a real SIGTERM while step 1 is being prepared
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self, seed, step, batch_size, **kwargs)

    monkeypatch.setattr(TokenSet, "batch", interrupting)
    summary = train_mask(config, data_dir=tiny_run["data"], workdir=run_without_mask,
                         progress=False)
    assert summary["interrupted"] and summary["final_step"] == 2
    assert summary["final_dir"] is None and not (run_without_mask / "mask" / "final").exists()
    assert Checkpointer(run_without_mask / "mask" / "checkpoints").latest_step() == 2
    monkeypatch.setattr(TokenSet, "batch", original)
    summary = train_mask(config, data_dir=tiny_run["data"], workdir=run_without_mask,
                         progress=False)
    assert summary["start_step"] == 2 and not summary["interrupted"]
    meta = json.loads((run_without_mask / "mask" / "final" / "meta.json").read_text())
    assert meta["step"] == 3


def test_random_crops_train_from_a_cache_of_every_crop(tiny_run, run_without_mask, monkeypatch):
    """`transformer_train.random_crop`: the train split's tokens are cached with every crop the
    official loader draws, and the batches the step sees are crops (some one unit shorter than
    the clip's whole units), not the clips from frame 0; with `length_buckets` each cut to its
    bucket's longest clip."""
    config = shared_config().replace(transformer_train={"num_steps": 2, "random_crop": True,
                                                        "length_buckets": 2})
    seen = []
    original = TokenSet.batch

    def recording(self, seed, step, batch_size, **kwargs):
        out = original(self, seed, step, batch_size, **kwargs)
        seen.append((self, kwargs, out,
                     original(self, seed, step, batch_size, **{**kwargs, "random_crop": False})))
        return out

    monkeypatch.setattr(TokenSet, "batch", recording)
    summary = train_mask(config, data_dir=tiny_run["data"], workdir=run_without_mask,
                         progress=False)
    assert not summary["interrupted"] and (run_without_mask / "mask" / "final").is_dir()
    records = [json.loads(p.read_text())
               for p in (run_without_mask / "cache").glob("tokens-*.json")]
    assert {(r["split"], r["crops"]) for r in records} >= {("train", True), ("val", False)}
    train = [(s, out, plain) for s, kw, out, plain in seen if kw.get("random_crop")]
    assert len(train) == 2 and all(s.has_crops for s, _, _ in train)
    for tokens, out, plain in train:  # the same clips and captions, their codes from a crop
        np.testing.assert_array_equal(out["cond"], plain["cond"])
        assert np.all(out["lengths"] * 4 == out["frames"])
        assert np.all((out["codes"][..., 0] >= 0).sum(1) == out["lengths"])
        assert np.all(np.isin(plain["frames"] - out["frames"], [0, 4]))
        widths = {int(tokens.lengths[g].max()) for g in tokens.length_buckets(2)}
        assert out["codes"].shape[1] == plain["codes"].shape[1] in widths
        assert out["codes"].shape[1] >= plain["lengths"].max()
    shorter = np.concatenate([plain["frames"] - out["frames"] for _, out, plain in train])
    assert 0 < np.mean(shorter == 4) < 1  # the official coin: a third one unit shorter
