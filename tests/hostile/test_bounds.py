"""Hostile cases for sizes a user names: each has an upper bound (docs/design.md, "Limits"),
refused before any work starts with a message naming the argument and the limit."""

from __future__ import annotations

import pytest

from tcat2m_jax import cli
from tcat2m_jax.config import MAX_MOTIONS_PER_CALL, MAX_SAMPLES_PER_PROMPT, check_num_samples
from tcat2m_jax.data.synthetic import MAX_CLIPS_PER_CATEGORY, write_synthetic_dataset


def _parser_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        cli.main([str(a) for a in argv])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_generate_num_samples_past_the_limit_is_refused_by_the_parser(bare_run, tmp_path,
                                                                       capsys):
    err = _parser_error(["generate", "walk", "--run", bare_run, "--num-samples", "100000",
                         "--out", tmp_path / "o"], capsys)
    assert f"--num-samples: expected an integer in [1, {MAX_SAMPLES_PER_PROMPT}], got 100000" \
        in err
    assert not (tmp_path / "o").exists()


def test_generate_motions_per_call_past_the_limit_is_refused_before_loading(bare_run, tmp_path,
                                                                           capsys):
    rc = cli.main(["generate", "walk", "run", "--run", str(bare_run), "--num-samples", "600",
                   "--out", str(tmp_path / "o")])  # bare_run: loading the models fails the test
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.strip() == (f"tcat2m: error: --num-samples: 2 prompt(s) x 600 samples = 1200 "
                           f"motions, expected at most {MAX_MOTIONS_PER_CALL} per call (split "
                           "the prompts over several calls)")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value, prompts, message", [
    (100000, 1, rf"num_samples: expected an integer in \[1, {MAX_SAMPLES_PER_PROMPT}\]"),
    (0, 1, r"num_samples: expected an integer in \[1, "),
    (True, 1, r"num_samples: expected an integer"),
    (2.0, 1, r"num_samples: expected an integer"),
    (500, 3, rf"num_samples: 3 prompt\(s\) x 500 samples = 1500 motions, expected at most "
             rf"{MAX_MOTIONS_PER_CALL} per call"),
])
def test_check_num_samples(value, prompts, message):
    with pytest.raises(ValueError, match=message):
        check_num_samples(value, prompts)


def test_check_num_samples_takes_the_limits():
    assert check_num_samples(MAX_SAMPLES_PER_PROMPT, 1) == MAX_SAMPLES_PER_PROMPT
    assert check_num_samples(1, MAX_MOTIONS_PER_CALL) == 1


def test_pipeline_generate_refuses_num_samples_past_the_limit(tmp_path):
    import tcat2m_jax
    from tcat2m_jax.store.shipped import shipped_run

    pipe = tcat2m_jax.load(shipped_run("small-synth", cache_dir=tmp_path / "models"))
    with pytest.raises(ValueError, match=rf"num_samples: expected an integer in "
                                         rf"\[1, {MAX_SAMPLES_PER_PROMPT}\] \(motions per "
                                         r"prompt\), got 100000"):
        pipe.generate("a person walks", [40], num_samples=100000)
    with pytest.raises(ValueError, match=r"num_samples: 2 prompt\(s\) x 501 samples = 1002 "
                                         r"motions"):
        pipe.generate(["a person walks", "a person runs"], [40, 40], num_samples=501)


def test_data_synth_clips_past_the_limit_are_refused_before_writing(tmp_path, capsys):
    out = tmp_path / "synth"
    rc = cli.main(["data", "synth", "--out", str(out), "--clips-per-category", "100000000"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.startswith(f"tcat2m: error: clips_per_category (--clips-per-category): expected "
                          f"at most {MAX_CLIPS_PER_CATEGORY} clips per action, got 100000000 "
                          "(1200000000 clips, about "), err
    assert not out.exists()


def test_write_synthetic_dataset_refuses_past_the_limit(tmp_path):
    with pytest.raises(ValueError, match=rf"clips_per_category \(--clips-per-category\): "
                                         rf"expected at most {MAX_CLIPS_PER_CATEGORY} clips"):
        write_synthetic_dataset(tmp_path / "s", clips_per_category=MAX_CLIPS_PER_CATEGORY + 1)
    assert not (tmp_path / "s").exists()
