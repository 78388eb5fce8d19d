"""Hostile cases on a real full disk (a small tmpfs, `small_disk`): training stops at the first
checkpoint that cannot be written, with one message naming the folder and the free space, keeps
the last good checkpoint and leaves no partial one; `generate`, `data synth` and the Python
writers name the file, say the disk is full and leave no partial file.

The disk is filled at a chosen moment (`fill_disk`), so each case fails where it says whatever
the size of a checkpoint or a motion file.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tcat2m_jax import cli, fs
from tcat2m_jax.train.checkpoint import Checkpointer, CheckpointWriteError
from tcat2m_jax.train.loop import LoopOptions, train_loop

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import _toy  # noqa: E402


def fill_disk(folder: Path, *, leave: int = 0) -> Path:
    """Fill the file system of `folder` with zeros until it is full, then free `leave` bytes
    (a multiple of the page size) again."""
    spare = folder / "spare.bin"
    if leave:
        spare.write_bytes(b"\0" * leave)
    filler = folder / "filler.bin"
    with open(filler, "wb", buffering=0) as f:
        for size in (1 << 16, 512):  # big chunks, then the last pages
            try:
                while True:
                    f.write(b"\0" * size)
            except OSError:
                pass
    if leave:
        spare.unlink()
    return filler


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.endswith("-tmp") or ".tmp" in p.name]


# ---------------------------------------------------------------------------------------------
# training


@pytest.mark.parametrize("leave", [0, 4096], ids=["no-space", "space-for-the-arrays-only"])
def test_training_stops_at_the_first_checkpoint_the_disk_cannot_hold(small_disk, capfd, leave):
    """Checkpoint 3 is written; then the disk fills; checkpoint 6 fails (refused before writing
    when nothing is free, failing in orbax's write when 4 KiB are: the toy's arrays fit, the
    checkpoint's files do not) and the run stops there, not at the end."""
    workdir = small_disk("16m") / "work"
    seen: list[int] = []

    def batches(step):
        seen.append(step)
        if step == 4:
            deadline = time.monotonic() + 60  # checkpoint 3 is written in the background
            while not (workdir / "checkpoints" / "3").is_dir():
                assert time.monotonic() < deadline, "checkpoint 3 was never written"
                time.sleep(0.01)
            fill_disk(workdir.parent, leave=leave)
        return _toy.batch_fn(step)

    options = LoopOptions(num_steps=12, log_every=100, checkpoint_every=3, eval_every=100,
                          progress=False)
    with pytest.raises(CheckpointWriteError) as info:
        train_loop(state=_toy.init_state(), step_fn=_toy.step_fn, batch_fn=batches,
                   workdir=workdir, options=options)
    message = str(info.value)
    assert str(workdir / "checkpoints") in message
    assert "checkpoint 6 not written: the disk is full" in message
    assert "free on" in message and "the last good checkpoint, step 3, is kept" in message
    assert max(seen) <= 8  # stopped at the failed save (or, written in the background, before
    # the next one), not at step 12
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ERROR:absl" not in err, err
    assert _leftovers(workdir) == []
    with Checkpointer(workdir / "checkpoints") as ckpt:
        assert ckpt.all_steps() == [3]
        step, state, _ = ckpt.restore_latest(_toy.init_state())
    assert step == 3 and int(state["step"]) == 3


def test_train_vq_on_a_disk_for_one_checkpoint_is_one_message(small_disk, tmp_path, capfd):
    """The tiny config (a checkpoint of about 5 MiB) on an 8 MiB disk: checkpoint 2 is written,
    checkpoint 4 cannot be, and `train-vq` says so in one line and exits 1."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    data = tmp_path / "synth"
    write_synthetic_dataset(data, clips_per_category=3, categories=("walk", "jump", "wave"))
    workdir = small_disk("8m") / "work"
    rc = cli.main(["train-vq", "--config", "tiny", "--data", str(data), "--workdir",
                   str(workdir), "--steps", "8", "--set", "vq_train.checkpoint_every=2",
                   "--set", "vq_train.eval_every=100"])
    err = capfd.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line.lower() or "warning" in line]
    assert rc == 1, err
    assert "Traceback" not in err and "ERROR:absl" not in err, err
    assert len(errors) == 1, errors
    assert errors[0].startswith(f"tcat2m: error: {workdir}/vq/checkpoints: checkpoint 4 not "
                                "written: the disk is full"), errors
    assert "free on" in errors[0] and "step 2, is kept" in errors[0]
    assert _leftovers(workdir) == []
    assert sorted(p.name for p in (workdir / "vq" / "checkpoints").iterdir()) == ["2"]


# ---------------------------------------------------------------------------------------------
# writers: the Python API and the CLI


def test_a_write_onto_a_full_disk_names_the_file_and_leaves_nothing(small_disk):
    disk = small_disk("1m")
    fill_disk(disk)
    target = disk / "out" / "motion.npy"
    target.parent.mkdir()
    with pytest.raises(fs.DiskFullError) as info:
        fs.save_npy(target, np.zeros((200, 263), np.float32))
    assert info.value.filename == str(target)
    assert "the disk is full" in str(info.value) and "free on" in str(info.value)
    assert list(target.parent.iterdir()) == []


def test_a_write_that_runs_out_midway_removes_the_partial_file(small_disk):
    disk = small_disk("1m")
    target = disk / "big.npy"
    with pytest.raises(fs.DiskFullError,
                       match=r"the disk is full.*the partial file was removed.*big\.npy"):
        fs.save_npy(target, np.zeros((2 << 20,), np.uint8))  # 2 MiB onto 1 MiB
    assert list(disk.iterdir()) == []


def test_an_old_file_survives_a_replacement_that_does_not_fit(small_disk):
    disk = small_disk("1m")
    target = disk / "keep.txt"
    fs.write_text(target, "the old content\n")
    with pytest.raises(fs.DiskFullError):
        fs.write_bytes(target, b"x" * (2 << 20))
    assert target.read_text() == "the old content\n"
    assert [p.name for p in disk.iterdir()] == ["keep.txt"]


def test_data_synth_onto_a_small_disk_is_refused_before_writing(small_disk, capfd):
    out = small_disk("1m") / "synth"
    rc = cli.main(["data", "synth", "--out", str(out), "--clips-per-category", "24"])
    err = capfd.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.startswith("tcat2m: error: clips_per_category (--clips-per-category): 24 clips "
                          "per action (288 clips) need about "), err
    assert "free on" in err and "choose fewer clips or another --out" in err
    assert not out.exists() or list(out.rglob("*")) == []


def test_data_synth_that_runs_out_midway_names_the_file_and_leaves_no_partial_one(small_disk):
    """Room for the estimate of one clip (a clip of the middle length), not for the longest:
    squat's first clip (seed 0) is 195 frames."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    disk = small_disk("2m")
    fill_disk(disk, leave=192 * 1024)
    out = disk / "synth"
    with pytest.raises(fs.DiskFullError) as info:
        write_synthetic_dataset(out, clips_per_category=1, categories=("squat",))
    assert info.value.filename.startswith(str(out / "new_joint_vecs"))
    assert "the disk is full" in str(info.value) and "the partial file was removed" in \
        str(info.value)
    assert _leftovers(out) == []
    assert [p for p in out.rglob("*") if p.is_file()] == []


def test_generate_onto_a_full_disk_is_one_line_and_leaves_no_file(small_disk, tmp_path, capfd):
    from tcat2m_jax.store.shipped import shipped_run

    run = shipped_run("small-synth", cache_dir=tmp_path / "models")
    disk = small_disk("4m")
    out = disk / "out"
    fill_disk(disk, leave=64 * 1024)  # room for a little, not for 8 motions and their GIFs
    rc = cli.main(["generate", "a person walks", "--run", str(run), "--length", "120",
                   "--num-samples", "8", "--out", str(out)])
    err = capfd.readouterr().err
    assert rc == 1, err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"tcat2m: error: {out}/") and ": the disk is full (" in line, err
    assert not out.exists() or [p for p in out.iterdir()] == []


def test_an_unnamed_full_disk_error_is_said_with_the_output_and_its_free_space(tmp_path):
    """ENOSPC from a writer that names no file (tensorboard, numpy's short write): the CLI says
    the disk is full and names the command's output folder."""
    import errno

    line = cli._one_line(OSError(errno.ENOSPC, "No space left on device"), where=tmp_path)
    assert line.startswith(f"{tmp_path}: the disk is full (") and "free on" in line
    assert cli._one_line(OSError("31560 requested and 24544 written")).startswith(
        "the disk is full (31560 requested")
    assert cli._one_line(OSError(errno.EACCES, "Permission denied", "x")) == \
        "x: Permission denied"


def test_waiting_for_orbax_writers_does_not_raise_their_write_error_again():
    """Orbax's future threads re-raise a failed write's error from `join`; the failure is
    reported once, by the checkpointer, so the wait at close must not raise it over that
    report (the disk-full run above raised orbax's ValueError instead, now and then)."""
    import threading

    from tcat2m_jax.train import checkpoint

    done = threading.Event()

    class Writer(threading.Thread):  # stands for orbax's `_SignalingThread`, still running
        def join(self, timeout=None):
            done.set()
            super().join(timeout)
            raise ValueError("RESOURCE_EXHAUSTED: No space left on device")

    Writer.__module__ = "orbax.checkpoint._src.futures.future"
    writer = Writer(target=done.wait)
    writer.start()
    checkpoint._join_orbax_threads(timeout=5.0)
    assert done.is_set() and not writer.is_alive()
