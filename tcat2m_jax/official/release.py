"""Turn an official TCA-T2M / MoMask checkpoints folder into a run directory, without torch.

    import_official(src, out, *, clip=None, dataset=None, vq_name=None, mask_name=None,
                    res_name=None, length=True, kcb=None, overwrite=False) -> report dict

The release layout (MoMask's `gen_t2m.py` / `eval_t2m_trans_res.py` read the same files)::

    SRC/<t2m|kit>/<vq>/opt.txt, model/net_best_fid.tar ("vq_model"), meta/mean.npy, std.npy
    SRC/<t2m|kit>/<mask>/opt.txt, model/net_best_fid.tar or latest.tar ("t2m_transformer")
    SRC/<t2m|kit>/<res>/opt.txt, model/net_best_fid.tar ("res_transformer")
    SRC/<t2m|kit>/length_estimator/model/finest.tar ("estimator")          optional
    SRC/<t2m|kit>/text_mot_match/model/finest.tar   the T2M evaluator: not imported (`tcat2m eval
                                                    --evaluator` reads it)
    ViT-B-32.pt                                     OpenAI's CLIP (TorchScript), --clip

SRC may be the `checkpoints/` folder or its `t2m/` / `kit/` folder. Model folders are found by
what their checkpoint holds (the entry names above); `--vq-name` etc. choose among several.
The mask transformer's `opt.txt` names its tokenizer (`vq_name`), as the official scripts use it.

The run directory is the one training writes (`train/vq_loop.py`, `train/transformer_loop.py`
own it): `config.json`, `vq/final/`, `mask/final/`, `res/final/`, `length/final/` (when the
estimator is there), plus `meta/mean.npy`, `std.npy` (copies), `import.json` (what was read,
the switches set, what was ignored) and `config.py` (`get_config()` of this run, for
`tcat2m train-* --config RUN/config.py --workdir RUN`). Every module is built abstractly
(`nnx.eval_shape`) and filled from the checkpoint, so no random initialisation is paid. The run
is written beside `out` and moved into place when complete: a failed import leaves nothing.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax import fs
from tcat2m_jax.formats.torch_zip import CheckpointError, read_torch_file, tensors_of
from tcat2m_jax.official.fill import fill_abstract
from tcat2m_jax.official.options import (
    CLIP_DIM,
    ReleaseError,
    dataset_of,
    official_config,
    read_opt,
    transformer_config,
    vq_config,
)

# entry of the checkpoint dict -> model kind (MoMask's loaders accept the second names too)
ENTRIES = {"vq_model": "vq", "net": "vq", "t2m_transformer": "mask", "trans": "mask",
           "res_transformer": "res", "estimator": "length"}
CHECKPOINT_FILES = ("net_best_fid.tar", "latest.tar", "finest.tar")
WHAT = {"vq": "the tokenizer (RVQVAE) checkpoint <vq>/model/net_best_fid.tar",
        "mask": "the masked transformer checkpoint <name>/model/net_best_fid.tar",
        "res": "the residual transformer checkpoint <res>/model/net_best_fid.tar",
        "length": "the length estimator length_estimator/model/finest.tar"}
CLIP_PLACES = ("ViT-B-32.pt", "clip/ViT-B-32.pt", "../ViT-B-32.pt", "~/.cache/clip/ViT-B-32.pt")


@dataclass
class Found:
    """One model folder of the release and its checkpoint's contents."""

    kind: str
    name: str
    folder: Path
    checkpoint: Path
    entry: str
    state: dict[str, np.ndarray]
    opt: dict
    bookkeeping: dict[str, Any]  # ep, total_it, ...: non-tensor top-level entries


def _dataset_dir(src: Path, dataset: str | None) -> Path:
    if not src.is_dir():
        raise FileNotFoundError(f"SRC {src}: folder not found (expected the official "
                                "checkpoints/ folder, or its t2m/ or kit/ folder)")
    subs = [d for d in ("t2m", "kit") if (src / d).is_dir()]
    if dataset is not None:
        key = {"humanml3d": "t2m", "t2m": "t2m", "kit": "kit"}[dataset]
        if src.name == key or not subs:
            return src
        if key not in subs:
            raise ReleaseError(f"SRC {src}: no {key}/ folder (found {subs})")
        return src / key
    if len(subs) > 1:
        raise ReleaseError(f"SRC {src}: holds both t2m/ and kit/; choose one with --dataset "
                           "humanml3d or --dataset kit")
    return src / subs[0] if subs else src


def _checkpoint_of(folder: Path) -> Path | None:
    for name in CHECKPOINT_FILES:
        if (folder / "model" / name).is_file():
            return folder / "model" / name
    return None


def _read(folder: Path, path: Path) -> Found | None:
    obj = read_torch_file(path)
    if not isinstance(obj, dict):
        return None
    hits = [e for e in ENTRIES if e in obj]
    if not hits:
        return None
    entry = hits[0]
    opt_path = folder / "opt.txt"
    opt = read_opt(opt_path) if opt_path.is_file() else {}
    book = {k: v for k, v in obj.items() if isinstance(v, (int, float, str)) and k != entry}
    return Found(kind=ENTRIES[entry], name=folder.name, folder=folder, checkpoint=path,
                 entry=entry, state=tensors_of(obj[entry], f"{path} [{entry!r}]"), opt=opt,
                 bookkeeping=book)


def find_release(root: Path, *, names: dict[str, str | None], length: bool
                 ) -> tuple[dict[str, Found], list[str]]:
    """Read every model folder under `root` once; pick one per kind. Returns (picked,
    ignored-notes)."""
    found: dict[str, list[Found]] = {"vq": [], "mask": [], "res": [], "length": []}
    ignored = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        path = _checkpoint_of(folder)
        if folder.name == "text_mot_match":
            ignored.append(f"{folder.name}/: the T2M evaluator (pass {path or folder} to "
                           "`tcat2m eval --evaluator`)")
            continue
        if path is None:
            continue
        item = _read(folder, path)
        if item is None:
            ignored.append(f"{folder.name}/: {path.name} holds none of {sorted(ENTRIES)}")
            continue
        if item.kind == "length" and not length:
            ignored.append(f"{folder.name}/: the length estimator (--no-length)")
            continue
        found[item.kind].append(item)
    picked = {}
    for kind in ("mask", "res", "length", "vq"):
        items, want = found[kind], names.get(kind)
        if kind == "vq" and want is None and len(items) > 1 and "mask" in picked:
            want = picked["mask"].opt.get("vq_name")  # as the official scripts choose it
        if want is not None:
            items = [i for i in items if i.name == want]
            if not items:
                raise ReleaseError(f"{root}: no {kind} model folder named {want!r} with "
                                   f"{WHAT[kind].split(' <')[0]}")
        if not items:
            if kind == "length":
                continue
            raise ReleaseError(f"{root}: missing {WHAT[kind]} (no folder's model/*.tar holds "
                               f"{[e for e, k in ENTRIES.items() if k == kind]})")
        if len(items) > 1:
            flag = {"vq": "--vq-name", "mask": "--mask-name", "res": "--res-name"}.get(
                kind, "one folder")
            raise ReleaseError(f"{root}: several {kind} models ({[i.name for i in items]}); "
                               f"choose one with {flag}")
        picked[kind] = items[0]
    return picked, ignored


def _find_clip(clip: str | Path | None, src: Path, root: Path) -> Path:
    if clip is not None:
        path = Path(clip).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"--clip {path}: file not found (OpenAI's CLIP ViT-B-32.pt, "
                                    "which the `clip` package downloads to ~/.cache/clip/)")
        return path.absolute()
    for base in (src, root):
        for place in CLIP_PLACES:
            path = (base / place).expanduser() if not place.startswith("~") \
                else Path(place).expanduser()
            if path.is_file():
                return path.absolute()
    raise FileNotFoundError(f"SRC {src}: no CLIP weights found (looked for ViT-B-32.pt in SRC, "
                            "SRC/clip/, its parent and ~/.cache/clip/); pass --clip PATH to "
                            "OpenAI's ViT-B-32.pt")


def _stats(vq: Found, feature_dim: int) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for name in ("mean", "std"):
        path = vq.folder / "meta" / f"{name}.npy"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found (the tokenizer's dataset {name}, "
                                    f"{vq.name}/meta/{name}.npy of the release)")
        try:
            a = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ReleaseError(f"{path}: not a readable .npy ({e})") from None
        if a.shape != (feature_dim,) or not np.issubdtype(a.dtype, np.floating):
            raise ReleaseError(f"{path}: expected a float [{feature_dim}] vector, got "
                               f"{a.dtype} {a.shape}")
        out.append(a.astype(np.float32))
    if np.any(out[1] <= 0) or not np.all(np.isfinite(out[0])):
        raise ReleaseError(f"{vq.folder / 'meta'}: std must be > 0 and mean finite")
    return out[0], out[1]


def _load_into(loader, model, item: Found, **kw):
    try:
        return loader(model, item.state, **kw)
    except KeyError as e:
        raise CheckpointError(f"{item.checkpoint} [{item.entry!r}]: {e.args[0]} (does not match "
                              f"the {item.kind} model layout)") from None


def _params(model) -> int:
    return int(sum(x.size for x in jax.tree.leaves(nnx.state(model, nnx.Param))))


def import_official(src: str | Path, out: str | Path, *, clip: str | Path | None = None,
                    dataset: str | None = None, vq_name: str | None = None,
                    mask_name: str | None = None, res_name: str | None = None,
                    length: bool = True, kcb: bool | None = None, overwrite: bool = False,
                    seed: int = 0) -> dict[str, Any]:
    """Import the release in `src` into the run directory `out`; returns the report that
    `import.json` holds (modules with parameter counts, switches, ignored files)."""
    from tcat2m_jax.nn.build import build_stage_model
    from tcat2m_jax.nn.rvq_vae import RVQVAE
    from tcat2m_jax.official.tokenizer import load_rvqvae
    from tcat2m_jax.official.transformers import (
        import_length_estimator,
        import_mask_transformer,
        import_residual_transformer,
    )
    from tcat2m_jax.ops.quantize import ema_from_codebooks

    src, out = Path(src), Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ReleaseError(f"--out {out}: exists and is not empty; choose a new folder or pass "
                           "--overwrite")
    root = _dataset_dir(src, dataset)
    clip_path = _find_clip(clip, src, root)
    picked, ignored = find_release(root, names={"vq": vq_name, "mask": mask_name,
                                                "res": res_name, "length": None},
                                   length=length)
    mask, res, vq = picked["mask"], picked["res"], picked["vq"]
    want_vq = mask.opt.get("vq_name")
    if want_vq is not None and want_vq != vq.name and vq_name is None:
        raise ReleaseError(f"{mask.folder / 'opt.txt'}: vq_name={want_vq!r}, but the tokenizer "
                           f"found is {vq.name!r}")
    if res.opt.get("vq_name", vq.name) != vq.name:
        raise ReleaseError(f"{res.folder / 'opt.txt'}: vq_name={res.opt['vq_name']!r}, the "
                           f"tokenizer is {vq.name!r} (the official generate asserts they match)")
    ds = dataset_of(vq.opt or mask.opt, str(vq.folder / "opt.txt"))

    vq_cfg, notes = vq_config(vq.opt, vq.state, source=str(vq.checkpoint), kcb=kcb)
    mask_tc = transformer_config(mask.opt, mask.state, source=str(mask.checkpoint))
    res_tc = transformer_config(res.opt, res.state, source=str(res.checkpoint))
    mask_tc, res_tc, training_only = _one_transformer(mask_tc, res_tc, str(res.checkpoint))
    ignored += training_only
    config = official_config(ds, vq_cfg, mask_tc, clip=str(clip_path))
    res_config = dataclasses.replace(config, transformer=res_tc)
    mean, std = _stats(vq, config.data.feature_dim)

    modules: dict[str, dict[str, Any]] = {}
    vq_model = nnx.eval_shape(lambda: RVQVAE(config.vq, config.data, rngs=nnx.Rngs(seed)))
    books = _load_into(load_rvqvae, vq_model, vq, source=f"{vq.checkpoint} [{vq.entry!r}]")
    vq_model.mean.set_value(jnp.asarray(mean))
    vq_model.std.set_value(jnp.asarray(std))
    fill_abstract(vq_model, seed)
    modules["vq"] = {"params": _params(vq_model), "codebooks": int(np.prod(books.shape))}

    built = {}
    for stage, item, cfg, loader in (
            ("mask", mask, config, import_mask_transformer),
            ("res", res, res_config, import_residual_transformer),
            ("length", picked.get("length"), config, import_length_estimator)):
        if item is None:
            continue
        model = nnx.eval_shape(lambda s=stage, c=cfg: build_stage_model(s, c, CLIP_DIM,
                                                                        seed=seed))
        _load_into(loader, model, item, seed=seed,
                   source=f"{item.checkpoint} [{item.entry!r}]")
        built[stage] = (model, cfg, item)
        modules[stage] = {"params": _params(model)}
    for stage, item in (("vq", vq), *((s, b[2]) for s, b in built.items())):
        modules[stage].update(name=item.name, checkpoint=str(item.checkpoint), entry=item.entry,
                              **{k: v for k, v in item.bookkeeping.items()
                                 if k in ("ep", "total_it")})

    report = {
        "source": str(src.absolute()), "dataset": ds, "out": str(out.absolute()),
        "modules": modules, "text_encoder": {"encoder": "clip", "weights": str(clip_path)},
        "switches": notes + _switches(config),
        "ignored": ignored + _ignored(picked, length, config.vq.use_kcb),
    }
    _write_run(out, config, res_config, vq_model, books, built, mean, std, report,
               ema_from_codebooks)
    return report


def _one_transformer(mask_tc, res_tc, res_source: str):
    """The one `transformer` section of a run, from the two released transformers.

    A run's config describes both transformers with one section (`share_weight` is read by the
    residual one only). Their architectures must agree; training-only fields (dropout, condition
    dropout) that differ are taken from the masked transformer's and reported, since they do not
    change inference. Returns (mask section, res section, notes)."""
    # The residual transformer's condition dropout is a field of its own (`res_cond_drop_prob`).
    mask_tc = dataclasses.replace(mask_tc, share_weight=res_tc.share_weight,
                                  res_cond_drop_prob=res_tc.cond_drop_prob)
    res_tc = dataclasses.replace(res_tc, res_cond_drop_prob=res_tc.cond_drop_prob,
                                 cond_drop_prob=mask_tc.cond_drop_prob)
    notes = []
    for name in ("dropout",):
        if getattr(res_tc, name) != getattr(mask_tc, name):
            notes.append(f"res_transformer opt.txt {name}={getattr(res_tc, name)} (training only; "
                         f"the run keeps the masked transformer's {getattr(mask_tc, name)})")
            res_tc = dataclasses.replace(res_tc, **{name: getattr(mask_tc, name)})
    if res_tc != mask_tc:
        differ = [f"{f}: mask {getattr(mask_tc, f)!r}, res {getattr(res_tc, f)!r}"
                  for f in mask_tc.__dataclass_fields__
                  if getattr(mask_tc, f) != getattr(res_tc, f)]
        raise ReleaseError(f"{res_source}: the residual transformer's architecture differs from "
                           f"the masked transformer's ({'; '.join(differ)}); a run holds one "
                           "transformer architecture for both")
    return mask_tc, res_tc, notes


def _switches(config) -> list[str]:
    v, g = config.vq, config.generation
    out = []
    if v.use_kcb:
        out.append(f"vq.official_kcb_normalized=True, vq.official_kcb_batch_attention=True "
                   f"(KCB as the official code runs it: {v.kcb_layers} layers, {v.kcb_heads} "
                   f"heads, ff {v.kcb_ff_dim})")
    out.append(f"generation: steps {g.steps}, cond_scale {g.cond_scale:g}, res_cond_scale "
               f"{g.res_cond_scale:g}, temperature {g.temperature:g}, top-k ratio "
               f"{g.topk_ratio:g} (the official evaluation settings)")
    out.append("training-only official behaviours left at the paper's defaults (TCC layout, "
               "straight-through per layer; see docs/official_import.md)")
    return out


def _ignored(picked: dict[str, Found], length: bool, use_kcb: bool) -> list[str]:
    out = []
    for item in picked.values():
        left = [k for k in item.state if k.startswith(("position_enc.", "clip_model."))]
        if left:
            out.append(f"{item.checkpoint.name} [{item.entry!r}]: {len(left)} tensor(s) "
                       "position_enc.* / clip_model.* (recomputed / the separate text encoder)")
    vq = picked["vq"]
    if not use_kcb and "refine_input_projection.weight" in vq.state:
        n = sum(k.startswith("refine_") for k in vq.state)
        out.append(f"{vq.checkpoint.name} [{vq.entry!r}]: {n} refine_* (KCB) tensors, the KCB "
                   "being off")
    if "length" not in picked and length:
        out.append("no length estimator (length_estimator/model/finest.tar): `generate` then "
                   "needs --length")
    return out


def _write_run(out: Path, config, res_config, vq_model, books, built, mean, std, report,
               ema_from_codebooks) -> None:
    from tcat2m_jax.nn.model_state import split_model
    from tcat2m_jax.store.run_dir import export_stage, export_vq, run_config_dict

    final, out = out, out.parent / f".{out.name}.importing"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    fs.write_text(out / "config.json", json.dumps(json.loads(json.dumps(run_config_dict(config))),
                                                  indent=2, sort_keys=True) + "\n")
    _, params, model_state = split_model(vq_model)
    step = int(report["modules"]["vq"].get("total_it", 0)) % 2 ** 31
    export_vq(out, params=params, model_state=model_state, codebooks=ema_from_codebooks(books),
              step=step, config=config)
    for stage, (model, cfg, _) in built.items():
        _, params, model_state = split_model(model)
        it = int(report["modules"][stage].get("total_it", 0)) % 2 ** 31
        export_stage(out, stage, params=params, model_state=model_state, step=it, config=cfg,
                     text_dim=CLIP_DIM)
    (out / "meta").mkdir(exist_ok=True)
    fs.save_npy(out / "meta" / "mean.npy", mean)
    fs.save_npy(out / "meta" / "std.npy", std)
    fs.write_text(out / "config.py",
        '"""`get_config()` of this imported run (tcat2m train-* --config RUN/config.py)."""\n\n'
        "import json\nfrom pathlib import Path\n\nfrom tcat2m_jax.config import Config\n\n\n"
        "def get_config() -> Config:\n"
        '    return Config.from_dict(json.loads((Path(__file__).parent / "config.json")'
        ".read_text()))\n")
    fs.write_text(out / "import.json", json.dumps(report, indent=2) + "\n")
    if final.exists():  # --overwrite: the old run goes only once the new one is complete
        shutil.rmtree(final)
    out.rename(final)


def report_lines(report: dict[str, Any]) -> list[str]:
    """What `tcat2m import-official` prints: modules and parameter counts, switches, ignored."""
    lines = [f"imported {report['source']} ({report['dataset']}) -> {report['out']}"]
    for stage, m in report["modules"].items():
        extra = "".join(f", {k} {m[k]}" for k in ("ep", "total_it") if k in m)
        lines.append(f"  {stage:<7} {m['params']:>12,} parameters  {m['name']}/"
                     f"{Path(m['checkpoint']).name} [{m['entry']!r}]{extra}")
    lines.append(f"  text    CLIP {report['text_encoder']['weights']}")
    lines += ["switches:"] + [f"  {s}" for s in report["switches"]]
    lines += ["ignored:"] + [f"  {s}" for s in report["ignored"] or ["nothing"]]
    lines.append(f"next: tcat2m generate \"a person walks forward\" --run {report['out']} "
                 "--out samples/")
    return lines
