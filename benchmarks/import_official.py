"""Time to import an official release and to the first generation from it (random weights).

A release folder in the official layout (opt.txt files, `torch.save` zip checkpoints under the
official key names, meta/mean.npy and std.npy, a float16 CLIP ViT-B/32 text tower in OpenAI's
names, as the released `ViT-B-32.pt` stores it) is written at the paper's sizes (`--smoke`: the
tiny config's), with random weights. The official key names and shapes are the ones our
importers read: a dry run of each importer on an abstract model records them.

Cases:
- `import_official`: `tcat2m_jax.official.release.import_official` (read every checkpoint with the
  tensors-only reader, build the modules abstractly, fill them, write the run directory).
- `load_run`: `tcat2m_jax.load(run)` (abstract builds + orbax restore + CLIP weights).
- `random_init_reference`: what a concrete random initialisation of the same four modules
  costs (the path `load` took before it built them with `nnx.eval_shape`).
- `first_generation` / `generation_steady`: `Pipeline.generate` of one 196-frame motion,
  first call (compilation included) and the median of later calls.

    python benchmarks/import_official.py [--smoke] [--out FILE]
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from unittest import mock

import _common
import jax
import numpy as np
from flax import nnx

import tcat2m_jax
import tcat2m_jax.official.fill as state_dict
from tcat2m_jax.config import load_config
from tcat2m_jax.formats.torch_zip import Namespace, write_torch_file
from tcat2m_jax.nn.build import build_stage_model
from tcat2m_jax.nn.rvq_vae import RVQVAE
from tcat2m_jax.official.options import CLIP_DIM, KCB_HEADS
from tcat2m_jax.official.release import import_official
from tcat2m_jax.official.tokenizer import load_rvqvae
from tcat2m_jax.official.transformers import (
    import_length_estimator,
    import_mask_transformer,
    import_residual_transformer,
)


def official_layout(loader, model) -> dict[str, tuple[int, ...]]:
    """`{official key: shape}` that `loader` reads into `model` (a dry run on no weights)."""
    shapes: dict[str, tuple[int, ...]] = {}

    def record(state, name, shape=None, *, source="state_dict"):
        shapes[name] = tuple(shape)
        return np.zeros(shape, np.float32)

    with mock.patch.object(state_dict, "require", record):
        loader(model, {}, strict=False)
    return shapes


def random_state(shapes: dict[str, tuple[int, ...]], rng) -> dict[str, np.ndarray]:
    out = {}
    for k, s in shapes.items():
        a = 0.02 * rng.standard_normal(s, np.float32)
        out[k] = 1 + a if k.endswith(("norm1.weight", "norm2.weight", "norm3.weight",
                                      "LayerNorm.weight")) else a
    return out


def _opt(path: Path, **opt) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"{k}: {v}" for k, v in sorted(opt.items())]
    path.write_text("------------ Options -------------\n" + "\n".join(lines)
                    + "\n-------------- End ----------------\n")


def clip_state(width: int, layers: int, rng) -> dict[str, np.ndarray]:
    r = lambda *s: (0.02 * rng.standard_normal(s, np.float32)).astype(np.float16)  # noqa: E731
    state = {"token_embedding.weight": r(49408, width), "positional_embedding": r(77, width),
             "ln_final.weight": 1 + r(width), "ln_final.bias": r(width),
             "text_projection": r(width, CLIP_DIM)}
    for i in range(layers):
        p = f"transformer.resblocks.{i}."
        for name, shape in (("ln_1.weight", (width,)), ("ln_1.bias", (width,)),
                            ("ln_2.weight", (width,)), ("ln_2.bias", (width,)),
                            ("attn.in_proj_weight", (3 * width, width)),
                            ("attn.in_proj_bias", (3 * width,)),
                            ("attn.out_proj.weight", (width, width)),
                            ("attn.out_proj.bias", (width,)),
                            ("mlp.c_fc.weight", (4 * width, width)),
                            ("mlp.c_fc.bias", (4 * width,)),
                            ("mlp.c_proj.weight", (width, 4 * width)),
                            ("mlp.c_proj.bias", (width,))):
            state[p + name] = 1 + r(*shape) if "ln_" in name and "weight" in name else r(*shape)
    return state


def write_release(root: Path, config, *, clip_width: int, clip_layers: int) -> None:
    rng = np.random.default_rng(0)
    v, t, d = config.vq, config.transformer, root / "t2m"
    vq_model = nnx.eval_shape(lambda: RVQVAE(v, config.data, rngs=nnx.Rngs(0)))
    vq_state = random_state(official_layout(load_rvqvae, vq_model), rng)
    _opt(d / "rvq" / "opt.txt", dataset_name="t2m", name="rvq", nb_code=v.num_codes,
         code_dim=v.code_dim, output_emb_width=v.code_dim, down_t=v.down_t, stride_t=v.stride_t,
         width=v.width, depth=v.depth, dilation_growth_rate=v.dilation_growth_rate,
         vq_act="relu", vq_norm="None", num_quantizers=v.num_quantizers, shared_codebook=False,
         quantize_dropout_prob=0.2, mu=0.99, frb_flag=v.use_kcb)
    write_torch_file(d / "rvq" / "model" / "net_best_fid.tar",
                     {"vq_model": vq_state, "ep": 1, "total_it": 1, "opt": Namespace(a=1)})
    (d / "rvq" / "meta").mkdir()
    np.save(d / "rvq" / "meta" / "mean.npy", np.zeros(config.data.feature_dim, np.float32))
    np.save(d / "rvq" / "meta" / "std.npy", np.ones(config.data.feature_dim, np.float32))
    tr = dict(dataset_name="t2m", vq_name="rvq", latent_dim=t.latent_dim, ff_size=t.ff_dim,
              n_layers=t.num_layers, n_heads=t.num_heads, dropout=0.1, cond_drop_prob=0.1)
    for stage, folder, entry, loader in (
            ("mask", "t2m_trans", "t2m_transformer", import_mask_transformer),
            ("res", "tres", "res_transformer", import_residual_transformer),
            ("length", "length_estimator", "estimator", import_length_estimator)):
        model = nnx.eval_shape(lambda s=stage: build_stage_model(s, config, CLIP_DIM))
        state = random_state(official_layout(loader, model), rng)
        if stage != "length":
            _opt(d / folder / "opt.txt", name=folder, **tr)
        name = "finest.tar" if stage == "length" else "net_best_fid.tar"
        write_torch_file(d / folder / "model" / name, {entry: state, "ep": 1})
    write_torch_file(root / "ViT-B-32.pt", clip_state(clip_width, clip_layers, rng))


def _seconds(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main():
    args = _common.parse_args(__doc__.splitlines()[0])
    if args.torch_reference:
        raise SystemExit("--torch-reference: this benchmark has no PyTorch counterpart")
    config = load_config("tiny" if args.smoke else "humanml3d")
    config = dataclasses.replace(config, vq=dataclasses.replace(config.vq, kcb_heads=KCB_HEADS))
    repeats = 1 if args.smoke else args.repeats
    machine = _common.machine_info(args.smoke)
    clip = (8, 1) if args.smoke else (512, 12)
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        src, run = Path(tmp) / "checkpoints", Path(tmp) / "run"
        write_s, _ = _seconds(lambda: write_release(src, config, clip_width=clip[0],
                                                    clip_layers=clip[1]))
        size = sum(p.stat().st_size for p in src.rglob("*") if p.is_file())
        import_s, report = _seconds(lambda: import_official(src, run))
        cases.append({"case": "import_official", "seconds": import_s,
                      "release_bytes": size, "params": {k: m["params"] for k, m in
                                                        report["modules"].items()},
                      "write_release_s": write_s})
        load_s, pipe = _seconds(lambda: tcat2m_jax.load(run))
        cases.append({"case": "load_run", "seconds": load_s})
        init_s, _ = _seconds(lambda: _common.block(jax.tree.leaves(nnx.state(
            [RVQVAE(config.vq, config.data, rngs=nnx.Rngs(0))]
            + [build_stage_model(s, config, CLIP_DIM) for s in ("mask", "res", "length")]))))
        cases.append({"case": "random_init_reference", "seconds": init_s})
        frames = [config.data.max_motion_length]
        gen = lambda: pipe.generate(["a person walks forward"], frames, seed=0)  # noqa: E731
        first_s, _ = _seconds(gen)
        cases.append({"case": "first_generation", "seconds": first_s,
                      "from_import_s": import_s + load_s + first_s, "frames": frames[0]})
        _common.time_calls(gen, _common.SETTLE_CALLS)
        times, _ = _common.time_calls(gen, repeats)
        cases.append({"case": "generation_steady", "median_s": float(np.median(times)),
                      "repeats": repeats, "frames": frames[0]})
    _common.emit("import_official", args, cases, machine=machine,
                 extra={"config": config.name, "clip_width_layers": list(clip)})


if __name__ == "__main__":
    main()
