"""Build small official-format release folders for the import tests (not a test module).

    write_release(root, golden, *, dataset="t2m", kcb=True, frb_flag=True, length=True)
        -> root (SRC for `tcat2m import-official`)
    python -m tests.official.official_release OUT   (the HumanML3D-like one, from
                                                     tests/fixtures/golden)

Weights are the golden fixtures' (`tests/fixtures/golden`, the official modules' own): the
tokenizer from rvqvae_frb.npz (its refine_* tensors always, as the official RVQVAE builds them;
dropped for a MoMask-like tokenizer with `kcb=False, frb_flag=None`), the masked transformer from
mtrans_text.npz, the residual transformer from rtrans_text_shareweight.npz, the length estimator
from length_estimator.npz, the T2M evaluator (`text_mot_match/model/finest.tar`) from
eval_wrapper_motion_emb.npz + eval_text_enc.npz. The tokenizer's `meta/mean.npy`, `std.npy` are
HumanML3D's Mean/Std (`../shared/data`) when present, else (and for KIT-like folders) a fixed
random stand-in: the import copies them and the tests compare with what was written. In a
HumanML3D-like folder every checkpoint of those weights is the file torch wrote as the official
trainers save it, optimizer and scheduler state included (tests/fixtures/torch/release/, put back
together by tests/fixtures/release_checkpoints.py). KIT-like folders cut the 263-wide axes to 251
(weights then have no golden outputs; they test the import, not parity) and, like the MoMask-like
tokenizer, are written by `write_torch_file` (weights and `ep`/`total_it` only). The CLIP file is
a 1-layer, width-8 text tower in OpenAI's key names with the full 49408-token vocabulary, written
by `write_torch_file`.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np

from tcat2m_jax.formats.torch_zip import Namespace, write_torch_file
from tests.conftest import GOLDEN, SHARED_DATA
from tests.fixtures.release_checkpoints import rebuild

VQ, MASK, RES = "rvq_fixture", "t2m_fixture", "tres_fixture"


def _params(golden, name: str) -> collections.OrderedDict:
    g = golden(name)
    return collections.OrderedDict((k[6:], v) for k, v in g.items() if k.startswith("param/"))


def _cut(state: dict, dim: int) -> collections.OrderedDict:
    """Every axis of length 263 cut to `dim` (a KIT-sized copy of HumanML3D-sized weights)."""
    out = collections.OrderedDict()
    for k, v in state.items():
        out[k] = v[tuple(slice(0, dim) if n == 263 else slice(None) for n in v.shape)]
    return out


def write_opt(path: Path, opt: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["------------ Options -------------"]
    lines += [f"{k}: {v}" for k, v in sorted(opt.items())]
    lines.append("-------------- End ----------------")
    path.write_text("\n".join(lines) + "\n")


def clip_state(seed: int = 0, width: int = 8) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    r = lambda *s: (0.2 * rng.standard_normal(s)).astype(np.float32)  # noqa: E731
    state = {"token_embedding.weight": r(49408, width).astype(np.float16),
             "positional_embedding": r(77, width), "ln_final.weight": 1 + r(width),
             "ln_final.bias": r(width), "text_projection": r(width, 512),
             "logit_scale": np.float32(4.6) * np.ones((), np.float32)}
    p = "transformer.resblocks.0."
    state.update({p + "ln_1.weight": 1 + r(width), p + "ln_1.bias": r(width),
                  p + "ln_2.weight": 1 + r(width), p + "ln_2.bias": r(width),
                  p + "attn.in_proj_weight": r(3 * width, width), p + "attn.in_proj_bias":
                  r(3 * width), p + "attn.out_proj.weight": r(width, width),
                  p + "attn.out_proj.bias": r(width), p + "mlp.c_fc.weight": r(4 * width, width),
                  p + "mlp.c_fc.bias": r(4 * width), p + "mlp.c_proj.weight":
                  r(width, 4 * width), p + "mlp.c_proj.bias": r(width)})
    return state


def write_release(root: Path, golden, *, dataset: str = "t2m", kcb: bool = True,
                  frb_flag: bool | None = True, length: bool = True) -> Path:
    root = Path(root)
    d = root / dataset
    dim = 263 if dataset == "t2m" else 251
    vq_state = _params(golden, "rvqvae_frb")
    if not kcb and frb_flag is None:  # a MoMask tokenizer: no refine_* tensors
        vq_state = collections.OrderedDict((k, v) for k, v in vq_state.items()
                                           if not k.startswith("refine_"))
    mask_state = _params(golden, "mtrans_text")
    res_state = _params(golden, "rtrans_text_shareweight")
    res_state["position_enc.pe"] = np.zeros((5000, 1, 64), np.float32)  # ignored on import
    if dim != 263:
        vq_state = _cut(vq_state, dim)
    vq_opt = dict(dataset_name=dataset, name=VQ, nb_code=16, code_dim=32, output_emb_width=32,
                  down_t=2, stride_t=2, width=32, depth=3, dilation_growth_rate=3,
                  vq_act="relu", vq_norm="None", num_quantizers=3, shared_codebook=False,
                  quantize_dropout_prob=0.2, mu=0.99, checkpoints_dir="./checkpoints")
    if frb_flag is not None:
        vq_opt["frb_flag"] = frb_flag
    write_opt(d / VQ / "opt.txt", vq_opt)
    vq_ckpt = d / VQ / "model" / "net_best_fid.tar"
    torch_written = dataset == "t2m"
    if torch_written and (kcb or frb_flag is not None):  # the golden tokenizer as it is
        rebuild("vq.tar", vq_ckpt, GOLDEN)
    else:
        write_torch_file(vq_ckpt, {"vq_model": vq_state, "ep": 50, "total_it": 30000,
                                   "opt": Namespace(vq_opt)})
    real = SHARED_DATA / "humanml3d"
    if dataset == "t2m" and (real / "Mean.npy").is_file() and (real / "Std.npy").is_file():
        mean = np.load(real / "Mean.npy").astype(np.float32)
        std = np.load(real / "Std.npy").astype(np.float32)
    else:  # KIT-like, or a clone without ../shared/data: the import copies whatever is there
        rng = np.random.default_rng(1)
        mean, std = rng.standard_normal(dim).astype(np.float32), \
            (0.5 + rng.random(dim)).astype(np.float32)
    (d / VQ / "meta").mkdir()
    np.save(d / VQ / "meta" / "mean.npy", mean)
    np.save(d / VQ / "meta" / "std.npy", std)

    tr_opt = dict(dataset_name=dataset, vq_name=VQ, latent_dim=64, ff_size=128, n_layers=2,
                  n_heads=4, dropout=0.0, cond_drop_prob=0.1)
    write_opt(d / MASK / "opt.txt", dict(tr_opt, name=MASK))
    write_opt(d / RES / "opt.txt", dict(tr_opt, name=RES, share_weight=True))
    if torch_written:
        rebuild("mask.tar", d / MASK / "model" / "latest.tar", GOLDEN)
        rebuild("res.tar", d / RES / "model" / "net_best_fid.tar", GOLDEN)
        if length:
            rebuild("length.tar", d / "length_estimator" / "model" / "finest.tar", GOLDEN)
        rebuild("evaluator.tar", d / "text_mot_match" / "model" / "finest.tar", GOLDEN)
    else:
        write_torch_file(d / MASK / "model" / "latest.tar",
                         {"t2m_transformer": mask_state, "ep": 7, "total_it": 1234})
        write_torch_file(d / RES / "model" / "net_best_fid.tar",
                         {"res_transformer": res_state, "ep": 9, "total_it": 4321,
                          "opt": Namespace(tr_opt)})
        if length:
            write_torch_file(d / "length_estimator" / "model" / "finest.tar",
                             {"estimator": _params(golden, "length_estimator"), "epoch": 3})
        (d / "text_mot_match" / "model").mkdir(parents=True)
    write_torch_file(root / "ViT-B-32.pt", clip_state())
    return root


def _golden_npz(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN / f"{name}.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


if __name__ == "__main__":  # the HumanML3D-like release, for `./run.sh unlocked`
    import sys

    print(write_release(Path(sys.argv[1]), _golden_npz))
