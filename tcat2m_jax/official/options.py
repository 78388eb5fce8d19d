"""The `Config` of an official TCA-T2M / MoMask release, from its `opt.txt` files and tensor shapes.

    read_opt(path) -> {key: bool | int | float | str}
    vq_config(opt, state, *, kcb=None) -> (VQConfig, notes)
    transformer_config(opt, state, *, source) -> (TransformerConfig, notes)
    official_config(dataset, vq, transformer, *, clip) -> Config

`opt.txt` (what the official `options/*.py` write): a `------------ Options -------------` line,
one `key: value` per line, an `-------------- End ----------------` line; values are parsed as
the official `utils/get_opt.py` does ("True"/"False" -> bool, "1.5" -> float, "12" -> int, else
str). Sizes come from the tensors wherever the tensors fix them (widths, layer counts,
quantizers, codebook size, feed-forward widths, weight sharing); from `opt.txt` otherwise
(attention heads, the encoder's down-sampling and dilation, dropout rates, KCB on/off).

Official behaviours that change inference outputs, and are set here (docs/design.md section 6;
docs/official_import.md lists every switch): with the KCB on, `official_kcb_normalized` (FK on
normalised features, fixed floor thresholds) and `official_kcb_batch_attention` (the KCB's
decoder attends over the batch axis), plus the KCB's PyTorch-default decoder layer (8 heads,
feed-forward 2048 read from the tensors, dropout 0.1, ReLU, post-norm).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from tcat2m_jax.config import Config, TextConfig, TransformerConfig, VQConfig, load_config

DATASETS = {"t2m": "humanml3d", "kit": "kit"}
CLIP_DIM = 512  # the official transformers take CLIP ViT-B/32's pooled 512-d feature
KCB_HEADS = 8  # nn.TransformerDecoderLayer(code_dim, nhead=8) in the official RVQVAE


class ReleaseError(ValueError):
    """An official release folder that cannot be imported (missing file, unknown layout)."""


def read_opt(path: Path) -> dict[str, bool | int | float | str]:
    """The options of an official `opt.txt`, typed as the official `get_opt` types them."""
    if not path.is_file():
        raise ReleaseError(f"{path}: not found (the options file the official training wrote "
                           "next to model/)")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise ReleaseError(f"{path}: not a UTF-8 text file (expected the official opt.txt)") \
            from None
    opt: dict[str, bool | int | float | str] = {}
    for n, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("----"):
            continue
        key, sep, value = line.partition(": ")
        if not sep or not key.strip():
            raise ReleaseError(f"{path}:{n}: expected 'key: value', got {text[:60]!r}")
        opt[key.strip()] = _typed(value.strip())
    if not opt:
        raise ReleaseError(f"{path}: no options (expected 'key: value' lines)")
    return opt


def _typed(value: str) -> bool | int | float | str:
    if value in ("True", "False"):
        return value == "True"
    if re.fullmatch(r"[-+]?[0-9]+\.[0-9]+", value):
        return float(value)
    if re.fullmatch(r"[-+]?[0-9]+", value):
        return int(value)
    return value


def _get(opt: dict, key: str, source: str, kind: type | tuple[type, ...], default=None):
    if key not in opt:
        if default is not None:
            return default
        raise ReleaseError(f"{source}: option {key!r} missing (needed to build the model)")
    value = opt[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind in (int, float):
        raise ReleaseError(f"{source}: option {key!r} = {value!r}, expected {kind}")
    return value


def dataset_of(opt: dict, source: str) -> str:
    name = opt.get("dataset_name")
    if name not in DATASETS:
        raise ReleaseError(f"{source}: dataset_name {name!r}, expected 't2m' (HumanML3D) or "
                           "'kit' (KIT-ML)")
    return DATASETS[name]


def _count(state: dict, pattern: str) -> int:
    rx = re.compile(pattern)
    return len({m.group(1) for k in state if (m := rx.fullmatch(k))})


def vq_config(opt: dict, state: dict[str, np.ndarray], *, source: str, kcb: bool | None = None
              ) -> tuple[VQConfig, list[str]]:
    """The tokenizer's config; `kcb` None: from opt `frb_flag` (TCA-T2M), else on when the
    `refine_*` tensors exist and `opt.txt` does not say (the official RVQVAE always builds them,
    so their presence alone does not prove the KCB was trained: the note says so)."""
    notes = []
    act, norm = opt.get("vq_act", "relu"), opt.get("vq_norm", "None")
    if act != "relu" or norm not in ("None", None):
        raise ReleaseError(f"{source}: vq_act={act!r}, vq_norm={norm!r}; only the released "
                           "relu / no-norm tokenizer is supported")
    if opt.get("shared_codebook", False):
        raise ReleaseError(f"{source}: shared_codebook=True is not supported (one codebook per "
                           "quantizer layer, as in the released models)")
    q = _count(state, r"quantizer\.layers\.(\d+)\.codebook")
    if q == 0:
        raise ReleaseError(f"{source}: no quantizer.layers.N.codebook tensors; this does not look "
                           "like an RVQVAE state_dict")
    num_codes, code_dim = state["quantizer.layers.0.codebook"].shape
    width = int(state["encoder.model.0.weight"].shape[0])
    down_t = _count(state, r"encoder\.model\.(\d+)\.0\.weight")
    depth = _count(state, r"encoder\.model\.2\.1\.model\.(\d+)\.conv1\.weight")
    for key, found in (("down_t", down_t), ("depth", depth), ("width", width),
                       ("nb_code", num_codes), ("code_dim", code_dim)):
        if key in opt and opt[key] != found:
            raise ReleaseError(f"{source}: opt.txt says {key}={opt[key]} but the checkpoint "
                               f"tensors have {found}")
    has_refine = "refine_input_projection.weight" in state
    if kcb is None:
        if "frb_flag" in opt:
            kcb = bool(opt["frb_flag"])
            notes.append(f"KCB {'on' if kcb else 'off'} (opt.txt frb_flag={opt['frb_flag']})")
        else:
            kcb = has_refine
            notes.append(f"KCB {'on' if kcb else 'off'} (opt.txt has no frb_flag; refine_* "
                         f"tensors {'present' if has_refine else 'absent'}; --kcb on/off "
                         "overrides)")
    else:
        notes.append(f"KCB {'on' if kcb else 'off'} (--kcb)")
    if kcb and not has_refine:
        raise ReleaseError(f"{source}: the KCB is on but the checkpoint has no refine_* tensors "
                           "(a MoMask tokenizer? import with --kcb off)")
    kw = {}
    if kcb:
        kw = dict(kcb_layers=_count(state, r"refine_seqTransDecoder\.layers\.(\d+)\.norm1\.weight"),
                  kcb_heads=KCB_HEADS,
                  kcb_ff_dim=int(state["refine_seqTransDecoder.layers.0.linear1.weight"].shape[0]),
                  kcb_dropout=0.1, official_kcb_normalized=True,
                  official_kcb_batch_attention=True)
    config = VQConfig(
        width=width, code_dim=int(code_dim), down_t=down_t,
        stride_t=_get(opt, "stride_t", source, int, 2), depth=depth,
        dilation_growth_rate=_get(opt, "dilation_growth_rate", source, int, 3),
        num_quantizers=q, num_codes=int(num_codes),
        ema_decay=float(opt.get("mu", 0.99)),
        quantize_dropout_prob=float(opt.get("quantize_dropout_prob", 0.2)),
        use_kcb=kcb, **kw)
    return config, notes


def transformer_config(opt: dict, state: dict[str, np.ndarray], *, source: str
                       ) -> TransformerConfig:
    """Mask or residual transformer sizes (tensors) and heads / dropout (opt.txt)."""
    if "input_process.poseEmbedding.weight" not in state:
        raise ReleaseError(f"{source}: no input_process.poseEmbedding.weight; this does not look "
                           "like a MaskTransformer / ResidualTransformer state_dict")
    latent = int(state["input_process.poseEmbedding.weight"].shape[0])
    cond_in = int(state["cond_emb.weight"].shape[1]) if "cond_emb.weight" in state else None
    if cond_in != CLIP_DIM:
        raise ReleaseError(f"{source}: cond_emb takes {cond_in}-d text features, expected "
                           f"{CLIP_DIM} (CLIP ViT-B/32)")
    layers = _count(state, r"seqTransEncoder\.layers\.(\d+)\.norm1\.weight")
    ff = int(state["seqTransEncoder.layers.0.linear1.weight"].shape[0])
    for key, found in (("latent_dim", latent), ("n_layers", layers), ("ff_size", ff)):
        if key in opt and opt[key] != found:
            raise ReleaseError(f"{source}: opt.txt says {key}={opt[key]} but the checkpoint "
                               f"tensors have {found}")
    heads = _get(opt, "n_heads", source, int, 6)
    if latent % heads:
        raise ReleaseError(f"{source}: n_heads={heads} does not divide latent_dim={latent}")
    return TransformerConfig(
        latent_dim=latent, num_layers=layers, num_heads=heads, ff_dim=ff,
        dropout=float(opt.get("dropout", 0.2)),
        cond_drop_prob=float(opt.get("cond_drop_prob", 0.1)),
        share_weight="embed_proj_shared_weight" in state,
        activation="gelu", norm_first=False, layer_norm_eps=1e-5, text_condition="pooled")


def official_config(dataset: str, vq: VQConfig, transformer: TransformerConfig, *,
                    clip: str) -> Config:
    """The paper preset of `dataset` with the release's model sections and CLIP text."""
    base = load_config(dataset)
    return dataclasses.replace(base, name=f"official-{dataset}", vq=vq,
                               transformer=transformer,
                               text=TextConfig(encoder="clip", weights=clip))
