"""The run directory's format (store/run_dir.py): a stage's export and load, the config file checks,
and files written before a config field existed."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from flax import nnx

from tcat2m_jax.config import Config
from tcat2m_jax.nn.build import build_stage_model
from tcat2m_jax.nn.model_state import split_model
from tcat2m_jax.store import run_dir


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
    (final / "config.json").write_text(json.dumps(config.replace(
        transformer={"dropout": 0.0}).to_dict()))  # a training-only field: its own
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


def test_a_masked_stage_with_its_own_schedule_ignores_transformer_train(tmp_path):
    # A run started with `transformer_train` set (quality.py --set transformer_train.seed=1):
    # `train-mask --config small` refuses `--set transformer_train...`, so the masked stage
    # must resume without it.
    config = Config().replace(mask_train={"num_steps": 20})
    started = config.replace(transformer_train={"seed": 1})
    run_dir.check_stage_config(tmp_path, "vq", config)
    run_dir.check_stage_config(tmp_path, "mask", started)
    run_dir.check_stage_config(tmp_path, "mask", config.replace(mask_train={"num_steps": 30}))
    assert json.loads((tmp_path / "mask" / "config.json").read_text())[
        "mask_train"]["num_steps"] == 30
    with pytest.raises(ValueError, match=r"mask_train.seed: saved 0, given 2"):
        run_dir.check_stage_config(tmp_path, "mask", config.replace(mask_train={"seed": 2}))
    # Without its own section the masked stage trains with transformer_train, and checks it.
    plain = tmp_path / "plain"
    run_dir.check_stage_config(plain, "mask", Config().replace(transformer_train={"seed": 1}))
    with pytest.raises(ValueError, match=r"transformer_train.seed: saved 1, given 0"):
        run_dir.check_stage_config(plain, "mask", Config())


def test_each_stage_checks_only_the_sections_it_depends_on(tmp_path):
    config = Config()
    run_dir.check_stage_config(tmp_path, "vq", config)
    assert (tmp_path / "vq" / "config.json").is_file() and (tmp_path / "config.json").is_file()
    # A transformer stage not trained yet takes its own training settings; the tokenizer's
    # training section is not its concern.
    mask_cfg = config.replace(transformer_train={"lr_milestones": (123,)},
                              vq_train={"learning_rate": 5e-3})
    run_dir.check_stage_config(tmp_path, "mask", mask_cfg)
    saved_run = json.loads((tmp_path / "config.json").read_text())
    assert saved_run["vq_train"]["learning_rate"] == config.vq_train.learning_rate  # the vq's own
    assert saved_run["transformer_train"]["lr_milestones"] == [123]
    res_cfg = config.replace(transformer_train={"lr_milestones": (77,)})
    run_dir.check_stage_config(tmp_path, "res", res_cfg)
    assert json.loads((tmp_path / "res" / "config.json").read_text())[
        "transformer_train"]["lr_milestones"] == [77]
    # A started stage resumes with its own settings only (more steps, more checkpoints kept and
    # another logging interval allowed).
    run_dir.check_stage_config(tmp_path, "mask", mask_cfg.replace(
        transformer_train={"num_steps": 10, "keep_checkpoints": 40, "log_every": 7}))
    assert json.loads((tmp_path / "mask" / "config.json").read_text())[
        "transformer_train"]["keep_checkpoints"] == 40
    with pytest.raises(ValueError, match=r"mask stage .* started with a different config "
                                         r"\(transformer_train.lr_milestones: saved \[123\], "
                                         r"given \[77\]\)"):
        run_dir.check_stage_config(tmp_path, "mask", res_cfg)
    # The masked transformer's own section is its concern alone.
    with pytest.raises(ValueError, match=r"mask_train: saved None"):
        run_dir.check_stage_config(tmp_path, "mask", mask_cfg.replace(
            mask_train={"learning_rate": 1e-4}))
    run_dir.check_stage_config(tmp_path, "res", res_cfg.replace(mask_train={"num_steps": 5}))
    # The sections that shape the models must agree with the other stages.
    with pytest.raises(ValueError, match=r"the vq stage .* other vq settings .*vq.num_codes: "
                                         r"vq 512, given 64"):
        run_dir.check_stage_config(tmp_path, "length", config.replace(vq={"num_codes": 64}))
    with pytest.raises(ValueError, match=r"transformer.latent_dim: (mask|res) 384, given 192"):
        run_dir.check_stage_config(tmp_path, "length",
                                   config.replace(transformer={"latent_dim": 192}))
    assert not (tmp_path / "length").exists()  # refused before anything was written
    # The regularisers act only in training: a stage may take its own dropout rates, and the
    # run still loads its stages against its config.
    run_dir.check_stage_config(tmp_path, "length", config.replace(
        transformer={"dropout": 0.0, "cond_drop_prob": 0.3, "res_cond_drop_prob": 0.0}))
    assert json.loads((tmp_path / "length" / "config.json").read_text())[
        "transformer"]["dropout"] == 0.0
