"""The run directory: the one module that writes and reads its format.

    W/config.json                  the run's Config without its `evaluator` section
    W/vq/final/                    the tokenizer: state/ (params, model state, EMA codebooks),
                                   config.json, step.json
    W/<stage>/final/               stage = mask | res | length: state/ (params, model state),
                                   config.json, meta.json (stage, step, text_dim)
    W/<stage>/best/                the same at the lowest validation FID (+ best.json)
    W/evaluator/config.json        the self-trained evaluator's Config
    W/evaluator/final/             state/ (params), mean.npy, std.npy, meta.json
    W/cache/                       text features and token caches (`store/text_cache.py`,
                                   `train/token_cache.py`)
    W/<stage>/checkpoints/, metrics.jsonl, tensorboard/, train.lock     training's (`train/`)

Every `final/` is written atomically (`store/final.py`); its config.json is the Config the stage
was trained with, checked against `W/config.json` when the run is loaded. The text encoder of a
run is the one its config names (`text_encoder_for`).

    load_run(W) -> Run             config, tokenizer (+ codebooks), transformers, length estimator
    export_vq / load_vq, export_stage / load_stage, export_evaluator / load_evaluator_run
    check_or_write_config, check_stage_config, read_run_config, check_stage_configs,
    run_config_dict

Each stage depends on some sections of the config only (`STAGE_SECTIONS`): the tokenizer on
data, tcc, vq, vq_train; the transformer stages on data, vq, transformer, transformer_train,
text (the masked transformer on its own `mask_train` instead of `transformer_train` when the
config sets one: `stage_sections`). `check_stage_config` (before a
stage trains) checks just those: against the stage's own record `W/<stage>/config.json` when it
was started (a resumed stage keeps its settings), and the sections two stages share and that
shape the models (`MODEL_SECTIONS`) against the other stages already trained, but for the
fields that act only in training (`TRAINING_ONLY_FIELDS`: the transformers' dropout rates). So
a stage not trained yet may take its own training settings (three masked transformer recipes
on one tokenizer), and each stage records what it used.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import nnx

from tcat2m_jax import fs
from tcat2m_jax.config import Config, read_config_json
from tcat2m_jax.nn.build import STAGES, build_stage_model, build_tokenizer
from tcat2m_jax.nn.model_state import merge_model, split_model
from tcat2m_jax.store.final import restore_final, save_final_state, write_final

# Fields a resumed run may change (training longer is still exact: schedules use milestones).
# What a resumed stage may change: how long it trains and what it keeps or logs on the way
# (none of them changes a step's result).
RESUMABLE_FIELDS = tuple(f"{section}.{field}"
                         for section in ("vq_train", "transformer_train", "mask_train")
                         for field in ("num_steps", "keep_checkpoints", "log_every"))
# The config sections a stage's training reads.
_TRANSFORMER_SECTIONS = ("data", "vq", "transformer", "transformer_train", "text")
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "vq": ("data", "tcc", "vq", "vq_train"),
    **{stage: _TRANSFORMER_SECTIONS for stage in STAGES},
    "mask": (*_TRANSFORMER_SECTIONS, "mask_train"),  # its own schedule when set
}
# What `tcat2m train-evaluator` reads: a tokenizer or transformer setting never blocks resuming it.
EVALUATOR_SECTIONS = ("data", "evaluator")
# The sections that shape the modules and the data: every stage of a run agrees on those it uses.
MODEL_SECTIONS = ("data", "vq", "transformer", "text")
# The fields of those sections that act only while a stage trains (regularisers: no weight's
# shape and no inference result depends on them), so each stage may take its own.
TRAINING_ONLY_FIELDS = ("transformer.dropout", "transformer.cond_drop_prob",
                        "transformer.res_cond_drop_prob")
EVALUATOR_FORMAT = "tcat2m-evaluator/1"


# ---------------------------------------------------------------------------------------------
# the config file


def run_config_dict(config: Config) -> dict[str, Any]:
    """What `W/config.json` holds for the generator's stages: the config without its
    `evaluator` section (the evaluator keeps its own, `W/evaluator/config.json`), so that
    changing how an evaluator trains never blocks resuming the generator."""
    return {k: v for k, v in config.to_dict().items() if k != "evaluator"}


def check_or_write_config(workdir: str | Path, config_dict: dict[str, Any], *,
                          may_differ: Sequence[str] = (), defaults: dict[str, Any] | None = None,
                          sections: Sequence[str] | None = None) -> None:
    """Write `workdir/config.json`, or check that an existing one matches `config_dict`.

    `may_differ` lists dotted fields (e.g. `"vq_train.num_steps"`) that a resumed run may change;
    the file is then updated to the new values. Any other difference raises `ValueError` naming
    the fields, so a run is never silently resumed under another configuration. `defaults`
    (e.g. `Config().to_dict()`): a field the saved file lacks counts as its default there (a
    file written before the field existed); the file is then rewritten with it. `sections`:
    only these top-level sections are compared (the file still records the whole config).
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / "config.json"
    new = json.loads(json.dumps(config_dict))  # tuples -> lists, as stored
    if path.exists():
        try:
            old = json.loads(path.read_text())
            if not isinstance(old, dict):
                raise ValueError(f"expected a JSON object, got {type(old).__name__}")
        except RecursionError:
            raise ValueError(f"{path}: not valid JSON (nested too deeply); remove it or use "
                             "another --workdir") from None
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: not valid JSON ({e}); remove it or use another --workdir")\
                from None
        compared = (old, new) if sections is None else (_sections(old, sections),
                                                        _sections(new, sections))
        diffs = config_differences(*compared, ignore=may_differ, defaults=defaults)
        if diffs:
            raise ValueError(
                f"{path}: the run in {workdir} was started with a different config "
                f"({describe_differences(diffs, 'saved', 'given', limit=8)}); resume with the "
                "same config or choose a new --workdir")
        if old == new:
            return
    fs.write_text(path, json.dumps(new, indent=2, sort_keys=True) + "\n")


def _sections(d: dict[str, Any], sections: Iterable[str]) -> dict[str, Any]:
    return {k: d[k] for k in sections if k in d}


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text())
    except RecursionError:
        raise ValueError(f"{path}: not valid JSON (nested too deeply); {what}") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e}); {what}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(value).__name__}; {what}")
    return value


def stage_record(workdir: str | Path, stage: str) -> Path:
    """`W/<stage>/config.json`: the config the stage was started with."""
    return Path(workdir) / stage / "config.json"


def _stage_config_dict(workdir: Path, stage: str) -> tuple[dict[str, Any], Path] | None:
    """What `stage` was trained (or started) with: its record, else its `final/config.json`
    (a run written before the records, or an import), else None."""
    for path in (stage_record(workdir, stage), workdir / stage / "final" / "config.json"):
        if path.is_file():
            return _read_json(path, f"the {stage} stage's config is damaged: train the stage "
                                    "again in a new --workdir"), path
    return None


def stage_sections(stage: str, config: Config) -> tuple[str, ...]:
    """The sections `stage` reads with `config`: `STAGE_SECTIONS`, but the masked stage with its
    own `mask_train` does not read `transformer_train` (so a run whose `transformer_train` was
    set resumes its masked stage, where `--set transformer_train...` is refused)."""
    own = STAGE_SECTIONS[stage]
    if stage != "vq" and config.stage_train_section(stage) == "mask_train":
        return tuple(k for k in own if k != "transformer_train")
    return own


def check_stage_config(workdir: str | Path, stage: str, config: Config) -> None:
    """Before training `stage` ("vq", "mask", "res", "length") in `workdir`: `ValueError`
    naming the fields when the sections the stage depends on differ from those it was started
    with (but the steps and the bookkeeping, `RESUMABLE_FIELDS`), or when a section that shapes
    the models differs from another trained stage's. Then records the config in
    `W/<stage>/config.json` and `W/config.json` (the run's config: the given one, with the
    tokenizer's own sections)."""
    workdir = Path(workdir)
    if stage not in STAGE_SECTIONS:
        raise ValueError(f"stage: expected one of {sorted(STAGE_SECTIONS)}, got {stage!r}")
    given = json.loads(json.dumps(run_config_dict(config)))
    defaults = config_defaults()
    own = stage_sections(stage, config)
    record = stage_record(workdir, stage)
    started = None
    if record.is_file():
        started = (_read_json(record, "remove it to start the stage afresh"), record)
    elif (workdir / stage / "checkpoints").is_dir() and (workdir / "config.json").is_file():
        started = (_read_json(workdir / "config.json", "restore it or use another --workdir"),
                   workdir / "config.json")  # a run started before the stage records
    if started is not None:
        diffs = config_differences(_sections(started[0], own), _sections(given, own),
                                   ignore=RESUMABLE_FIELDS, defaults=defaults)
        if diffs:
            raise ValueError(
                f"{started[1]}: the {stage} stage in {workdir} was started with a different "
                f"config ({describe_differences(diffs, 'saved', 'given', limit=8)}); resume "
                "with the same config or choose a new --workdir")
    for other in STAGE_SECTIONS:
        found = None if other == stage else _stage_config_dict(workdir, other)
        if found is None:
            continue
        shared = [k for k in MODEL_SECTIONS if k in own and k in STAGE_SECTIONS[other]]
        diffs = config_differences(_sections(found[0], shared), _sections(given, shared),
                                   ignore=TRAINING_ONLY_FIELDS, defaults=defaults)
        if diffs:
            raise ValueError(
                f"{found[1]}: the {other} stage of {workdir} was trained with other "
                f"{'/'.join(sorted({d[0].split('.')[0] for d in diffs}))} settings than the "
                f"{stage} stage is given ({describe_differences(diffs, other, 'given', limit=8)})"
                f"; give the {stage} stage the same, or train it in a new --workdir")
    _write_json(record, given)
    run = dict(given)
    vq = _stage_config_dict(workdir, "vq") if stage != "vq" else None
    if vq is not None:  # the tokenizer's own sections stay the tokenizer's
        run.update(_sections(vq[0], ("tcc", "vq_train")))
    _write_json(workdir / "config.json", run)


def _write_json(path: Path, value: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(value, indent=2, sort_keys=True) + "\n"
    if path.is_file() and path.read_text() == text:
        return
    fs.write_text(path, text)


def config_differences(a: dict[str, Any], b: dict[str, Any], *, ignore: Sequence[str] = (),
                       defaults: dict[str, Any] | None = None) -> list[tuple[str, Any, Any]]:
    """`(dotted field, value in a, value in b)` for every field where two config dicts differ
    (`"<missing>"` for a field one lacks, unless `defaults` has it: then its default), except
    the dotted fields in `ignore`."""
    defaults = json.loads(json.dumps(defaults)) if defaults is not None else None
    return [d for d in _diff(a, b, "", defaults) if d[0] not in ignore]


def describe_differences(diffs: Sequence[tuple[str, Any, Any]], a: str, b: str, *,
                         limit: int) -> str:
    """`config_differences` as text: "field: A value, B value; ..." for the first `limit`,
    then "(and N more)"."""
    text = "; ".join(f"{k}: {a} {x!r}, {b} {y!r}" for k, x, y in diffs[:limit])
    return text + (f" (and {len(diffs) - limit} more)" if len(diffs) > limit else "")


_MISSING = "<missing>"


def _diff(a: Any, b: Any, prefix: str, defaults: Any) -> list[tuple[str, Any, Any]]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}.{k}" if prefix else str(k)
            default = defaults.get(k, _MISSING) if isinstance(defaults, dict) else _MISSING
            out += _diff(a.get(k, default), b.get(k, default), key,
                         None if default is _MISSING else default)
        return out
    return [] if a == b else [(prefix, a, b)]


def config_defaults() -> dict[str, Any]:
    """The default `Config` as a dict: what a config file written before a field existed has."""
    return Config().to_dict()


def read_run_config(run_dir: str | Path) -> Config:
    """The `Config` of `RUN/config.json` (no model is loaded); errors name the file."""
    if not (Path(run_dir) / "config.json").is_file():
        raise FileNotFoundError(f"{run_dir}: not a tcat2m run directory (no config.json)")
    return read_config_json(Path(run_dir) / "config.json", what="run config")


def read_final_config(final: Path, stage: str) -> Config:
    """The `Config` of `final/config.json` of `stage`; `ValueError` naming the file otherwise."""
    return read_config_json(final / "config.json", what=f"{stage} stage config")


def check_stage_configs(run_dir: str | Path, config: Config) -> None:
    """ValueError when a trained stage's `final/config.json` differs from the run's config in
    a section that shapes its module (`MODEL_SECTIONS` it uses): the stage was trained for other
    sizes or limits than the run's config promises (e.g. `data.max_motion_length`). Training
    settings may differ between stages (`check_stage_config`)."""
    run_dir = Path(run_dir)
    # The evaluator's section is the evaluator stage's own (`W/evaluator/config.json`).
    expected = json.loads(json.dumps(run_config_dict(config)))
    for stage in ("vq", *STAGES):
        path = run_dir / stage / "final" / "config.json"
        if not path.is_file():
            continue  # a missing stage is reported by its loader
        try:
            saved = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            raise ValueError(f"{stage} stage: {path} is not valid JSON ({e}); the stage is "
                             "damaged: train it again") from None
        # The sections that shape the stage's module (its training settings are its own).
        shared = [k for k in MODEL_SECTIONS if k in STAGE_SECTIONS[stage]]
        diffs = config_differences(_sections(expected, shared), _sections(saved, shared),
                                   ignore=RESUMABLE_FIELDS + TRAINING_ONLY_FIELDS,
                                   defaults=config_defaults())
        if diffs:
            raise ValueError(
                f"{run_dir / 'config.json'} and {path} (the config the {stage} stage was trained "
                f"with) differ: {describe_differences(diffs, 'run', stage, limit=4)}; one of them "
                f"was edited: restore it, or retrain the {stage} stage in a new --workdir")


def _write_stage_files(final: Path, tree: Any, config: Config, extra: dict[str, Any]) -> None:
    save_final_state(final / "state", tree)
    fs.write_text(final / "config.json", json.dumps(config.to_dict(), indent=2, sort_keys=True))
    for name, value in extra.items():
        fs.write_text(fs.inside(final, name, what="stage file"), json.dumps(value))


# ---------------------------------------------------------------------------------------------
# the tokenizer


def vq_final_dir(workdir: str | Path) -> Path:
    return Path(workdir).absolute() / "vq" / "final"


def export_vq(workdir: str | Path, *, params, model_state, codebooks, step: int,
              config: Config) -> Path:
    """Write `W/vq/final/` (params, mean/std, codebooks, config.json, step.json) atomically;
    returns the directory."""
    tree = jax.device_get({"params": params, "model_state": model_state, "codebooks": codebooks})
    extra = {"step.json": {"step": int(jax.device_get(step))}}
    return write_final(vq_final_dir(workdir),
                       lambda final: _write_stage_files(final, tree, config, extra))


def vq_export_step(workdir: str | Path) -> int:
    """The training step `W/vq/final/` was exported at (part of the token cache's key)."""
    return int(json.loads((vq_final_dir(workdir) / "step.json").read_text())["step"])


def load_vq(workdir: str | Path):
    """`(model, codebooks)` of a trained tokenizer: `model` an `RVQVAE` in eval mode,
    `codebooks` its `CodebookState` (`codebooks.codebook [Q, K, D]` for `decode_codes`).

    `workdir` is a run directory (reads `W/vq/final`) or a `final` directory itself.
    """
    workdir = Path(workdir).absolute()
    final = workdir if (workdir / "state").is_dir() else vq_final_dir(workdir)
    if not (final / "state").is_dir() or not (final / "config.json").is_file():
        raise FileNotFoundError(f"{final}: no trained tokenizer (expected state/ and config.json"
                                " written at the end of `tcat2m train-vq`)")
    config = read_final_config(final, "vq")
    # Abstract build (no random initialisation): every array comes from the checkpoint, the
    # dropout streams are keyed from the seed.
    model = nnx.eval_shape(lambda: build_tokenizer(config))
    model_def, params, model_state = split_model(model)
    like = {"params": params, "model_state": model_state,
            "codebooks": jax.eval_shape(model.init_codebooks)}
    run = final.parent.parent
    tree = restore_final(final / "state", like, stage="vq",
                         fix=f"run `tcat2m train-vq --workdir {run} --data DATA` again to export "
                             "it anew from its checkpoints (or retrain in a new --workdir)")
    model = merge_model(model_def, tree["params"], tree["model_state"],
                        key=jax.random.key(config.vq_train.seed))
    model.eval()
    return model, tree["codebooks"]


def load_vq_config(workdir: str | Path) -> Config:
    final = vq_final_dir(workdir) / "config.json"
    if not final.is_file():
        raise FileNotFoundError(f"{final}: not found")
    return Config.from_dict(json.loads(final.read_text()))


# ---------------------------------------------------------------------------------------------
# the masked / residual transformers and the length estimator


def export_stage(workdir: str | Path, stage: str, *, params, model_state, step: int,
                 config: Config, text_dim: int, directory: Path | None = None) -> Path:
    """Write `W/<stage>/final/` (or `directory`, e.g. `best/`) atomically: params, other
    variables, config.json, meta.json."""
    tree = jax.device_get({"params": params, "model_state": model_state})
    meta = {"stage": stage, "step": int(jax.device_get(step)), "text_dim": int(text_dim)}
    final = Path(directory or Path(workdir) / stage / "final").absolute()
    return write_final(final, lambda d: _write_stage_files(d, tree, config, {"meta.json": meta}))


def load_stage(workdir: str | Path, stage: str, which: str = "final"):
    """The trained module of `stage` ("mask", "res", "length") in eval mode (`which`:
    "final", or "best" after training with an evaluator)."""
    final = Path(workdir).absolute() / stage / which
    if not (final / "state").is_dir() or not (final / "meta.json").is_file():
        raise FileNotFoundError(f"{final}: no trained {stage} stage (run `tcat2m train-{stage}` "
                                f"with --workdir {workdir})")
    config = read_final_config(final, stage)
    try:
        text_dim = json.loads((final / "meta.json").read_text())["text_dim"]
        if isinstance(text_dim, bool) or not isinstance(text_dim, int) or \
                not 1 <= text_dim <= 65536:
            raise ValueError(f"text_dim: expected an integer in [1, 65536], got {text_dim!r}")
    except RecursionError:
        raise ValueError(f"{stage} stage: {final / 'meta.json'} is damaged (JSON nested too "
                         "deeply); train the stage again") from None
    except (ValueError, TypeError, KeyError, UnicodeDecodeError) as err:
        raise ValueError(f"{stage} stage: {final / 'meta.json'} is damaged ({err!r}); train the "
                         "stage again") from None
    model = nnx.eval_shape(lambda: build_stage_model(stage, config, text_dim))
    model_def, params, model_state = split_model(model)  # abstract: no random initialisation
    like = {"params": params, "model_state": model_state}
    tree = restore_final(final / "state", like, stage=stage,
                         fix=f"run `tcat2m train-{stage} --workdir {Path(workdir)} --data DATA` "
                             "again to export it anew from its checkpoints (or retrain it)")
    model = merge_model(model_def, tree["params"], tree["model_state"], key=jax.random.key(0))
    model.eval()
    return model


# ---------------------------------------------------------------------------------------------
# the text encoder and the whole run


def text_encoder_for(config: Config):
    """The text encoder the run's config names (`config.text`)."""
    from tcat2m_jax.nn.text import text_encoder_from_config

    return text_encoder_from_config(config.text)


@dataclass(frozen=True, kw_only=True)
class Run:
    """The trained modules of a run directory (what `pipeline.Pipeline` is built from)."""

    config: Config
    vq_model: Any
    codebooks: Any  # CodebookState
    mask_model: Any
    res_model: Any
    length_model: Any  # None when the run has no length estimator
    text_encoder: Any


def load_run(run_dir: str | Path, *, text_encoder=None) -> Run:
    """The run in `run_dir` (after train-vq, train-mask, train-res; train-length optional),
    its stage configs checked against the run's; `text_encoder` replaces the configured one."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    config = read_run_config(run_dir)
    check_stage_configs(run_dir, config)
    vq_model, codebooks = load_vq(run_dir)
    length_model = None
    if (run_dir / "length" / "final").is_dir():
        length_model = load_stage(run_dir, "length")
    return Run(config=config, vq_model=vq_model, codebooks=codebooks,
               mask_model=load_stage(run_dir, "mask"), res_model=load_stage(run_dir, "res"),
               length_model=length_model,
               text_encoder=text_encoder if text_encoder is not None else text_encoder_for(config))


# ---------------------------------------------------------------------------------------------
# the self-trained evaluator


def weights_digest(params) -> str:
    """SHA-256 (16 hex) of the parameters, leaves in path order."""
    h = hashlib.sha256()
    leaves = jax.tree_util.tree_flatten_with_path(jax.device_get(params))[0]
    for path, leaf in sorted(leaves, key=lambda kv: jax.tree_util.keystr(kv[0])):
        h.update(jax.tree_util.keystr(path).encode())
        h.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return h.hexdigest()[:16]


def evaluator_final_dir(workdir: str | Path) -> Path:
    return Path(workdir).absolute() / "evaluator" / "final"


def export_evaluator(workdir: str | Path, *, params, step: int, config: Config, sizes,
                     mean, std, word_vectors: dict[str, Any], data_dir: Path) -> Path:
    """Write `W/evaluator/final/` atomically: state/ (params), mean.npy, std.npy, meta.json
    (format, `T2MEvaluator` sizes, word vectors, step, weights' SHA-256, dataset)."""
    params = jax.device_get(params)
    meta = {"format": EVALUATOR_FORMAT, "sizes": dict(sizes), "word_vectors": word_vectors,
            "max_text_len": config.evaluator.max_text_len, "step": int(jax.device_get(step)),
            "weights_sha256": weights_digest(params), "dataset": config.data.dataset,
            "data_dir": str(Path(data_dir).resolve())}

    def write(directory: Path) -> None:
        save_final_state(directory / "state", {"params": params})
        fs.save_npy(directory / "mean.npy", np.asarray(mean, np.float32))
        fs.save_npy(directory / "std.npy", np.asarray(std, np.float32))
        fs.write_text(directory / "meta.json", json.dumps(meta, indent=2, sort_keys=True))

    return write_final(evaluator_final_dir(workdir), write)


@dataclass(frozen=True, kw_only=True)
class EvaluatorRun:
    """A trained evaluator: `evaluator` (T2MEvaluator), its `mean` / `std` [F], `meta`."""

    evaluator: Any
    mean: np.ndarray
    std: np.ndarray
    meta: dict[str, Any]
    final_dir: Path

    @property
    def identity(self) -> dict[str, str]:
        """What a report names: the path and the weights' hash (comparable iff equal)."""
        return {"path": str(self.final_dir), "weights_sha256": self.meta["weights_sha256"],
                "word_vectors": self.meta["word_vectors"]["identity"]}

    def vectorizer(self, token_lists: Iterable[Sequence[str]]):
        """The `WordVectorizer` for captions made of `token_lists` ('word/POS')."""
        from tcat2m_jax.data.offline_vectors import caption_words, make_vectorizer

        return make_vectorizer(self.meta["word_vectors"], caption_words(token_lists))


def load_evaluator_run(workdir: str | Path) -> EvaluatorRun:
    """The evaluator of `W/evaluator/final/` (or of a `final` directory itself)."""
    from tcat2m_jax.nn.evaluator import T2MEvaluator

    workdir = Path(workdir).absolute()
    final = workdir if (workdir / "meta.json").is_file() else evaluator_final_dir(workdir)
    names = ("meta.json", "mean.npy", "std.npy", "state")
    missing = [n for n in names if not (final / n).exists()]
    if missing:
        raise FileNotFoundError(f"--evaluator-run {workdir}: no trained evaluator in {final} "
                                f"(missing {', '.join(missing)}); run `tcat2m train-evaluator "
                                f"--workdir {workdir}` first")
    try:
        meta = json.loads((final / "meta.json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{final / 'meta.json'}: not valid JSON ({e})") from None
    if meta.get("format") != EVALUATOR_FORMAT:
        raise ValueError(f"{final / 'meta.json'}: format {meta.get('format')!r}, expected "
                         f"{EVALUATOR_FORMAT!r} (written by `tcat2m train-evaluator`)")
    model = T2MEvaluator(**meta["sizes"], rngs=nnx.Rngs(0))
    model_def, params, model_state = split_model(model)
    tree = restore_final(final / "state", {"params": params}, stage="evaluator",
                         fix="train the evaluator again (`tcat2m train-evaluator`)")
    evaluator = merge_model(model_def, tree["params"], model_state)
    mean = np.load(final / "mean.npy", allow_pickle=False).astype(np.float32)
    std = np.load(final / "std.npy", allow_pickle=False).astype(np.float32)
    dim = meta["sizes"]["dim_pose"]
    if mean.shape != (dim,) or std.shape != (dim,) or np.any(std <= 0):
        raise ValueError(f"{final}: mean.npy / std.npy must be [{dim}] with std > 0, got "
                         f"{mean.shape} / {std.shape}")
    return EvaluatorRun(evaluator=evaluator, mean=mean, std=std, meta=meta, final_dir=final)
