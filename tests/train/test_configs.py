"""Every preset config loads, validates, and round-trips through its JSON form."""

from __future__ import annotations

import json

import pytest

from tcat2m_jax.config import Config, load_config


@pytest.mark.parametrize("name", ["tiny", "small", "humanml3d", "kit"])
def test_preset_loads_and_round_trips(name):
    config = load_config(name)
    assert config.name == name
    again = Config.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config
    vt = config.vq_train
    assert vt.batch_size >= 2 and vt.log_every <= vt.num_steps
    assert vt.adam_b1 == 0.9 and vt.adam_b2 == 0.99 and vt.grad_clip_value == 0.1


def test_paper_settings():
    # docs/design.md section 3 (paper): batch 256, loss weights 1 / 0.5 / 0.02 / 0.1, RVQ 6 x 512.
    for name, joints in (("humanml3d", 22), ("kit", 21)):
        c = load_config(name)
        assert c.data.joints_num == joints
        assert c.vq_train.batch_size == 256
        assert (c.vq_train.recon_weight, c.vq_train.ric_weight, c.vq_train.commit_weight,
                c.vq_train.tcc_weight) == (1.0, 0.5, 0.02, 0.1)
        assert (c.vq.num_quantizers, c.vq.num_codes, c.vq.code_dim) == (6, 512, 512)
        assert c.vq.quantize_dropout_prob == 0.2 and c.vq.use_kcb


def test_unknown_preset_message():
    with pytest.raises(ValueError, match="unknown preset 'nope'"):
        load_config("nope")


def test_every_schedule_of_a_preset_acts_within_its_steps():
    for name in ("tiny", "small", "humanml3d", "kit"):
        c = load_config(name)
        for section in (c.vq_train, c.transformer_train, c.stage_train("mask")):
            assert all(m < section.num_steps for m in section.lr_milestones), name
            assert section.warmup_steps < section.num_steps, name


def test_with_steps_scales_warmup_and_milestones():
    c = load_config("small").with_steps(800)
    assert (c.vq_train.num_steps, c.vq_train.warmup_steps, c.vq_train.lr_milestones) == \
        (800, 20, (600,))
    assert (c.transformer_train.num_steps, c.transformer_train.lr_milestones) == (800, (640,))
    # The masked transformer's own schedule (22000 steps, x0.1 at 12000) scales with the rest.
    assert (c.mask_train.num_steps, c.mask_train.warmup_steps, c.mask_train.lr_milestones) == \
        (800, 7, (436,))
    assert load_config("tiny").with_steps(2).vq_train.lr_milestones == (2,)  # never past the end
    with pytest.raises(ValueError, match="steps: expected an integer >= 1"):
        c.with_steps(0)


def test_the_masked_transformer_takes_its_own_schedule_when_one_is_set():
    """`mask_train` (None: `transformer_train`) is the masked stage's training section only; a
    `--set mask_train.FIELD` on a config without one starts from `transformer_train`."""
    from tcat2m_jax.config.overrides import apply_overrides, parse_set

    tiny = load_config("tiny")
    assert tiny.mask_train is None
    assert all(tiny.stage_train(s) is tiny.transformer_train for s in ("mask", "res", "length"))
    c = apply_overrides(tiny, [parse_set("mask_train.num_steps=7")])
    assert c.stage_train("mask").num_steps == 7 and c.transformer_train == tiny.transformer_train
    assert c.stage_train("mask").batch_size == tiny.transformer_train.batch_size
    assert c.stage_train("res") is c.transformer_train
    assert Config.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    small = load_config("small")
    assert (small.stage_train("mask").num_steps, small.stage_train("res").num_steps) == \
        (22_000, 5_000)
    with pytest.raises(ValueError, match="stage: expected 'mask', 'res' or 'length', got 'vq'"):
        small.stage_train("vq")


def test_the_residual_stage_drops_its_condition_at_its_own_rate():
    """The official residual recipe trains with condition dropout 0.2, the masked one 0.1
    (MoMask README; the release's `tres_..._cdp0.2_sw`): each stage's loss gets its own."""
    from tcat2m_jax.train.transformer_step import transformer_static

    c = load_config("humanml3d")
    assert transformer_static("mask", c)["cond_drop_prob"] == 0.1
    assert transformer_static("res", c)["cond_drop_prob"] == 0.2
    c = c.replace(transformer={"res_cond_drop_prob": 0.3})
    assert transformer_static("res", c)["cond_drop_prob"] == 0.3


@pytest.mark.slow
def test_the_quality_config_trains_a_few_steps_of_every_stage(tmp_path):
    """configs/small.py (the CPU quality config, docs/quality.md) at its own sizes: two steps of
    each stage on a small synthetic dataset, then one generation from the trained run."""
    import numpy as np

    import tcat2m_jax
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.train.transformer_loop import train_length, train_mask, train_res
    from tcat2m_jax.train.vq_loop import train_vq

    data, run = tmp_path / "data", tmp_path / "run"
    write_synthetic_dataset(data, clips_per_category=3, seed=4)
    every = {"checkpoint_every": 2, "eval_every": 2, "log_every": 1}
    config = load_config("small").with_steps(2).replace(
        vq_train={**every, "eval_windows": 8}, transformer_train=every,
        mask_train={**every, "num_steps": 3})
    for fn in (train_vq, train_mask, train_res, train_length):
        summary = fn(config, data_dir=data, workdir=run, progress=False)
        # The masked transformer trains with its own section (mask_train), the rest with theirs.
        assert summary["final_step"] == (3 if fn is train_mask else 2)
        assert not summary["interrupted"]
    assert json.loads((run / "res" / "config.json").read_text())["name"] == "small"
    motions = tcat2m_jax.load(run).generate(["a person walks forward"], lengths=[40], seed=0)
    features, joints = motions.motion(0)
    assert features.shape == (40, 263) and np.isfinite(joints).all()
