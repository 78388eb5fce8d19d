"""The TCC loss's hyper-parameters as one object (docs/design.md section 4). Pure Python (no
JAX: `config.TCCConfig` extends `TCCLoss`, and the CLI reads configs without importing JAX).

    TCCLoss(loss_type=..., similarity=..., temperature=..., ...)   frozen, checked
    loss_params(params | None, changes: dict) -> TCCLoss            fields replaced by name
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, get_args

LossType = Literal[
    "classification", "regression_mse", "regression_mse_var", "regression_huber",
    "regression_huber_var",
]
Similarity = Literal["l2", "cosine"]


def check_loss_type(loss_type: str) -> None:
    if loss_type not in get_args(LossType):
        raise ValueError(f"loss_type: expected one of {get_args(LossType)}, got {loss_type!r}")


def check_similarity(similarity: str) -> None:
    if similarity not in get_args(Similarity):
        raise ValueError(f"similarity: expected one of {get_args(Similarity)}, "
                         f"got {similarity!r}")


@dataclass(frozen=True, kw_only=True)
class TCCLoss:
    """The TCC loss's hyper-parameters (docs/design.md section 4), the one spelling of them:
    `ops.tcc.cycle_loss` and `ops.tcc.alignment_loss` take one, `config.TCCConfig` extends it.

    loss_type: the per-step loss (`step_terms`); similarity: "l2" (minus the squared distance)
    or "cosine" (the dot product); temperature: divides the similarities (after D);
    label_smoothing: of "classification"; variance_lambda: weight of log sigma^2 in the
    "_var" losses; variance_eps: added to the soft neighbour's variance before its log and
    reciprocal in the "_var" losses (1e-8: the official constant, under which a neighbour
    peaked on the wrong step costs up to 1e8 x its squared residual; a larger one bounds that
    and keeps the gradient that widens the neighbour; docs/quality.md); huber_delta: of the
    Huber losses; normalize_indices:
    regression indices divided by the valid length; normalize_embeddings: L2-normalise every
    step first.
    """

    loss_type: LossType = "regression_mse_var"
    similarity: Similarity = "l2"
    temperature: float = 0.1
    label_smoothing: float = 0.1
    variance_lambda: float = 0.001
    variance_eps: float = 1e-8
    huber_delta: float = 0.1
    normalize_indices: bool = True
    normalize_embeddings: bool = False

    def __post_init__(self):
        check_loss_type(self.loss_type)
        check_similarity(self.similarity)
        if not self.temperature > 0:
            raise ValueError(f"temperature: expected > 0, got {self.temperature!r}")
        if not self.variance_eps > 0:
            raise ValueError(f"variance_eps: expected > 0, got {self.variance_eps!r}")

    def terms_kwargs(self) -> dict[str, Any]:
        """The keywords of `step_terms` that these parameters set."""
        return dict(loss_type=self.loss_type, label_smoothing=self.label_smoothing,
                    variance_lambda=self.variance_lambda, variance_eps=self.variance_eps,
                    huber_delta=self.huber_delta,
                    normalize_indices=self.normalize_indices)


def loss_params(params: TCCLoss | None, changes: dict[str, Any]) -> TCCLoss:
    """`params` (default `TCCLoss()`) with the fields named in `changes` replaced."""
    params = TCCLoss() if params is None else params
    if not isinstance(params, TCCLoss):
        raise ValueError(f"params: expected a TCCLoss, got {type(params).__name__}")
    if not changes:
        return params
    known = {f.name for f in dataclasses.fields(params)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise ValueError(f"TCC loss: unknown parameters {unknown}; expected fields of "
                         f"{type(params).__name__}: {sorted(known)}")
    return dataclasses.replace(params, **changes)
