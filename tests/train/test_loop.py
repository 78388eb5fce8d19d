"""The generic loop on a toy problem: exact resume (SIGKILL, SIGTERM), NaN guard, config check."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from tcat2m_jax.store.run_dir import check_or_write_config
from tcat2m_jax.train.checkpoint import Checkpointer
from tcat2m_jax.train.logging import read_jsonl
from tcat2m_jax.train.loop import NonFiniteLossError

sys.path.insert(0, str(Path(__file__).parent))
import _toy  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _assert_same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 10-step run."""
    state, summary = _toy.run(tmp_path_factory.mktemp("ref"), 10)
    assert summary["final_step"] == 10 and not summary["interrupted"]
    return state


@pytest.mark.slow  # child processes
def test_sigkill_then_resume_is_exact(tmp_path, reference):
    # A separate process kills itself with SIGKILL (no handler can run) before step 7.
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, str(Path(_toy.__file__)), str(tmp_path), "10", "7"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr
    latest = Checkpointer(tmp_path / "checkpoints").latest_step()
    assert latest in (3, 6), latest  # 6 may have been cut mid-write: then 3 is the latest
    state, summary = _toy.run(tmp_path, 10)
    assert summary["start_step"] == latest and summary["final_step"] == 10
    _assert_same(state, reference)
    steps = [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")]
    assert steps == sorted(set(steps)), steps  # resumed log has no duplicated steps


def test_sigterm_saves_and_resume_is_exact(tmp_path, reference):
    state, summary = _toy.run(tmp_path, 10, term_at=4, checkpoint_every=100)
    assert summary["interrupted"] and summary["signal"] == "SIGTERM"
    assert summary["final_step"] == 5  # the step in flight completes, then the loop stops
    assert Checkpointer(tmp_path / "checkpoints").latest_step() == 5
    state, summary = _toy.run(tmp_path, 10)
    assert summary["start_step"] == 5
    _assert_same(state, reference)


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"loss = nan at step 6.*last good checkpoint is "
                       r"step 4"):
        _toy.run(tmp_path, 10, nan_at=5, checkpoint_every=2, log_every=3)
    ckpt = Checkpointer(tmp_path / "checkpoints")
    assert ckpt.latest_step() == 4
    state, _ = ckpt.restore(4, _toy.init_state())
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state["params"]))


def test_eval_and_metrics_logged(tmp_path):
    calls = []

    def eval_fn(state, step):
        calls.append(step)
        return {"err": float(np.abs(np.asarray(state["params"]["b"])))}

    _, summary = _toy.run(tmp_path, 6, eval_fn=eval_fn)
    assert calls == [4, 6]
    recs = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in recs if "train/loss" in r] == [2, 4, 6]
    assert [r["step"] for r in recs if "val/err" in r] == [4, 6]
    assert summary["eval"]["err"] == recs[-1]["val/err"]
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))


def test_config_check(tmp_path):
    cfg = {"a": {"x": 1, "n": 10}, "b": [1, 2]}
    check_or_write_config(tmp_path, cfg)
    check_or_write_config(tmp_path, cfg)  # identical: fine
    check_or_write_config(tmp_path, {"a": {"x": 1, "n": 20}, "b": [1, 2]}, may_differ=["a.n"])
    assert json.loads((tmp_path / "config.json").read_text())["a"]["n"] == 20
    with pytest.raises(ValueError, match=r"different config \(a\.x: saved 1, given 2\)"):
        check_or_write_config(tmp_path, {"a": {"x": 2, "n": 20}, "b": [1, 2]})


def test_progress_line_and_log_truncation(tmp_path):
    import io

    from tcat2m_jax.runtime.progress import Progress
    from tcat2m_jax.train.logging import MetricsLogger

    stream = io.StringIO()
    bar = Progress(100, stream=stream, width=10)
    bar.update(0, force=True)
    assert "compiling" in stream.getvalue()
    bar.restart_clock(0)
    bar.update(50, "loss 1", force=True)
    last = stream.getvalue().splitlines()[-1]
    assert last.startswith("[#####-----]  50/100  50%") and "steps/s ETA 0:00:" in last
    assert last.endswith("loss 1")

    log = MetricsLogger(tmp_path, tensorboard=False)
    for s in (1, 2, 3):
        log.write(s, {"loss": float(s)})
    log.close()
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 4, "lo')  # a line cut short by a kill
    MetricsLogger(tmp_path, resume_step=2, tensorboard=False).close()
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")] == [1, 2]


@pytest.mark.parametrize("like", [
    {"a": {"weight": np.ones((2, 3), np.float32)}},  # renamed leaf
    {"a": {"kernel": np.ones((2, 3), np.float32)}},  # transposed leaf
], ids=["renamed", "transposed"])
def test_restore_of_another_layout_names_the_checkpoint(tmp_path, like):
    with Checkpointer(tmp_path, async_save=False) as ckpt:
        ckpt.save(1, {"a": {"kernel": np.ones((3, 2), np.float32)}})
    with Checkpointer(tmp_path, async_save=False) as ckpt, \
            pytest.raises(ValueError, match=r"checkpoint .*1: its arrays do not match"):
        ckpt.restore(1, jax.tree.map(jax.numpy.asarray, like))


def test_kill_during_a_checkpoint_write_then_resume_is_exact(tmp_path, reference):
    # SIGKILL right after checkpoint 6 started to be written (in orbax's background thread).
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, str(Path(_toy.__file__)), str(tmp_path), "10", "save",
                           "6"], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr
    state, summary = _toy.run(tmp_path, 10)
    assert summary["start_step"] in (3, 6) and summary["final_step"] == 10
    _assert_same(state, reference)


def _truncate_arrays(checkpoint: Path) -> None:
    files = [p for p in (checkpoint / "state").rglob("*") if p.is_file() and "/d/" in str(p)]
    assert files
    for p in files:
        p.write_bytes(p.read_bytes()[:10])


def test_resume_skips_a_damaged_latest_checkpoint(tmp_path, reference, capsys):
    _toy.run(tmp_path, 9)  # checkpoints 3, 6, 9
    _truncate_arrays(tmp_path / "checkpoints" / "9")
    state, summary = _toy.run(tmp_path, 10)
    assert summary["start_step"] == 6 and summary["skipped_checkpoints"] == [9]
    _assert_same(state, reference)
    err = capsys.readouterr().err
    assert "warning: skipped checkpoint 9, it does not restore (moved to " in err
    assert "resuming from checkpoint 6" in err
    assert (tmp_path / "checkpoints" / "damaged-9" / "state").is_dir()
    assert Checkpointer(tmp_path / "checkpoints").all_steps()[-2:] == [9, 10]  # 9 written anew


def test_resume_with_no_intact_checkpoint_names_the_newest(tmp_path):
    _toy.run(tmp_path, 6, checkpoint_every=3)
    for step in (3, 6):
        _truncate_arrays(tmp_path / "checkpoints" / str(step))
    with pytest.raises(ValueError, match=r"checkpoint .*checkpoints/6: its arrays do not match "
                       r".* or its files are damaged"):
        _toy.run(tmp_path, 10)
    assert Checkpointer(tmp_path / "checkpoints").all_steps() == [3, 6]  # nothing moved
