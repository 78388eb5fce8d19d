"""`train_vq` end to end on a small synthetic dataset: exact resume, outputs, clear errors."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from tcat2m_jax.config import Config
from tcat2m_jax.data.dataset import MotionDataset
from tcat2m_jax.store.run_dir import load_vq
from tcat2m_jax.train.logging import read_jsonl
from tcat2m_jax.train.vq_loop import train_vq

sys.path.insert(0, str(Path(__file__).parent))
from _micro import micro_config  # noqa: E402

pytestmark = pytest.mark.slow  # training runs (the fast tier leaves them out)


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    out = tmp_path_factory.mktemp("synth")
    write_synthetic_dataset(out, clips_per_category=4, seed=0,
                            categories=("walk", "jump", "wave"))
    return out


@pytest.fixture(scope="module")
def config() -> Config:
    return micro_config()


@pytest.fixture(scope="module")
def reference(synth, config, tmp_path_factory):
    work = tmp_path_factory.mktemp("ref")
    summary = train_vq(config, data_dir=synth, workdir=work, progress=False)
    return work, summary


def _final_params(work: Path):
    model, codebooks = load_vq(work)
    from flax import nnx

    return jax.tree.leaves((nnx.state(model, nnx.Param), codebooks))


def test_outputs(reference, config):
    work, summary = reference
    assert summary["final_step"] == config.vq_train.num_steps and not summary["interrupted"]
    assert (work / "config.json").is_file()
    recs = read_jsonl(work / "vq" / "metrics.jsonl")
    train = [r for r in recs if "train/loss" in r]
    val = [r for r in recs if "val/mpjpe_mm" in r]
    assert [r["step"] for r in train] == [2, 4, 6]
    assert [r["step"] for r in val] == [3, 6]
    for key in ("train/lr", "train/perplexity", "train/code_usage", "train/tcc",
                "train/steps_per_s"):
        assert key in train[-1], key
    for key in ("val/mpjpe_global_mm", "val/l1_ric", "val/l1_contacts"):
        assert np.isfinite(val[-1][key]), key
    assert list((work / "vq" / "tensorboard").glob("events.out.tfevents.*"))
    model, codebooks = load_vq(work)
    assert codebooks.codebook.shape == (2, 16, 16)
    # The exported tokenizer is the last checkpoint's model (params and codebooks).
    from tcat2m_jax.nn.build import build_tokenizer
    from tcat2m_jax.train.checkpoint import Checkpointer
    from tcat2m_jax.train.vq_step import init_vq_state

    _, like = init_vq_state(build_tokenizer(config), config)
    _, state, _ = Checkpointer(work / "vq" / "checkpoints").restore_latest(like)
    for a, b in zip(_final_params(work), jax.tree.leaves((state.params, state.extras["codebooks"])),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    motion = jax.ShapeDtypeStruct((1, 16, 263), np.float32)
    codes = jax.eval_shape(model.tokenize, motion, codebooks)
    assert codes.shape == (1, 4, 2)
    assert jax.eval_shape(model.decode_codes, codes, codebooks).shape == (1, 16, 263)


def test_sigterm_then_resume_is_exact(reference, synth, config, tmp_path, monkeypatch):
    ref_work, _ = reference
    original = MotionDataset.vq_category_batch

    def interrupting(self, seed, step, batch_size, **kw):
        if step == 4:  # asks to stop while step 4 is being prepared (a real SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self, seed, step, batch_size, **kw)

    monkeypatch.setattr(MotionDataset, "vq_category_batch", interrupting)
    summary = train_vq(config, data_dir=synth, workdir=tmp_path, progress=False)
    assert summary["interrupted"] and summary["final_step"] == 5
    assert summary["final_dir"] is None and not (tmp_path / "vq" / "final").exists()
    monkeypatch.setattr(MotionDataset, "vq_category_batch", original)
    summary = train_vq(config, data_dir=synth, workdir=tmp_path, progress=False)
    assert summary["start_step"] == 5 and summary["final_step"] == 6
    for a, b in zip(_final_params(tmp_path), _final_params(ref_work), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    steps = [r["step"] for r in read_jsonl(tmp_path / "vq" / "metrics.jsonl")
             if "train/loss" in r]
    assert steps == [2, 4, 5, 6]  # the interrupted run logged its partial window at 5


def test_resume_refuses_another_config(reference, synth, config):
    work, _ = reference
    other = config.replace(vq_train={"learning_rate": 5e-4})
    with pytest.raises(ValueError, match=r"vq_train\.learning_rate: saved 0\.001, given 0\.0005"):
        train_vq(other, data_dir=synth, workdir=work, progress=False)


def test_missing_or_incompatible_dataset(tmp_path, synth, config):
    with pytest.raises(FileNotFoundError, match="dataset directory not found"):
        train_vq(config, data_dir=tmp_path / "nope", workdir=tmp_path / "w", progress=False)
    kit = config.replace(data={"dataset": "kit", "joints_num": 21, "feature_dim": 251})
    with pytest.raises(ValueError, match="251"):
        train_vq(kit, data_dir=synth, workdir=tmp_path / "w2", progress=False)


def test_load_vq_without_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="no trained tokenizer"):
        load_vq(tmp_path)


def test_cli_train_vq(synth, tmp_path, capsys):
    import json

    from tcat2m_jax.cli import main

    cfg = tmp_path / "micro_cfg.py"
    here = str(Path(__file__).parent)
    cfg.write_text(f"import sys\nsys.path.insert(0, {here!r})\nfrom _micro import micro_config"
                   "\n\n\ndef get_config():\n    return micro_config()\n")
    work = tmp_path / "w"
    # --steps only changes loop fields: the step compiled by the other tests is reused.
    rc = main(["train-vq", "--config", str(cfg), "--data", str(synth), "--workdir", str(work),
               "--steps", "2"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert json.loads(out.out)["final_step"] == 2
    assert "steps/s" in out.err or "compiling" in out.err  # the progress bar went to stderr
    assert main(["train-vq", "--config", str(cfg), "--data", str(tmp_path / "none"),
                 "--workdir", str(work)]) == 2
    assert "dataset directory not found" in capsys.readouterr().err


def test_training_refused_while_another_process_holds_the_stage(synth, config, tmp_path):
    import subprocess

    from tcat2m_jax.train.workdir_lock import WorkdirLockedError

    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from tcat2m_jax.train.workdir_lock import stage_lock\n"
         f"with stage_lock({str(tmp_path / 'vq')!r}):\n"
         "    print('held', flush=True)\n    sys.stdin.read()\n"],
        env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2])),
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(WorkdirLockedError, match=rf"pid {holder.pid} on "):
            train_vq(config, data_dir=synth, workdir=tmp_path, progress=False)
        assert not (tmp_path / "config.json").exists()  # refused before anything was written
    finally:
        holder.communicate("", timeout=60)


def test_no_clip_long_enough_names_the_cause(synth, config, tmp_path):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(synth, data)
    shutil.rmtree(data / "new_joint_vecs")
    (data / "new_joint_vecs").mkdir()
    with pytest.raises(ValueError, match=r"no clip has >= window_size=16 frames; 0 clips from "
                       r"\d+ ids in train.txt; skipped: missing_motion \d+ \(first: no motion "
                       r"file .*new_joint_vecs/.*\.npy\)$"):
        train_vq(config, data_dir=data, workdir=tmp_path / "w", progress=False)
