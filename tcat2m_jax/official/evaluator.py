"""Import the official T2M evaluator weights (`text_mot_match/model/finest.tar`) into our modules.

    read_evaluator_checkpoint(path) -> flat {"movement_encoder.main.0.weight": array, ...}
    import_movement_encoder(module, state, *, prefix="") -> module
    import_text_encoder(module, state, *, prefix="") -> module
    import_motion_encoder(module, state, *, prefix="") -> module
    import_evaluator(evaluator, state | path, *, strict=True) -> evaluator
    load_evaluator(path, *, strict=True, **sizes) -> T2MEvaluator (abstract init + import)
    load_evaluator_stats(mean_path, std_path, *, dim_pose=None) -> (mean [F], std [F])
    normalize_for_evaluator(motions [..., F], mean, std) -> [..., F]

Key layout (golden README "Evaluator modules", `param/*` keys of eval_*.npz; the official
checkpoint holds the three state_dicts under "movement_encoder", "text_encoder",
"motion_encoder", which `read_evaluator_checkpoint` flattens with those prefixes):
    main.0 / main.3 (Conv1d, (out, in, k))   -> conv1 / conv2 (kernel [k, in, out])
    out_net                                  -> out_net
    pos_emb, input_emb                       -> pos_emb, input_emb
    gru.weight_ih_l0[_reverse] (3H, I)       -> gru.w_ih[_rev] [I, 3H]   (gates r, z, n)
    gru.weight_hh_l0[_reverse] (3H, H)       -> gru.w_hh[_rev] [H, 3H]
    gru.bias_ih_l0[_reverse], bias_hh_...    -> gru.b_ih[_rev], gru.b_hh[_rev]
    hidden (2, 1, H)                         -> gru.hidden [2, H]
    output_net.0 / .1 (LayerNorm) / .3       -> output_net.linear1 / norm / linear2
With `strict`, unused keys of the three encoders are an error naming them; other entries of the
checkpoint (optimizer states, epoch counters) are ignored.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.formats.state_dict import load_state_dict
from tcat2m_jax.formats.torch_zip import CheckpointError, read_torch_file, tensors_of
from tcat2m_jax.nn.evaluator import (
    BiGRU,
    MotionEncoderBiGRUCo,
    MovementConvEncoder,
    T2MEvaluator,
    TextEncoderBiGRUCo,
)
from tcat2m_jax.official.fill import StateDictReader

ENCODERS = ("movement_encoder", "text_encoder", "motion_encoder")


class _Loader(StateDictReader):
    """`StateDictReader` (keys under `prefix`) plus the BiGRU and output-head layouts."""

    def __init__(self, state: dict[str, np.ndarray], prefix: str, source: str):
        super().__init__(state, source, prefix=prefix)

    def gru(self, gru: BiGRU, name: str) -> None:
        h = gru.hidden_size
        for ours, theirs in (("", ""), ("_rev", "_reverse")):
            w_ih = getattr(gru, "w_ih" + ours)
            w_ih.set_value(jnp.asarray(
                self.get(f"{name}.weight_ih_l0{theirs}", (3 * h, w_ih.shape[0])).T))
            w_hh = self.get(f"{name}.weight_hh_l0{theirs}", (3 * h, h))
            getattr(gru, "w_hh" + ours).set_value(jnp.asarray(w_hh.T))
            for b in ("b_ih", "b_hh"):
                torch_name = f"{name}.bias_{b[2:]}_l0{theirs}"
                getattr(gru, b + ours).set_value(jnp.asarray(self.get(torch_name, (3 * h,))))
        gru.hidden.set_value(jnp.asarray(self.get("hidden", (2, 1, h))[:, 0]))

    def head(self, head, name: str) -> None:
        self.linear(head.linear1, f"{name}.0")
        self.layer_norm(head.norm, f"{name}.1")
        self.linear(head.linear2, f"{name}.3")


def _check_unused(loader: _Loader, strict: bool) -> None:
    if not strict:
        return
    unused = sorted(k for k in loader.state if k.startswith(loader.prefix)
                    and k not in loader.used)
    if unused:
        raise ValueError(f"{loader.source}: unused keys under {loader.prefix!r}: {unused[:10]}"
                         + (f" (+{len(unused) - 10} more)" if len(unused) > 10 else ""))


def import_movement_encoder(module: MovementConvEncoder, state: dict[str, np.ndarray], *,
                            prefix: str = "", strict: bool = True,
                            source: str = "state_dict") -> MovementConvEncoder:
    loader = _Loader(state, prefix, source)
    loader.conv(module.conv1, "main.0")
    loader.conv(module.conv2, "main.3")
    loader.linear(module.out_net, "out_net")
    _check_unused(loader, strict)
    return module


def import_text_encoder(module: TextEncoderBiGRUCo, state: dict[str, np.ndarray], *,
                        prefix: str = "", strict: bool = True,
                        source: str = "state_dict") -> TextEncoderBiGRUCo:
    loader = _Loader(state, prefix, source)
    loader.linear(module.pos_emb, "pos_emb")
    loader.linear(module.input_emb, "input_emb")
    loader.gru(module.gru, "gru")
    loader.head(module.output_net, "output_net")
    _check_unused(loader, strict)
    return module


def import_motion_encoder(module: MotionEncoderBiGRUCo, state: dict[str, np.ndarray], *,
                          prefix: str = "", strict: bool = True,
                          source: str = "state_dict") -> MotionEncoderBiGRUCo:
    loader = _Loader(state, prefix, source)
    loader.linear(module.input_emb, "input_emb")
    loader.gru(module.gru, "gru")
    loader.head(module.output_net, "output_net")
    _check_unused(loader, strict)
    return module


def read_evaluator_checkpoint(path: str | Path) -> dict[str, np.ndarray]:
    """Flat `{encoder.name: array}` from a `.npz` (already flat) or the official torch `.tar`
    (read without torch by `formats/torch_zip.py`; each of the three state_dicts gets its entry name
    as prefix)."""
    path = Path(path)
    if path.suffix == ".npz":
        return load_state_dict(path)
    if not path.is_file():
        raise FileNotFoundError(f"evaluator checkpoint not found: {path} (the official one is "
                                "text_mot_match/model/finest.tar of the T2M evaluator)")
    obj = read_torch_file(path)
    found = sorted(map(str, obj)) if isinstance(obj, dict) else type(obj).__name__
    missing = [e for e in ENCODERS if not isinstance(obj, dict) or e not in obj]
    if missing:
        raise CheckpointError(f"{path}: no entries {missing}; expected a T2M evaluator "
                              f"checkpoint with {list(ENCODERS)}, found {found}")
    return {f"{e}.{k}": v for e in ENCODERS for k, v in tensors_of(obj[e], str(path)).items()}


def import_evaluator(evaluator: T2MEvaluator, state: dict[str, np.ndarray] | str | Path, *,
                     strict: bool = True) -> T2MEvaluator:
    """Load all three encoders (keys prefixed `movement_encoder.`, `text_encoder.`,
    `motion_encoder.`) in place."""
    source = "state_dict"
    if isinstance(state, str | Path):
        source, state = str(state), read_evaluator_checkpoint(state)
    import_movement_encoder(evaluator.movement_encoder, state, prefix="movement_encoder.",
                            strict=strict, source=source)
    import_text_encoder(evaluator.text_encoder, state, prefix="text_encoder.", strict=strict,
                        source=source)
    import_motion_encoder(evaluator.motion_encoder, state, prefix="motion_encoder.",
                          strict=strict, source=source)
    return evaluator


def load_evaluator(path: str | Path, *, strict: bool = True, **sizes) -> T2MEvaluator:
    """A `T2MEvaluator` (official HumanML3D sizes unless `sizes` say otherwise) with the weights
    of `path`. Built abstractly (`nnx.eval_shape`), so no random initialisation is spent on
    parameters that the import overwrites."""
    evaluator = nnx.eval_shape(lambda: T2MEvaluator(**sizes, rngs=nnx.Rngs(0)))
    return import_evaluator(evaluator, path, strict=strict)


def load_evaluator_stats(mean_path: str | Path, std_path: str | Path, *,
                         dim_pose: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The evaluator's own normalisation (`eval_t2m_mean.npy` / `eval_t2m_std.npy`, KIT:
    `eval_kit_*`), float32. Not the dataset Mean/Std."""
    out = []
    for name, p in (("mean", Path(mean_path)), ("std", Path(std_path))):
        if not p.is_file():
            raise FileNotFoundError(f"evaluator {name} file not found: {p} (the T2M evaluator's "
                                    f"meta/{name}.npy, e.g. eval_t2m_{name}.npy)")
        a = np.load(p, allow_pickle=False)
        if a.ndim != 1 or (dim_pose is not None and a.shape != (dim_pose,)):
            raise ValueError(f"{p}: expected a [{dim_pose or 'F'}] vector, got shape {a.shape}")
        out.append(a.astype(np.float32))
    if out[0].shape != out[1].shape:
        raise ValueError(f"{mean_path}, {std_path}: shapes differ {out[0].shape} vs "
                         f"{out[1].shape}")
    if np.any(out[1] <= 0):
        raise ValueError(f"{std_path}: std must be > 0 everywhere")
    return out[0], out[1]


def normalize_for_evaluator(motions, mean, std):
    """(motions [..., F] raw features - mean [F]) / std [F]."""
    motions = jnp.asarray(motions)
    if motions.shape[-1:] != np.shape(mean):
        raise ValueError(f"motions: last axis {motions.shape[-1:]} does not match the "
                         f"evaluator mean/std {np.shape(mean)}")
    shape = (1,) * (motions.ndim - 1) + (-1,)
    return (motions - jnp.reshape(mean, shape)) / jnp.reshape(std, shape)
