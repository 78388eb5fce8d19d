"""`tcat2m eval --evaluator-run W` on the shared tiny run (tests/_shared_run.py).

The evaluator is trained here for a few steps on the shared run's synthetic data (small sizes,
tests/train/test_evaluator_loop.py checks that such training works); the tests check that the
protocol produces every metric with an interval and names its evaluator, that the protocol
sizes are checked before any work, and the errors of a missing or incompatible evaluator."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from tcat2m_jax import cli
from tcat2m_jax.eval import run_eval
from tcat2m_jax.train.evaluator_loop import train_evaluator
from tests._shared_run import EVAL
from tests.train.test_evaluator_loop import SMALL

GEN = {"top1", "top2", "top3", "matching_score", "fid", "diversity", "multimodality",
       "foot_skating_ratio"}
GT = {"top1", "top2", "top3", "matching_score", "diversity", "foot_skating_ratio",
      "fid_halves"}


@pytest.fixture(scope="module")
def evaluator_dir(tiny_run, tmp_path_factory):
    root = tmp_path_factory.mktemp("self_eval")
    config = tiny_run["config"].replace(evaluator=dict(SMALL, movement_steps=10, num_steps=20))
    train_evaluator(config, data_dir=tiny_run["data"], workdir=root, progress=False)
    return root


@pytest.fixture(scope="module")
def report(tiny_run, evaluator_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("self_eval_out") / "metrics.json"
    rc = cli.main(["eval", "--run", str(tiny_run["workdir"]), "--data", str(tiny_run["data"]),
                   "--evaluator-run", str(evaluator_dir), "--shuffled-baseline",
                   "--out", str(out)])
    assert rc == 0
    return json.loads(out.read_text())


def test_every_metric_with_an_interval(report):
    assert set(report["generation"]) == GEN and set(report["ground_truth"]) == GT
    assert set(report["shuffled_prompts"]) == GEN
    for section in ("generation", "ground_truth", "shuffled_prompts"):
        for name, v in report[section].items():
            assert set(v) == {"mean", "conf95"}, name
            assert np.isfinite(v["mean"]) and np.isfinite(v["conf95"]) and v["conf95"] >= 0
    rec = report["reconstruction"]
    assert {"fid", "mpjpe_mm", "top1", "top3", "matching_score"} <= set(rec)
    # One clip per action in the shared run's test split: no pair to align, and it says so.
    assert "no category has two clips" in report["temporal"]["skipped"]
    assert len(report["repeats"]) == EVAL["repeats"] and report["num_samples"] == 12


def test_the_tokenizer_alone_measures_as_in_the_report(tiny_run, evaluator_dir, report):
    """`evaluate_tokenizer` (one call per checkpoint for a tokenizer's curve) on the run's final
    tokenizer gives the report's reconstruction numbers: the same split, seed and protocol."""
    import dataclasses

    import tcat2m_jax
    from tcat2m_jax.store.run_dir import load_evaluator_run

    pipe = tcat2m_jax.load(tiny_run["workdir"])
    config = dataclasses.replace(pipe.config.eval, **report["eval_config"])
    out = run_eval.evaluate_tokenizer(pipe.vq_model, pipe.codebook, pipe.config,
                                      tiny_run["data"], evaluator_run=load_evaluator_run(
                                          evaluator_dir), eval_config=config, split="test",
                                      seed=report["seed"])
    for name, value in report["reconstruction"].items():
        assert out["reconstruction"][name] == pytest.approx(value, rel=1e-5, abs=1e-6), name
    assert out["motion_checks"] == report["motion_checks"]["reconstruction"]


def test_report_names_its_evaluator(report, evaluator_dir):
    ev = report["evaluator"]
    assert ev["kind"] == "self-trained" and ev["path"] == str(evaluator_dir / "evaluator" /
                                                             "final")
    meta = json.loads((evaluator_dir / "evaluator" / "final" / "meta.json").read_text())
    assert ev["weights_sha256"] == meta["weights_sha256"] and "never to published" in ev["note"]


def test_report_names_the_sampling_it_measured(tiny_run, evaluator_dir, report, tmp_path):
    """`--set generation.FIELD=VALUE` and the generation flags change how the evaluated motions
    are sampled, and the report records the settings: the run's own by default."""
    import tcat2m_jax

    default = dataclasses.asdict(tcat2m_jax.load(tiny_run["workdir"]).config.generation)
    assert report["generation_settings"] == default
    out = tmp_path / "guided.json"
    rc = cli.main(["eval", "--run", str(tiny_run["workdir"]), "--data", str(tiny_run["data"]),
                   "--evaluator-run", str(evaluator_dir), "--set", "generation.cond_scale=0.5",
                   "--set", "eval.repeats=1", "--time-steps", "3", "--out", str(out)])
    assert rc == 0
    changed = json.loads(out.read_text())
    assert changed["generation_settings"] == {**default, "cond_scale": 0.5, "steps": 3}
    assert changed["eval_config"]["repeats"] == 1
    # Other samples from the same seed; the ground truth and reconstruction are the same.
    assert changed["repeats"][0]["fid"] != report["repeats"][0]["fid"]
    assert changed["repeats"][0]["gt_top1"] == report["repeats"][0]["gt_top1"]


def test_repeats_reshuffle_the_split(report):
    """Each repeat draws its batches afresh: with batches of 4 from 12 clips the ground
    truth's R-precision differs between the two repeats (fixed batches would change only with
    the captions)."""
    reps = report["repeats"]
    assert any(reps[0][k] != reps[1][k] for k in ("gt_top1", "gt_matching_score"))


@pytest.mark.parametrize("flags, message", [
    (["--batch-size", "32"], "12 clips, fewer than one batch of eval.batch_size=32; pass "
                             "--batch-size 12"),
    (["--mm-num-texts", "20"], "fewer than eval.mm_num_texts=20; pass --mm-num-texts 12"),
    (["--diversity-times", "12"], "pass --diversity-times 11"),
    (["--mm-repeats", "2"], "--mm-repeats: expected > mm_times=2"),
])
def test_protocol_sizes_are_checked_first(tiny_run, evaluator_dir, capsys, flags, message):
    rc = cli.main(["eval", "--run", str(tiny_run["workdir"]), "--data", str(tiny_run["data"]),
                   "--evaluator-run", str(evaluator_dir), *flags])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_missing_and_incompatible_evaluator(tiny_run, evaluator_dir, tmp_path, capsys):
    base = ["eval", "--run", str(tiny_run["workdir"]), "--data", str(tiny_run["data"])]
    assert cli.main([*base, "--evaluator-run", str(tmp_path)]) == 2
    assert "no trained evaluator" in capsys.readouterr().err
    assert cli.main(base) == 2
    assert "--evaluator: required with the official evaluator" in capsys.readouterr().err
    # An evaluator of another motion width (KIT-ML's 251) is refused with both widths named.
    other = tmp_path / "kit"
    shutil.copytree(evaluator_dir / "evaluator" / "final", other / "evaluator" / "final")
    meta_path = other / "evaluator" / "final" / "meta.json"
    meta = json.loads(meta_path.read_text())
    from tcat2m_jax.store.run_dir import load_evaluator_run

    run = load_evaluator_run(other)
    run.evaluator.dim_pose = 251
    with pytest.raises(ValueError, match="reads 251-dim motion features, the run's dataset "
                                         "has 263"):
        run_eval._self_trained(run, None, 263)
    assert meta["sizes"]["dim_pose"] == 263
