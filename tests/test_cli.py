"""Command-line argument validation that needs no trained run."""

from __future__ import annotations

import pytest

from tcat2m_jax import cli


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in ("data", "train-vq", "train-mask", "train-res", "train-length", "train-evaluator",
                 "generate", "edit", "demo", "render", "eval"):
        assert name in out


def test_multihost_flags_need_distributed(tmp_path, capsys):
    rc = cli.main(["train-vq", "--data", str(tmp_path), "--workdir", str(tmp_path / "w"),
                   "--coordinator", "host0:1234"])
    assert rc == 2
    assert "--coordinator/--num-processes/--process-id need --distributed" in \
        capsys.readouterr().err


def test_unknown_config_preset(tmp_path, capsys):
    rc = cli.main(["train-mask", "--config", "nope", "--data", str(tmp_path),
                   "--workdir", str(tmp_path / "w")])
    assert rc == 2
    assert "unknown preset 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["train-vq", "--data", "/nonexistent/data", "--workdir", "W"], "/nonexistent/data"),
    (["train-mask", "--data", "DATA", "--workdir", "/nonexistent/run"], "no trained tokenizer"),
])
def test_training_input_errors(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / "w") if a == "W" else str(tmp_path) if a == "DATA" else a
            for a in argv]
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_steps_must_be_positive(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["train-vq", "--data", "x", "--workdir", "y", "--steps", "0"])
    assert e.value.code == 2
    assert "--steps: expected >= 1" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# arguments checked before anything heavy is loaded (cli/checks.py), one line per failure


def _files(tmp_path):
    import numpy as np

    np.save(tmp_path / "complex.npy", np.zeros((60, 263), np.complex64))
    np.savez(tmp_path / "archive.npz", motion=np.zeros((60, 263), np.float32))
    (tmp_path / "archive_as.npy").write_bytes((tmp_path / "archive.npz").read_bytes())
    np.save(tmp_path / "motion.npy", np.zeros((60, 263), np.float32))
    np.save(tmp_path / "joints.npy", np.zeros((10, 22, 3), np.float32))
    (tmp_path / "afile").write_text("x")
    (tmp_path / "texts").mkdir()  # for data categories
    (tmp_path / "dir.gif").mkdir()
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "sample00_walk.npy").write_text("an earlier run's file")


@pytest.mark.parametrize("argv, message", [
    (["generate", "walk", "--run", "RUN", "--length", "0", "--out", "T/o"],
     "--length: 0.0 frames (rounded to 0) is outside [40, 196] frames"),
    (["generate", "walk", "--run", "RUN", "--length", "-40", "--out", "T/o"],
     "--length: -40.0 frames (rounded to -40) is outside [40, 196]"),
    (["generate", "walk", "--run", "RUN", "--length", "10000", "--out", "T/o"],
     "--length: 10000.0 frames (rounded to 10000) is outside [40, 196]"),
    (["generate", "walk", "run", "--run", "RUN", "--length", "40", "60", "80", "--out", "T/o"],
     "--length: expected 1 or 2 values, got 3"),
    (["generate", "walk", "run", "--run", "RUN", "--long", "--length", "40", "--out", "T/o"],
     "--long: expected one --length per prompt (2), got 1"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/afile"],
     "--out T/afile: exists and is not a directory"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/taken"],
     "--out: T/taken/sample00_walk.npy exists; pass --overwrite"),
    (["generate", "walk", "--run", "T/nope", "--out", "T/o"], "--run T/nope: directory not found"),
    (["generate", "walk", "--run", "T", "--out", "T/o"], "not a tcat2m run directory"),
    (["edit", "T/complex.npy", "jump", "--run", "RUN", "--start", "0", "--end", "8", "--out",
      "T/o"], "MOTION T/complex.npy: dtype complex64, expected an array of real floating-point"),
    (["edit", "T/archive_as.npy", "jump", "--run", "RUN", "--start", "0", "--end", "8", "--out",
      "T/o"], "MOTION T/archive_as.npy: an .npz archive (arrays ['motion'])"),
    (["edit", "T/joints.npy", "jump", "--run", "RUN", "--start", "0", "--end", "8", "--out",
      "T/o"], "MOTION T/joints.npy: expected [T, 263] motion features of this run"),
    (["edit", "T/motion.npy", "jump", "--run", "RUN", "--start", "0", "--end", "300", "--out",
      "T/o"], "--start/--end: expected 0 <= start < end <= 60"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/o", "--topk-ratio",
      "1.5"], "--topk-ratio: expected in [0, 1), got 1.5"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/o", "--temperature",
      "-1"], "--temperature: expected in [0, 100], got -1.0"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/o",
      "--choice-temperature", "-2"], "--choice-temperature: expected in [0, 100], got -2.0"),
    (["edit", "T/motion.npy", "jump", "--run", "RUN", "--start", "0", "--end", "8", "--out",
      "T/o", "--topk-ratio", "-0.5"], "--topk-ratio: expected in [0, 1), got -0.5"),
    (["render", "T/archive.npz", "--out", "T/x.gif"], "JOINTS T/archive.npz: expected a .npy"),
    (["render", "T/archive_as.npy", "--out", "T/x.gif"], "an .npz archive"),
    (["render", "T/joints.npy", "--out", "T/dir.gif"],
     "--out T/dir.gif: is a directory, expected a .gif / .mp4 / .png file name"),
    (["render", "T/joints.npy", "--out", "T/afile"],
     "--out T/afile: expected a .gif / .mp4 / .png file name"),
    (["data", "categories", "--data", "T", "--out", "T/taken"],
     "--out T/taken: is a directory, expected a .json file name"),
    (["data", "categories", "--data", "T", "--out", "T/afile.json"], None),
    (["eval", "--run", "RUN", "--data", "T", "--evaluator", "T/afile", "--evaluator-stats", "T",
      "--glove", "T"], "--evaluator T/afile: expected a .tar / .pth / .pt / .npz file"),
])
def test_bad_arguments_are_one_line_before_loading(bare_run, tmp_path, capsys, argv, message):
    _files(tmp_path)
    if message is None:  # an existing output file: refused without --overwrite
        (tmp_path / "afile.json").write_text("{}")
        message = "--out T/afile.json: exists; pass --overwrite to replace it"
    argv = [str(bare_run) if a == "RUN" else a.replace("T", str(tmp_path), 1)
            if a == "T" or a.startswith("T/") else a for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tcat2m: error: "), err
    assert message.replace("T/", f"{tmp_path}/") in err, err


@pytest.mark.parametrize("flag, value, message", [
    ("--length", "inf", "argument --length: expected a finite number of frames, got 'inf'"),
    ("--length", "nan", "argument --length: expected a finite number of frames, got 'nan'"),
    ("--seed", str(2**65), "argument --seed: expected an integer in [0, 4294967295], got"),
    ("--seed", "-1", "argument --seed: expected an integer in [0, 4294967295], got '-1'"),
    ("--cond-scale", "nan", "argument --cond-scale: expected a finite number, got 'nan'"),
    ("--time-steps", "0", "argument --time-steps: --time-steps: expected >= 1, got 0"),
])
def test_flag_values_refused_by_the_parser(bare_run, tmp_path, capsys, flag, value, message):
    with pytest.raises(SystemExit) as e:
        cli.main(["generate", "walk", "--run", str(bare_run), "--out", str(tmp_path / "o"),
                  flag, value])
    assert e.value.code == 2
    assert message in capsys.readouterr().err.splitlines()[-1]


@pytest.mark.parametrize("command, signal_name, code", [
    ("train-vq", "SIGTERM", 143), ("train-mask", "SIGINT", 130), ("train-res", "SIGTERM", 143),
    ("train-length", "SIGINT", 130), ("train-evaluator", "SIGTERM", 143),
])
def test_every_interrupted_stage_exits_128_plus_signal(tmp_path, capsys, monkeypatch, command,
                                                       signal_name, code):
    from tcat2m_jax.train import evaluator_loop, transformer_loop, vq_loop

    stage = command.removeprefix("train-")

    def interrupted(config, *, data_dir, workdir, **kwargs):
        return {"interrupted": True, "signal": signal_name, "final_step": 60, "num_steps": 300,
                "checkpoint_dir": str(workdir / stage / "checkpoints"), "final_dir": None}

    module = {"vq": vq_loop, "evaluator": evaluator_loop}.get(stage, transformer_loop)
    monkeypatch.setattr(module, f"train_{stage}", interrupted)
    work = tmp_path / "w"
    steps = "--evaluator-steps" if stage == "evaluator" else "--steps"
    argv = [command, "--data", str(tmp_path), "--workdir", str(work), steps, "300"]
    assert cli.main(argv) == code
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == (f"tcat2m: interrupted by {signal_name} at step 60 of 300: checkpoint saved in "
                   f"{work}/{stage}/checkpoints, {work}/{stage}/final not written; resume with: "
                   f"tcat2m {command} --data {tmp_path} --workdir {work} {steps} 300")


def test_locked_workdir_and_unwritable_outputs_are_one_line(tmp_path, capsys, monkeypatch):
    from tcat2m_jax.train import vq_loop
    from tcat2m_jax.train.workdir_lock import WorkdirLockedError

    def locked(config, *, data_dir, workdir):
        raise WorkdirLockedError(f"{workdir}/vq: another training is running here: pid 123")

    monkeypatch.setattr(vq_loop, "train_vq", locked)
    assert cli.main(["train-vq", "--data", str(tmp_path), "--workdir", str(tmp_path)]) == 1
    assert capsys.readouterr().err == (f"tcat2m: error: {tmp_path}/vq: another training is "
                                       "running here: pid 123\n")

    def full_disk(args):
        raise OSError(28, "No space left on device", str(tmp_path / "x.npy"))

    monkeypatch.setattr(cli.data, "cmd_data_synth", full_disk)
    assert cli.main(["data", "synth", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err  # the file, the free space of its folder, the system's words
    assert err.startswith(f"tcat2m: error: {tmp_path}/x.npy: the disk is full (") and \
        err.endswith(f" free on {tmp_path}; No space left on device)\n"), err


def test_unexpected_errors_keep_their_traceback(tmp_path, monkeypatch):
    def bug(args):
        raise KeyError("a bug")

    monkeypatch.setattr(cli.data, "cmd_data_synth", bug)
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["data", "synth", "--out", str(tmp_path)])


def _glove_dir(root):
    import pickle

    import numpy as np

    root.mkdir()
    with open(root / "our_vab_words.pkl", "wb") as f:
        pickle.dump(["unk", "walk"], f)
    with open(root / "our_vab_idx.pkl", "wb") as f:
        pickle.dump({"unk": 0, "walk": 1}, f)
    np.save(root / "our_vab_data.npy", np.zeros((2, 300), np.float32))
    return root


@pytest.mark.parametrize("case, message", [
    ("npz_keys", "--evaluator T/wrong.npz: T/wrong.npz: missing key"),
    ("glove_class", "our_vab_idx.pkl: not a plain pickled list / dict (refused to load "
                    "collections.OrderedDict)"),
])
def test_eval_inputs_refused_in_one_line(bare_run, shared_data, tmp_path, capsys, case,
                                         message):
    import collections
    import pickle

    import numpy as np

    glove = _glove_dir(tmp_path / "glove")
    if case == "glove_class":
        with open(glove / "our_vab_idx.pkl", "wb") as f:
            pickle.dump(collections.OrderedDict(unk=0, walk=1), f)
    np.savez(tmp_path / "wrong.npz", weight=np.zeros(3, np.float32))
    rc = cli.main(["eval", "--run", str(bare_run), "--data", str(tmp_path), "--evaluator",
                   str(tmp_path / "wrong.npz"), "--evaluator-stats",
                   str(shared_data / "humanml3d" / "evaluator"), "--glove", str(glove)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert message.replace("T/", f"{tmp_path}/") in err, err


@pytest.mark.parametrize("command", sorted(cli.EXAMPLES))
def test_every_command_help_ends_with_an_example_and_documents_its_options(capsys, command):
    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.rstrip().splitlines()[-1].strip() == cli.EXAMPLES[command]
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, __import__("argparse")
                                                         ._SubParsersAction))
    for action in sub.choices[command]._actions:
        assert action.help, f"{command}: {action.option_strings or action.dest} has no help"


# ---------------------------------------------------------------------------------------------
# --set section.field=value


@pytest.mark.parametrize("command", ["train-vq", "train-mask", "train-res", "train-length",
                                     "train-evaluator"])
def test_set_overrides_reach_every_training_stage(tmp_path, capsys, monkeypatch, command):
    from tcat2m_jax.train import evaluator_loop, transformer_loop, vq_loop

    stage = command.removeprefix("train-")
    seen = {}

    def train(config, *, data_dir, workdir, **kwargs):
        seen["config"] = config
        return {"final_step": 1}

    module = {"vq": vq_loop, "evaluator": evaluator_loop}.get(stage, transformer_loop)
    monkeypatch.setattr(module, f"train_{stage}", train)
    argv = [command, "--data", str(tmp_path), "--workdir", str(tmp_path / "w"),
            "--set", "vq.width=48", "--set", "tcc.layout=all_pairs", "--set",
            "transformer_train.lr_milestones=5,9"]
    if command != "train-evaluator":
        argv += ["--steps", "7", "--set", "vq_train.num_steps=3"]  # --set after --steps
    assert cli.main(argv) == 0
    c = seen["config"]
    assert (c.vq.width, c.tcc.layout, c.transformer_train.lr_milestones) == (
        48, "all_pairs", (5, 9))
    if command != "train-evaluator":
        assert (c.vq_train.num_steps, c.transformer_train.num_steps) == (3, 7)


@pytest.mark.parametrize("argv, message", [
    (["train-vq", "--data", "T", "--workdir", "T/w", "--set", "vq.width=wide"],
     "--set vq.width=wide: vq.width expects an integer, got 'wide'"),
    (["train-mask", "--data", "T", "--workdir", "T/w", "--set", "transformer.num_heads=5"],
     "--set transformer.num_heads=5: config transformer.latent_dim: expected a multiple of "
     "num_heads=5"),
    (["train-mask", "--config", "small", "--data", "T", "--workdir", "T/w", "--set",
      "transformer_train.num_steps=30000"], "--set transformer_train.num_steps=30000: "
     "train-mask trains with mask_train (set by --config small), not transformer_train; use "
     "--set mask_train.FIELD=VALUE"),
    (["demo", "--out", "T/d", "--set", "tcc.similarity=dot"],
     "--set tcc.similarity=dot: tcc.similarity expects one of 'l2', 'cosine', got 'dot'"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/o", "--set",
      "generation.steps=0"], "--set generation.steps=0: config generation.steps: expected in "
                             "[1, 1000]"),
    (["generate", "walk", "--run", "RUN", "--length", "40", "--out", "T/o", "--set",
      "vq.width=8"], "--set vq.width=8: section not settable here 'vq'; expected one of "
                     "generation"),
    (["edit", "T/motion.npy", "jump", "--run", "RUN", "--start", "0", "--end", "8", "--out",
      "T/o", "--set", "generation.temperature=-1"], "config generation.temperature: expected "
                                                     "in [0, 100], got -1.0"),
    (["eval", "--run", "RUN", "--data", "T", "--evaluator-run", "T", "--set",
      "eval.repeats=zero"], "--set eval.repeats=zero: eval.repeats expects an integer"),
    (["eval", "--run", "RUN", "--data", "T", "--evaluator-run", "T", "--set",
      "generation.steps=0"], "--set generation.steps=0: config generation.steps: expected in "
                             "[1, 1000]"),
    (["eval", "--run", "RUN", "--data", "T", "--evaluator-run", "T", "--set",
      "vq.width=8"], "section not settable here 'vq'; expected one of eval, generation"),
])
def test_bad_set_values_are_one_line_errors(bare_run, tmp_path, capsys, monkeypatch, argv,
                                            message):
    from tcat2m_jax.cli import demo

    monkeypatch.setattr(demo, "run_demo", lambda *a, **k: pytest.fail("demo ran"))
    _files(tmp_path)
    argv = [str(bare_run) if a == "RUN" else a.replace("T", str(tmp_path), 1)
            if a == "T" or a.startswith("T/") else a for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tcat2m: error: "), err
    assert message in err, err


def test_set_format_is_checked_by_the_parser(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["train-vq", "--data", "x", "--workdir", "y", "--set", "width=3"])
    assert e.value.code == 2
    assert ("argument --set: --set width=3: expected section.field=value"
            in capsys.readouterr().err.splitlines()[-1])


def test_generation_sets_become_the_pipeline_settings(bare_run, tmp_path, monkeypatch):
    """`--set generation.*` changes the call's settings; the dedicated flags win."""
    from tcat2m_jax import pipeline

    seen = {}

    class FakePipe:
        def generate(self, prompts, lengths, *, seed, num_samples, **settings):
            seen.update(settings)
            raise SystemExit(0)

    monkeypatch.setattr(pipeline, "load", lambda run: FakePipe())
    with pytest.raises(SystemExit):
        cli.main(["generate", "walk", "--run", str(bare_run), "--length", "40", "--out",
                  str(tmp_path / "o"), "--set", "generation.steps=3", "--set",
                  "generation.gumbel_sample=false", "--set", "generation.cond_scale=2",
                  "--cond-scale", "3"])
    assert seen == {"steps": 3, "gumbel_sample": False, "cond_scale": 3.0}
