"""One training per stage directory (`train/workdir_lock.py`): a second process is refused with
the holder's pid, the first one's results stay intact, a dead holder's lock is taken over."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from tcat2m_jax.train.checkpoint import Checkpointer
from tcat2m_jax.train.logging import read_jsonl
from tcat2m_jax.train.workdir_lock import LOCK_NAME, WorkdirLockedError, stage_lock

sys.path.insert(0, str(Path(__file__).parent))
import _toy  # noqa: E402

pytestmark = pytest.mark.slow  # training runs (the fast tier leaves them out)

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"holder exited early: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"timed out waiting for {path}")
        time.sleep(0.05)


def test_second_training_is_refused_and_the_first_finishes_intact(tmp_path):
    work, release = tmp_path / "w", tmp_path / "release"
    first = subprocess.Popen([sys.executable, str(Path(_toy.__file__)), str(work), "10", "hold",
                              "5", str(release)], env=ENV, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(Path(f"{release}.waiting"), first)  # the first holds the lock, at step 5
        with pytest.raises(WorkdirLockedError, match=rf"another training is running here: pid "
                           rf"{first.pid} on .* holds .*{LOCK_NAME}"):
            _toy.run(work, 10)
        release.write_text("go")
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, err
    # The first run's results are those of an uninterrupted run: nothing of the second one.
    state, summary = _toy.run(tmp_path / "ref", 10)
    with Checkpointer(work / "checkpoints") as ckpt:
        assert ckpt.latest_step() == 10
        _, saved, _ = ckpt.restore_latest(_toy.init_state())
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    steps = [r["step"] for r in read_jsonl(work / "metrics.jsonl") if "train/loss" in r]
    assert steps == [2, 4, 6, 8, 10]
    assert json.loads((work / LOCK_NAME).read_text() or "{}") == {}  # released


def test_lock_of_a_dead_process_is_taken_over(tmp_path, capsys):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": pid, "host": "h", "time": 0}))
    with stage_lock(tmp_path):
        held = json.loads((tmp_path / LOCK_NAME).read_text())
        assert held["pid"] == os.getpid()
    assert f"taking over the lock of pid {pid} on h" in capsys.readouterr().err


def test_lock_is_reentrant_in_one_process(tmp_path):
    with stage_lock(tmp_path), stage_lock(tmp_path):
        pass
    with stage_lock(tmp_path):  # released after the outer block
        pass
