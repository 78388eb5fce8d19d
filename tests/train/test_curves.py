"""`tcat2m plot RUN`: the learning curves of the shared tiny run as PNG files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from tcat2m_jax import cli
from tcat2m_jax.train.curves import curve_panels


def test_panels_are_the_validation_and_main_training_metrics():
    records = [{"step": 10, "train/loss": 2.0, "train/lr": 1e-3},
               {"step": 20, "train/loss": 1.0, "val/acc": 0.5, "val/loss": "nan"},
               {"step": 30, "train/loss": 0.5, "val/acc": 0.7, "val/loss": 1.5}]
    panels = curve_panels(records)
    assert [p[0] for p in panels] == ["val/acc", "val/loss", "train/loss"]  # no train/lr
    assert panels[1][1:] == ([30], [1.5])  # the NaN written as a string is skipped


@pytest.mark.slow
def test_plot_draws_every_trained_stage_of_the_shared_run(tiny_run, tmp_path, capsys):
    out = tmp_path / "plots"
    assert cli.main(["plot", str(tiny_run["workdir"]), "--out", str(out)]) == 0
    written = sorted(p.name for p in out.iterdir())
    assert {"vq.png", "mask.png", "res.png"} <= set(written)
    assert f"wrote {out / 'vq.png'}" in capsys.readouterr().out
    for name in written:
        image = np.asarray(Image.open(out / name).convert("RGB"))
        assert image.shape[0] > 200 and image.shape[1] > 1000
        # Curves are drawn (the line colour), not only empty axes.
        assert (np.abs(image - np.array([31, 97, 180])).sum(axis=-1) < 30).sum() > 50
    stage_log = [json.loads(x) for x in
                 (tiny_run["workdir"] / "vq" / "metrics.jsonl").read_text().splitlines()]
    assert any("val/mpjpe_mm" in r for r in stage_log)


def test_plot_names_a_folder_without_logs(tmp_path, capsys):
    assert cli.main(["plot", str(tmp_path)]) != 0
    assert "no training log" in capsys.readouterr().err


def test_an_evaluator_run_is_drawn_phase_by_phase(tmp_path):
    """`tcat2m train-evaluator`'s two phases log to W/evaluator/movement and /match."""
    from tcat2m_jax.train.curves import plot_run

    for phase, key in (("movement", "train/loss"), ("match", "val/top3")):
        log = tmp_path / "evaluator" / phase / "metrics.jsonl"
        log.parent.mkdir(parents=True)
        log.write_text("".join(json.dumps({"step": s, key: 1.0 / s}) + "\n" for s in (1, 2, 3)))
    written = plot_run(tmp_path, tmp_path / "plots")
    assert [p.name for p in written] == ["evaluator_movement.png", "evaluator_match.png"]
