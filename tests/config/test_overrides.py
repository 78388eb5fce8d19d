"""`--set section.field=value` parsing (tcat2m_jax/config/overrides.py): every field type of the
config read from text, the section's own checks, and errors that name the override, the field
and what it expects."""

from __future__ import annotations

import pytest

from tcat2m_jax.config import load_config
from tcat2m_jax.config.overrides import Override, apply_overrides, parse_set


def _apply(*items, sections=None):
    return apply_overrides(load_config("tiny"), [parse_set(s) for s in items], sections=sections)


def test_values_are_typed_by_their_fields():
    c = _apply("vq.width=48", "vq.use_kcb=false", "tcc.temperature=0.25", "tcc.layout=all_pairs",
               "text.cache_dir=none", "text.encoder=clip", "vq_train.lr_milestones=10, 20",
               "transformer_train.lr_milestones=", "generation.gumbel_sample=yes",
               "vq.width=64")  # the later override wins
    assert (c.vq.width, c.vq.use_kcb, c.tcc.temperature, c.tcc.layout) == (64, False, 0.25,
                                                                           "all_pairs")
    assert (c.text.cache_dir, c.text.encoder) == (None, "clip")
    assert c.vq_train.lr_milestones == (10, 20) and c.transformer_train.lr_milestones == ()
    assert c.generation.gumbel_sample is True
    assert type(c.tcc.temperature) is float and type(c.vq.width) is int
    untouched = load_config("tiny")
    assert c.data == untouched.data and c.eval == untouched.eval


def test_parse_set_splits_section_field_and_value():
    assert parse_set(" vq.width = 256") == Override("vq", "width", "256")
    assert parse_set("text.weights=a=b.pt") == Override("text", "weights", "a=b.pt")
    for bad in ("width=3", "vq.width", "vq.=3", ".width=3", "vq.kcb.layers=2"):
        with pytest.raises(ValueError, match=r"expected section\.field=value"):
            parse_set(bad)


@pytest.mark.parametrize("item, message", [
    ("vq.width=abc", "--set vq.width=abc: vq.width expects an integer, got 'abc'"),
    ("vq.width=2.5", "vq.width expects an integer, got '2.5'"),
    ("tcc.temperature=inf", "tcc.temperature expects a finite number, got 'inf'"),
    ("vq.use_kcb=maybe", "vq.use_kcb expects true or false, got 'maybe'"),
    ("tcc.layout=random", "tcc.layout expects one of 'category', 'all_pairs', got 'random'"),
    ("vq_train.lr_milestones=1,x", "vq_train.lr_milestones expects comma-separated integers"),
    ("vqq.width=3", "--set vqq.width=3: unknown section 'vqq'; expected one of data, tcc, vq"),
    ("vq.widht=3", "--set vq.widht=3: vq has no field 'widht'; expected one of width, code_dim"),
    ("vq.width=0", "--set vq.width=0: config vq.width: expected >= 1, got 0"),
    ("tcc.temperature=0", "--set tcc.temperature=0: config tcc.temperature: expected > 0"),
    ("generation.topk_ratio=1", "config generation.topk_ratio: expected in [0, 1), got 1.0"),
    ("generation.decode_order=random", "generation.decode_order expects one of 'confidence', "
                                       "'left_to_right', got 'random'"),
])
def test_bad_values_name_the_override_and_the_expected_type(item, message):
    with pytest.raises(ValueError) as e:
        _apply(item)
    assert message in str(e.value)


def test_sections_limit_what_may_be_set():
    assert _apply("generation.steps=3", sections=("generation",)).generation.steps == 3
    with pytest.raises(ValueError, match=r"--set vq\.width=8: section not settable here 'vq'; "
                                         r"expected one of generation"):
        _apply("vq.width=8", sections=("generation",))
