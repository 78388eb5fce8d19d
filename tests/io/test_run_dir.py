"""The run directory's format (io/run_dir.py): a stage's export and load, the config file checks,
and files written before a config field existed."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import Config
from tcat2m_jax.io import run_dir
from tcat2m_jax.nn.model_state import split_model
from tcat2m_jax.nn.models import build_stage_model


def _without(d: dict, section: str, field: str) -> dict:
    d = json.loads(json.dumps(d))
    del d[section][field]
    return d


def test_a_config_file_from_before_a_field_existed_still_resumes(tmp_path):
    config = Config()
    new = run_dir.run_config_dict(config)
    (tmp_path / "config.json").write_text(json.dumps(_without(new, "transformer_train",
                                                              "adam_b1")))
    with pytest.raises(ValueError, match=r"transformer_train.adam_b1: saved '<missing>', "
                                         r"given 0.9"):
        run_dir.check_or_write_config(tmp_path, new)
    run_dir.check_or_write_config(tmp_path, new, defaults=run_dir.config_defaults())
    assert json.loads((tmp_path / "config.json").read_text())["transformer_train"]["adam_b1"] \
        == 0.9  # rewritten with the field
    other = run_dir.run_config_dict(config.replace(transformer_train={"adam_b1": 0.5}))
    (tmp_path / "config.json").write_text(json.dumps(_without(new, "transformer_train",
                                                              "adam_b1")))
    with pytest.raises(ValueError, match=r"adam_b1: saved 0.9, given 0.5"):  # not the default
        run_dir.check_or_write_config(tmp_path, other, defaults=run_dir.config_defaults())


def test_stage_configs_are_checked_against_the_run(tmp_path):
    config = Config()
    (tmp_path / "config.json").write_text(json.dumps(run_dir.run_config_dict(config)))
    final = tmp_path / "mask" / "final"
    final.mkdir(parents=True)
    saved = _without(config.to_dict(), "evaluator", "adam_b2")  # older stage file: fine
    (final / "config.json").write_text(json.dumps(_without(saved, "vq_train",
                                                           "grad_clip_norm")))
    run_dir.check_stage_configs(tmp_path, run_dir.read_run_config(tmp_path))
    edited = config.replace(data={"max_motion_length": 100}).to_dict()
    (final / "config.json").write_text(json.dumps(edited))
    with pytest.raises(ValueError, match=r"data.max_motion_length: run 196, mask 100"):
        run_dir.check_stage_configs(tmp_path, config)


def test_a_stage_round_trips_and_a_missing_one_is_named(tmp_path):
    config = Config()
    model = build_stage_model("length", config, 8, seed=3)
    _, params, model_state = split_model(model)
    out = run_dir.export_stage(tmp_path, "length", params=params, model_state=model_state,
                               step=7, config=config, text_dim=8)
    assert out == (tmp_path / "length" / "final").absolute()
    assert json.loads((out / "meta.json").read_text()) == {"stage": "length", "step": 7,
                                                           "text_dim": 8}
    loaded = run_dir.load_stage(tmp_path, "length")
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(nnx.state(loaded, nnx.Param)),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(FileNotFoundError, match=r"no trained mask stage \(run `tcat2m "
                                                r"train-mask`"):
        run_dir.load_stage(tmp_path, "mask")
    with pytest.raises(FileNotFoundError, match="no trained tokenizer"):
        run_dir.load_vq(tmp_path)
    with pytest.raises(FileNotFoundError, match="not a tcat2m run directory"):
        run_dir.load_run(tmp_path)
