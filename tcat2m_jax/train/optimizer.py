"""The one optimizer factory: every stage's optimizer from the same fields of its training config.

    make_optimizer(train) -> optax.GradientTransformation
    learning_rate(train) -> float | optax.Schedule     what the optimizer is given
    optimizer_settings(train) -> tuple                 the fields, hashable (a step's cache key)

`train` is a `VQTrainConfig`, `TransformerTrainConfig` or `EvaluatorConfig`; each has the fields
of `OPTIMIZER_FIELDS` (validated when the config is built, `config.check_optimizer_fields`):

    grad_clip_value  per-element clipping of the gradient (`optax.clip`), None: off
    grad_clip_norm   global-norm clipping (`optax.clip_by_global_norm`), None: off
    adam_b1, adam_b2 Adam's betas
    weight_decay     None: Adam; a number: AdamW with that decoupled weight decay
    learning_rate, warmup_steps, lr_milestones, lr_gamma
                     linear warm-up, then x lr_gamma at each milestone (`train/schedules.py`);
                     no warm-up and no milestone: the constant rate itself

The stages' defaults are the paper's and the official recipes' (docs/design.md sections 3, 5,
7): the tokenizer clips values at 0.1, then AdamW(0.9, 0.99) without decay; the transformers
AdamW(0.9, 0.99), decay 1e-5, no clipping; the evaluator clips the global norm at 0.5, then
Adam(0.9, 0.999) at a constant rate.
"""

from __future__ import annotations

from typing import Any

import optax

from tcat2m_jax.train.schedules import learning_rate_schedule

OPTIMIZER_FIELDS = ("learning_rate", "warmup_steps", "lr_milestones", "lr_gamma", "adam_b1",
                    "adam_b2", "weight_decay", "grad_clip_value", "grad_clip_norm")


def optimizer_settings(train: Any) -> tuple[tuple[str, Any], ...]:
    """`((field, value), ...)` of `OPTIMIZER_FIELDS`; `TypeError` naming a missing field."""
    missing = [f for f in OPTIMIZER_FIELDS if not hasattr(train, f)]
    if missing:
        raise TypeError(f"make_optimizer: {type(train).__name__} has no field(s) {missing}; "
                        f"expected a training config with {list(OPTIMIZER_FIELDS)}")
    return tuple((f, getattr(train, f)) for f in OPTIMIZER_FIELDS)


def learning_rate(train: Any) -> float | optax.Schedule:
    """The rate the optimizer is given: a schedule, or a float when it is constant."""
    if train.warmup_steps == 0 and not train.lr_milestones:
        return float(train.learning_rate)
    return learning_rate_schedule(train)


def make_optimizer(train: Any) -> optax.GradientTransformation:
    """Clipping (value, then global norm, each when set), then Adam or AdamW (module docstring)."""
    settings = dict(optimizer_settings(train))
    parts = []
    if settings["grad_clip_value"] is not None:
        parts.append(optax.clip(settings["grad_clip_value"]))
    if settings["grad_clip_norm"] is not None:
        parts.append(optax.clip_by_global_norm(settings["grad_clip_norm"]))
    lr, b1, b2 = learning_rate(train), settings["adam_b1"], settings["adam_b2"]
    if settings["weight_decay"] is None:
        adam = optax.adam(lr, b1=b1, b2=b2)
    else:
        adam = optax.adamw(lr, b1=b1, b2=b2, weight_decay=settings["weight_decay"])
    return optax.chain(*parts, adam) if parts else adam
