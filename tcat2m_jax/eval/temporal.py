"""Temporal alignment of a trained tokenizer's latents (TCA-T2M Table 5, made checkable).

    clip_latents(vq_model, dataset) -> list of z_e [N_i, D] per clip (N_i = length // 4)
    temporal_alignment(latents, categories, *, phases=None, cyclic=frozenset(), tolerance=0.1)
        -> {"kendalls_tau", "phase_accuracy", "categories", "pairs"}
    tokenizer_alignment(vq_model, dataset, *, tolerance=0.1) -> the same, for a split

For every action category with at least two clips, every ordered pair of its clips is aligned
by nearest neighbours in the tokenizer's encoder space (`eval.alignment`): Kendall's tau of the
matched indices and, where the dataset has ground-truth phases (`data.phases`, the synthetic
data), the fraction of frames matched to a frame of the right phase (within `tolerance`,
wrapped for cyclic actions). Both are averaged over the categories (each category counts once).
Categories: the synthetic data's ground truth (`synth_categories.json`) when it has phases,
else the dataset's caption-derived ones. A latent step covers 4 frames; its phase label is
that of its third frame (4 k + 2).
Each clip is encoded at its own length (`nn.own_length`: padding would reach a few latents
into the clip through the encoder's receptive field).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.eval.alignment import kendalls_tau, phase_alignment
from tcat2m_jax.nn.own_length import map_at_lengths

UNIT = 4


@jax.jit
def _encode(split, x):
    return nnx.merge(*split).encode(x)


def clip_latents(vq_model, dataset, *, batch_size: int = 32) -> list[np.ndarray]:
    """z_e [length // 4, D] of every clip of `dataset`, normalised with the tokenizer's stats."""
    cfg = dataset.config
    t_max = cfg.max_motion_length
    vq_mean = np.asarray(vq_model.mean[...], np.float32)[None, None]
    vq_std = np.asarray(vq_model.std[...], np.float32)[None, None]
    split = nnx.split(vq_model)
    out = []
    for first in range(0, len(dataset), batch_size):
        clips = dataset.clips[first:first + batch_size]
        x = np.zeros((batch_size, t_max, cfg.feature_dim), np.float32)
        lengths = []
        for b, clip in enumerate(clips):
            n = min(clip.length, t_max) // UNIT * UNIT
            x[b, :n] = dataset.denormalize(clip.motion[:n])
            lengths.append(n)
        x = (x - vq_mean) / vq_std
        z = map_at_lengths(lambda v: _encode(split, jnp.asarray(v)), x[:len(clips)], lengths,
                           ratio=Fraction(1, UNIT))
        out += [z[b, :n // UNIT] for b, n in enumerate(lengths)]
    return out


def _latent_phase(phase: np.ndarray, steps: int) -> np.ndarray:
    idx = np.minimum(np.arange(steps) * UNIT + UNIT // 2, len(phase) - 1)
    return phase[idx]


def temporal_alignment(latents: Sequence[np.ndarray], categories: Sequence[str], *,
                       phases: Sequence[np.ndarray] | None = None,
                       cyclic: frozenset[str] = frozenset(), tolerance: float = 0.1
                       ) -> dict[str, object]:
    """Mean over categories of Kendall's tau and (with `phases`, per-frame labels of each
    clip) the phase accuracy; see the module docstring."""
    if len(latents) != len(categories) or (phases is not None and len(phases) != len(latents)):
        raise ValueError(f"latents, categories, phases: expected one entry per clip, got "
                         f"{len(latents)}, {len(categories)}, "
                         f"{None if phases is None else len(phases)}")
    by_cat: dict[str, list[int]] = {}
    for i, c in enumerate(categories):
        by_cat.setdefault(c, []).append(i)
    taus, accs, per_cat, pairs = [], [], {}, 0
    for cat, idx in sorted(by_cat.items()):
        if len(idx) < 2:
            continue
        seqs = [latents[i] for i in idx]
        entry = {"clips": len(idx), "kendalls_tau": kendalls_tau(seqs)}
        if phases is not None:
            labels = [_latent_phase(phases[i], len(latents[i])) for i in idx]
            entry["phase_accuracy"] = phase_alignment(seqs, labels, cyclic=cat in cyclic,
                                                      tolerance=tolerance)
            accs.append(entry["phase_accuracy"])
        if np.isfinite(entry["kendalls_tau"]):
            taus.append(entry["kendalls_tau"])
        per_cat[cat] = entry
        pairs += len(idx) * (len(idx) - 1)
    if not per_cat:
        raise ValueError("temporal alignment: no category has two clips")
    return {"kendalls_tau": float(np.mean(taus)) if taus else float("nan"),
            "phase_accuracy": float(np.mean(accs)) if accs else None,
            "phase_tolerance": tolerance if accs else None,
            "pairs": pairs, "categories": per_cat}


def _true_categories(data_dir) -> dict[str, str]:
    """The synthetic data's ground-truth actions (`synth_categories.json`), else {}."""
    import json
    from pathlib import Path

    path = Path(data_dir) / "synth_categories.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def tokenizer_alignment(vq_model, dataset, *, tolerance: float = 0.1) -> dict[str, object]:
    """`temporal_alignment` of a split's clips, with the dataset's phases when it has them."""
    from tcat2m_jax.data.phases import cyclic_categories, has_phases, load_phases

    latents = clip_latents(vq_model, dataset)
    cats = [c.category for c in dataset.clips]
    phases, cyclic = None, frozenset()
    if has_phases(dataset.data_dir) and all(c.id == c.source_id for c in dataset.clips):
        labels: Mapping[str, np.ndarray] = load_phases(dataset.data_dir,
                                                       [c.source_id for c in dataset.clips])
        phases = [labels[c.source_id] for c in dataset.clips]
        cyclic = cyclic_categories(dataset.data_dir)
        truth = _true_categories(dataset.data_dir)
        cats = [truth.get(c.source_id, c.category) for c in dataset.clips]
    return temporal_alignment(latents, cats, phases=phases, cyclic=cyclic, tolerance=tolerance)
