"""Hostile inputs: files that could hang, flood memory or smuggle huge numbers, prompts that
are not text, config files that do not run, a coordinator that never answers.

Every case runs the real command (`cli.main`) or the Python API on a file made here and checks
one line naming the thing, no traceback, and nothing allocated or generated first (the
commands stop before a model is loaded: `--run` holds only the tiny config's `config.json`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tcat2m_jax import cli, fs
from tcat2m_jax.config import MAX_PROMPT_CHARS, check_prompt, load_config

ROOT = Path(__file__).resolve().parents[2]


def _run(argv, capsys) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def _argparse_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main([str(a) for a in argv])
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.fixture
def run_dir(tmp_path):
    """A `--run` with only the tiny config's config.json: enough for every check before load."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(load_config("tiny").to_dict()))
    return run


def _lying_npy(path: Path, shape) -> Path:
    """A 200-byte `.npy` whose header claims `shape` float32 elements."""
    header = {"descr": "<f4", "fortran_order": False, "shape": tuple(shape)}
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(b"\0" * 64)
    return path


# -- files that promise more than they hold ---------------------------------------------------


@pytest.mark.parametrize("command", [
    ["render", "{f}", "--out", "{d}/a.gif"],
    ["export", "{f}", "--to", "npy", "--out", "{d}/exp"],
    ["edit", "{f}", "a person jumps", "--start", "0", "--end", "4", "--run", "{run}",
     "--out", "{d}/edit"],
])
def test_a_npy_header_claiming_1e12_elements_is_refused_before_allocating(
        tmp_path, run_dir, capsys, command):
    f = _lying_npy(tmp_path / "big.npy", (1_000_000, 1_000_000))
    argv = [a.format(f=f, d=tmp_path, run=run_dir) for a in command]
    rc, err = _run(argv, capsys)
    assert rc == 2
    assert f"{f}: not a readable .npy array (its header claims shape (1000000, 1000000), " \
           "4000000000000 bytes of float32, but the file holds 64" in err


def test_a_dataset_motion_with_a_lying_header_is_skipped_with_its_reason(tmp_path):
    from tcat2m_jax.formats.npy import read_float_array

    f = _lying_npy(tmp_path / "m.npy", (10**9, 263))
    with pytest.raises(ValueError, match=r"motion .*m.npy: not a readable .npy array \(its "
                                         r"header claims shape \(1000000000, 263\)"):
        read_float_array(f, what="motion")


def test_a_truncated_but_honest_header_still_reads_as_damaged(tmp_path):
    from tcat2m_jax.formats.npy import read_float_array

    path = tmp_path / "t.npy"
    np.save(path, np.zeros((100, 3), np.float32))
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(ValueError, match="header claims shape \\(100, 3\\), 1200 bytes"):
        read_float_array(path)


# -- sizes ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("flag", "value", "message"), [
    ("--size", "100000", "--size: expected an integer in [16, 4096], got 100000"),
    ("--size", "8", "--size: expected an integer in [16, 4096], got 8"),
    ("--fps", "inf", "expected a finite number of frames per second"),
    ("--fps", "0", "expected frames per second in (0, 1000], got 0.0"),
    ("--fps", "1e9", "expected frames per second in (0, 1000]"),
    ("--fps", "nan", "expected a finite number of frames per second"),
])
def test_render_sizes_and_rates_are_bounded(tmp_path, capsys, flag, value, message):
    joints = tmp_path / "j.npy"
    np.save(joints, np.zeros((4, 22, 3), np.float32))
    err = _argparse_error(["render", joints, "--out", tmp_path / "a.gif", flag, value], capsys)
    assert message in err


def test_export_fps_zero_is_refused_not_replaced_by_20(tmp_path, capsys):
    joints = tmp_path / "j.npy"
    np.save(joints, np.zeros((4, 22, 3), np.float32))
    err = _argparse_error(["export", joints, "--to", "bvh", "--out", tmp_path / "e", "--fps",
                           "0"], capsys)
    assert "--fps: expected frames per second in (0, 1000], got 0.0" in err


def test_render_frames_refuses_frames_that_would_not_fit_in_memory():
    from tcat2m_jax.export.render import render_frames

    with pytest.raises(ValueError, match=r"size: 2000 frames of 4096 x 4096 pixels need 93.8 GiB"):
        render_frames(np.zeros((2000, 22, 3)), size=(4096, 4096))


@pytest.mark.parametrize("writer", ["bvh", "json", "gif", "smpl"])
def test_writers_refuse_an_infinite_or_zero_fps(tmp_path, writer):
    from tcat2m_jax.export.bvh import write_bvh
    from tcat2m_jax.export.joints import write_json
    from tcat2m_jax.export.render import render_animation
    from tcat2m_jax.export.smpl_npz import write_smpl_npz

    joints = np.cumsum(np.full((4, 22, 3), 0.01), axis=0)
    for fps in (float("inf"), 0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"fps: expected frames per second in \(0, 1000\]"):
            if writer == "bvh":
                write_bvh(joints, tmp_path / "a.bvh", fps=fps)
            elif writer == "json":
                write_json(joints, tmp_path / "a.json", fps=fps)
            elif writer == "gif":
                render_animation(joints, tmp_path / "a.gif", fps=fps, size=(16, 16))
            else:
                write_smpl_npz(tmp_path / "a.npz", np.zeros((4, 24, 3)), np.zeros((4, 3)),
                               betas=np.zeros(10), fps=fps)
    assert list(tmp_path.iterdir()) == []


# -- huge finite numbers ----------------------------------------------------------------------


@pytest.mark.parametrize("value", [1e30, -1e38, 3e6])
def test_joints_of_huge_finite_values_are_refused(tmp_path, capsys, value):
    motion = tmp_path / "m.npy"
    np.save(motion, np.full((6, 22, 3), value, np.float32))
    rc, err = _run(["export", motion, "--to", "bvh", "--out", tmp_path / "e"], capsys)
    assert rc == 2 and f"MOTION {motion}: holds a value of magnitude" in err
    assert "expected at most 1e+06" in err
    assert not (tmp_path / "e").exists()
    from tcat2m_jax.export.bvh import write_bvh

    with pytest.raises(ValueError, match="joints: holds a value of magnitude"):
        write_bvh(np.full((6, 22, 3), value), tmp_path / "a.bvh")


def _dataset(root: Path, *, mean=0.0, std=1.0, motion=None) -> Path:
    config = load_config("tiny").data
    f = config.feature_dim
    for sub in ("new_joint_vecs", "texts"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    np.save(root / "Mean.npy", np.full(f, mean, np.float32))
    np.save(root / "Std.npy", np.full(f, std, np.float32))
    (root / "train.txt").write_text("000000\n")
    np.save(root / "new_joint_vecs" / "000000.npy",
            np.full((60, f), 0.1, np.float32) if motion is None else motion)
    (root / "texts" / "000000.txt").write_text("a person walks.#a/DET person/NOUN walk/VERB"
                                               "#0.0#0.0\n")
    return root


@pytest.mark.parametrize(("stat", "value", "message"), [
    ("std", 1e-30, "Std.npy: entries [0, 1, 2, 3, 4, 5, 6, 7] are <= 1e-08"),
    ("std", 1e30, "Std.npy: holds a value of magnitude 1e+30"),
    ("mean", 1e38, "Mean.npy: holds a value of magnitude 1e+38"),
    ("mean", float("inf"), "Mean.npy: contains NaN or infinite values"),
])
def test_normalisation_files_of_extreme_values_are_refused(tmp_path, stat, value, message):
    from tcat2m_jax.data.dataset import MotionDataset

    data = _dataset(tmp_path / "d", **{stat: value})
    with pytest.raises(ValueError, match="dataset normalisation file") as e:
        MotionDataset.load(data, load_config("tiny").data, "train")
    assert message in str(e.value)


def test_a_motion_of_1e38_is_skipped_with_its_reason_not_normalised_to_inf(tmp_path):
    from tcat2m_jax.data.dataset import MotionDataset

    f = load_config("tiny").data.feature_dim
    motion = np.full((60, f), 0.1, np.float32)
    motion[5] = 1e38
    data = _dataset(tmp_path / "d", motion=motion)
    try:
        skipped = MotionDataset.load(data, load_config("tiny").data, "train").skipped
    except ValueError as e:  # the split then holds no usable clip: the message lists why
        skipped = str(e)
    assert "values beyond +-1e+06 in 1 of 60 frames" in str(skipped)


# -- config files -----------------------------------------------------------------------------


@pytest.mark.parametrize(("source", "message"), [
    ("def get_config(:\n    pass\n", "bad.py:1: syntax error"),
    ("x = 1\nraise RuntimeError('my own error')\n",
     "bad.py:2: running the file raised RuntimeError: my own error"),
    ("import no_such_module_here\n", "bad.py:1: running the file raised ModuleNotFoundError"),
    ("def get_config():\n    return {'vq': {}}\n",
     "bad.py: get_config() returned dict, expected tcat2m_jax.config.Config"),
    ("def get_config():\n    x = 1\n    return 1 / 0\n",
     "bad.py:3: get_config() raised ZeroDivisionError: division by zero"),
    ("get_config = 3\n", "get_config() raised TypeError"),
    ("y = 2\n", "defines no get_config()"),
])
def test_a_config_file_that_fails_is_one_line_naming_file_and_line(tmp_path, capsys, source,
                                                                   message):
    bad = tmp_path / "bad.py"
    bad.write_text(source)
    rc, err = _run(["train-vq", "--config", bad, "--data", tmp_path, "--workdir",
                    tmp_path / "w"], capsys)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(("content", "message"), [
    ("[" * 100_000 + "]" * 100_000, "not a valid config (JSON nested too deeply)"),
    ("[1, 2]", "not a valid config (expected a JSON object of config sections, got list)"),
    ('"vq"', "not a valid config (expected a JSON object of config sections, got str)"),
    ("null", "not a valid config (expected a JSON object of config sections, got NoneType)"),
    ('{"vq": {"width": 1' + "0" * 5000 + "}}", "not a valid config"),
])
def test_a_run_config_json_that_is_not_a_config_is_refused(tmp_path, capsys, content, message):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(content)
    rc, err = _run(["generate", "a person walks", "--run", run, "--out", tmp_path / "o"],
                   capsys)
    assert rc == 2 and f"--run config {run / 'config.json'}: {message}" in err, err


# -- prompts ----------------------------------------------------------------------------------

BAD_PROMPTS = [
    ("", "expected a non-empty prompt"),
    ("   \t ", "expected a non-empty prompt"),
    ("\u200b\u200b", "only spaces or invisible characters"),  # zero-width spaces
    ("\ufeff\u2060\u00ad", "only spaces or invisible characters"),  # BOM, word joiner, SHY
    ("\u3164\u2800", "only spaces or invisible characters"),  # Hangul filler, braille blank
    ("\u0301\u0301", "only spaces or invisible characters"),  # combining marks alone
    ("a person\x00 walks", "contains control character '\\x00'"),
    ("walk \x1b[31mred", "contains control character '\\x1b'"),
    ("x" * (MAX_PROMPT_CHARS + 1), f"{MAX_PROMPT_CHARS + 1} characters, expected at most"),
    ("walk " * 2000, "10000 characters, expected at most 1000"),
]


@pytest.mark.parametrize(("prompt", "message"), BAD_PROMPTS)
def test_bad_prompts_are_refused_by_the_api(prompt, message):
    with pytest.raises(ValueError, match="texts\\[0\\]: ") as e:
        check_prompt(prompt, name="texts[0]")
    assert message in str(e.value)


@pytest.mark.parametrize("prompt", ["a person walks", "ein Mensch läuft", "人が歩く",
                                    "a\tperson walks", "x" * MAX_PROMPT_CHARS, "🙂 waves"])
def test_good_prompts_pass_unchanged(prompt):
    assert check_prompt(prompt) is prompt


@pytest.mark.parametrize(("prompt", "message"), BAD_PROMPTS[2:])
def test_bad_prompts_are_refused_by_the_cli_before_loading(tmp_path, run_dir, capsys, prompt,
                                                           message):
    rc, err = _run(["generate", prompt, "--run", run_dir, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "prompt 0: " in err and message in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("prompt", "message"), [
    ("a person\x00 walks", "prompt: contains control character '\\x00'"),
    ("\u200b\u200b", "prompt: expected a non-empty sentence (it holds only invisible"),
])
def test_bad_prompts_are_refused_by_serve(prompt, message):
    from tcat2m_jax.serve.validation import Limits, RequestError, check_generate

    with pytest.raises(RequestError) as e:
        check_generate({"prompt": prompt}, load_config("tiny").data, Limits())
    assert e.value.status == 400 and e.value.message.startswith(message)


def test_a_prompts_file_that_is_not_utf8_is_named_with_the_byte(tmp_path, run_dir, capsys):
    prompts = tmp_path / "prompts.txt"
    prompts.write_bytes(b"a person walks\n\xff\xfe jumps\n")
    rc, err = _run(["generate", "--prompts", prompts, "--run", run_dir, "--out",
                    tmp_path / "o"], capsys)
    assert rc == 2 and f"--prompts {prompts}: not UTF-8 text (byte 15: b'\\xff')" in err


def test_a_prompt_line_with_a_nul_is_named_by_file_and_line(tmp_path, run_dir, capsys):
    prompts = tmp_path / "prompts.txt"
    prompts.write_text("# comment\na person walks\nsomeone\x00 jumps\n")
    rc, err = _run(["generate", "--prompts", prompts, "--run", run_dir, "--out",
                    tmp_path / "o"], capsys)
    assert rc == 2 and f"--prompts {prompts}:3: contains control character" in err


@pytest.mark.parametrize("kind", ["fifo", "urandom", "dir", "huge"])
def test_a_prompts_file_that_is_not_a_small_regular_file_does_not_hang(tmp_path, run_dir, capsys,
                                                                        kind):
    path = tmp_path / "prompts.txt"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "urandom":
        path.symlink_to("/dev/urandom")
    elif kind == "dir":
        path.mkdir()
    else:
        with open(path, "wb") as f:
            f.truncate(2 * 1024 * 1024)  # sparse: 2 MiB of NUL
    t0 = time.perf_counter()
    rc, err = _run(["generate", "--prompts", path, "--run", run_dir, "--out", tmp_path / "o"],
                   capsys)
    assert time.perf_counter() - t0 < 10
    expected = {"fifo": "not a regular file", "urandom": "not a regular file",
                "dir": "is a directory", "huge": "2097152 bytes, expected at most 1048576"}
    assert rc == 2 and f"--prompts {path}: {expected[kind]}" in err


# -- caption files ----------------------------------------------------------------------------


def test_caption_files_that_could_hang_are_one_error_each(tmp_path):
    from tcat2m_jax.data.captions import read_caption_file

    os.mkfifo(tmp_path / "fifo.txt")
    (tmp_path / "dev.txt").symlink_to("/dev/zero")
    with open(tmp_path / "big.txt", "wb") as f:
        f.truncate(2 * 1024 * 1024)
    for name, reason in (("fifo.txt", "not a regular file"), ("dev.txt", "not a regular file"),
                         ("big.txt", "2097152 bytes, expected at most 1048576")):
        t0 = time.perf_counter()
        captions, errors = read_caption_file(tmp_path / name)
        assert time.perf_counter() - t0 < 5
        assert captions == [] and len(errors) == 1 and reason in errors[0].reason, name
    with pytest.raises(FileNotFoundError):
        read_caption_file(tmp_path / "missing.txt")


def test_caption_lines_that_are_not_utf8_or_hold_nul_are_counted_not_used(tmp_path):
    from tcat2m_jax.data.captions import read_caption_file

    path = tmp_path / "c.txt"
    path.write_bytes(b"a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0\r\n"
                     b"a man \xff runs.#a/DET man/NOUN run/VERB#0.0#0.0\n"
                     b"a man\x00 jumps.#a/DET man/NOUN jump/VERB#0.0#0.0\n")
    captions, errors = read_caption_file(path)
    assert [c.text for c in captions] == ["a person walks."]
    assert [(e.line, e.reason) for e in errors] == [(2, "not UTF-8 text (byte 6)"),
                                                    (3, "contains a NUL byte")]


def test_data_categories_over_a_fifo_caption_does_not_hang(tmp_path, capsys):
    texts = tmp_path / "data" / "texts"
    texts.mkdir(parents=True)
    (texts / "000000.txt").write_text("a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0\n")
    os.mkfifo(texts / "000001.txt")
    rc, err = _run(["data", "categories", "--data", tmp_path / "data", "--out",
                    tmp_path / "c.json", "--num-categories", "2"], capsys)
    assert rc == 0, err
    assert json.loads((tmp_path / "c.json").read_text())


def test_read_small_text_refuses_devices(tmp_path):
    for dev in ("/dev/urandom", "/dev/zero", "/dev/null"):
        with pytest.raises(ValueError, match="not a regular file"):
            fs.read_small_text(dev, what="file")


# -- generation settings ----------------------------------------------------------------------


@pytest.mark.parametrize(("flag", "value", "message"), [
    ("--cond-scale", "1e308", "--cond-scale: expected in [-100, 100], got 1e+308"),
    ("--res-cond-scale", "-1e5", "--res-cond-scale: expected in [-100, 100]"),
    ("--temperature", "1e300", "--temperature: expected in [0, 100]"),
    ("--time-steps", "1000000", "--time-steps: expected in [1, 1000], got 1000000"),
])
def test_generation_settings_past_their_bounds_are_refused(tmp_path, run_dir, capsys, flag,
                                                           value, message):
    rc, err = _run(["generate", "a person walks", "--run", run_dir, "--out", tmp_path / "o",
                    f"{flag}={value}"], capsys)
    assert rc == 2 and message in err, err
    assert not (tmp_path / "o").exists()


# -- multi-host -------------------------------------------------------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli_process(*argv, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "tcat2m_jax.cli", *map(str, argv)],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)


def test_an_unreachable_coordinator_is_named_after_the_timeout(tmp_path):
    port = _free_port()  # nothing listens there
    t0 = time.perf_counter()
    done = _cli_process("train-vq", "--data", tmp_path, "--workdir", tmp_path / "w",
                        "--distributed", "--coordinator", f"127.0.0.1:{port}",
                        "--num-processes", "2", "--process-id", "1",
                        "--coordinator-timeout", "2")
    assert time.perf_counter() - t0 < 60
    assert done.returncode == 2, done.stderr
    assert f"tcat2m: error: --coordinator 127.0.0.1:{port}: not reachable within 2 s" \
           in done.stderr
    assert "joining the coordinator" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize(("extra", "message"), [
    ([], "--distributed: coordinator_address should be defined"),
    (["--coordinator", "nohost"], "--coordinator 'nohost': expected HOST:PORT"),
    (["--coordinator", "127.0.0.1:1"], "--coordinator: needs --num-processes and --process-id"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"],
     "--process-id: expected an integer in [0, 2)"),
])
def test_distributed_arguments_are_checked_with_one_line(tmp_path, extra, message):
    done = _cli_process("train-vq", "--data", tmp_path, "--workdir", tmp_path / "w",
                        "--distributed", *extra)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


# -- protocol sizes that fail late ------------------------------------------------------------


def test_eval_batch_size_below_3_is_refused_before_anything_loads(tmp_path, run_dir, capsys):
    t0 = time.perf_counter()
    rc, err = _run(["eval", "--run", run_dir, "--data", tmp_path, "--evaluator-run", tmp_path,
                    "--batch-size", "1"], capsys)
    assert rc == 2 and "--batch-size: expected >= 3 (R-precision top-3 ranks among the " \
                       "batch), got 1" in err
    assert time.perf_counter() - t0 < 5


def test_an_empty_split_is_named_without_advising_batch_size_0():
    from tcat2m_jax.config import EvalConfig
    from tcat2m_jax.eval.run_eval import check_protocol

    for clips in (0, 2):
        with pytest.raises(ValueError, match=f"split 'test': {clips} usable clips, the protocol "
                                             "needs at least 3") as e:
            check_protocol(clips, EvalConfig(), "test")
        assert "--batch-size 0" not in str(e.value)


def test_demo_with_too_few_clips_per_category_is_refused_at_once(tmp_path, capsys):
    t0 = time.perf_counter()
    rc, err = _run(["demo", "--out", tmp_path / "demo", "--clips-per-category", "1"], capsys)
    assert rc == 2 and "clips_per_category (--clips-per-category): expected >= 3" in err
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "demo").exists()


@pytest.mark.parametrize(("meta", "message"), [
    ('{"stage": "mask", "text_dim": 3.5}', "text_dim: expected an integer in [1, 65536], got 3.5"),
    ('{"stage": "mask", "text_dim": 1000000000}', "got 1000000000"),
    ('{"stage": "mask", "text_dim": true}', "got True"),
    ('{"stage": "mask"}', "KeyError('text_dim')"),
    ("[" * 100_000, "JSON nested too deeply"),
    ("[1, 2]", "TypeError"),
])
def test_an_edited_stage_meta_json_names_the_file_and_the_stage(tmp_path, meta, message):
    from tcat2m_jax.store.run_dir import load_stage

    final = tmp_path / "w" / "mask" / "final"
    (final / "state").mkdir(parents=True)
    (final / "config.json").write_text(json.dumps(load_config("tiny").to_dict()))
    (final / "meta.json").write_text(meta)
    with pytest.raises(ValueError) as e:
        load_stage(tmp_path / "w", "mask")
    assert str(e.value).startswith(f"mask stage: {final / 'meta.json'} is damaged")
    assert message in str(e.value)


# -- out of memory ----------------------------------------------------------------------------


@pytest.mark.parametrize("command, preset, section", [
    ("train-vq", "tiny", "vq_train"), ("train-mask", "tiny", "transformer_train"),
    ("train-mask", "small", "mask_train")])  # small: the masked transformer's own section
def test_training_out_of_memory_is_one_line_saying_what_to_lower(tmp_path, capsys, monkeypatch,
                                                                  command, preset, section):
    import jax

    from tcat2m_jax.train import transformer_loop, vq_loop

    def host_oom(config, **kwargs):
        np.empty((10**7, 10**8))  # refused by the allocator at once: a real MemoryError

    def device_oom(config, **kwargs):
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to "
                                         "allocate 1.20TiB.")

    module, name = (vq_loop, "train_vq") if command == "train-vq" else \
        (transformer_loop, "train_mask")
    for fn in (host_oom, device_oom):
        monkeypatch.setattr(module, name, fn)
        rc, err = _run([command, "--config", preset, "--data", tmp_path, "--workdir",
                        tmp_path / "w"], capsys)
        assert rc == 1 and len(err.strip().splitlines()) == 1
        assert f"{command}: the device ran out of memory at {section}.batch_size=" in err
        assert f"lower it with --set {section}.batch_size=N" in err


def test_other_errors_of_training_keep_their_traceback(tmp_path, monkeypatch):
    from tcat2m_jax.train import vq_loop

    def bug(config, **kwargs):
        raise KeyError("a bug")

    monkeypatch.setattr(vq_loop, "train_vq", bug)
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["train-vq", "--data", str(tmp_path), "--workdir", str(tmp_path / "w")])
