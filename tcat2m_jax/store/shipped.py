"""Trained models that ship with the package: one tar per model, its SHA-256 checked before use.

    shipped_run(name="small-synth", *, cache_dir=None) -> Path   the run directory, verified
    pack_run(run_dir, out, *, report=None) -> dict               a run's final modules as a tar
    SHIPPED_MANIFEST                                             assets/models/models.json

`tcat2m_jax/assets/models/models.json` names each shipped model: its tar (beside it), the
tar's SHA-256 and size, the command that made it and its quality report. `shipped_run` checks
the tar against the manifest (a changed or truncated file is refused, naming it), then extracts
it once into `cache_dir/<name>-<sha256[:16]>/` (default `~/.cache/tcat2m-jax/models`; tar's
`data` filter: no absolute paths, links or devices) and returns that run directory, which
`tcat2m_jax.load` reads like any other.

A packed run holds only what `load` reads: `config.json`, each stage's `config.json` and
`final/` (tokenizer, masked and residual transformers, length estimator), plus the quality
report (`quality.json`) when given; no checkpoints, caches or evaluator.

    python -m tcat2m_jax.store.shipped RUN --out FILE.tar [--report quality.json]
"""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

from tcat2m_jax import fs
from tcat2m_jax.nn.text.base import file_digest

MODELS_DIR = Path(__file__).resolve().parent.parent / "assets" / "models"
SHIPPED_MANIFEST = MODELS_DIR / "models.json"
PACKED_STAGES = ("vq", "mask", "res", "length")


def shipped_models() -> dict[str, dict[str, Any]]:
    """The manifest: model name -> {"file", "sha256", "bytes", "command", "quality", ...}."""
    if not SHIPPED_MANIFEST.is_file():
        return {}
    return json.loads(SHIPPED_MANIFEST.read_text())


def _default_cache() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "tcat2m-jax" / "models"


def shipped_run(name: str = "small-synth", *, cache_dir: str | Path | None = None) -> Path:
    """The run directory of the shipped model `name`, its tar checked against the manifest's
    SHA-256 and extracted once into `cache_dir`."""
    models = shipped_models()
    if name not in models:
        known = ", ".join(sorted(models)) or "none"
        raise KeyError(f"shipped model {name!r}: not in {SHIPPED_MANIFEST} (shipped: {known})")
    entry = models[name]
    tar = MODELS_DIR / entry["file"]
    if not tar.is_file():
        raise FileNotFoundError(f"{tar}: the shipped model {name!r} is missing from the package")
    digest = file_digest(tar, length=64)
    if digest != entry["sha256"]:
        raise ValueError(f"{tar}: SHA-256 {digest} differs from the manifest's {entry['sha256']} "
                         f"({SHIPPED_MANIFEST}): the file was changed or truncated; reinstall "
                         "the package")
    cache = Path(cache_dir) if cache_dir is not None else _default_cache()
    target = cache / f"{name}-{digest[:16]}"
    if (target / ".sha256").is_file() and (target / ".sha256").read_text().strip() == digest:
        return target
    cache.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=cache))
    try:
        with tarfile.open(tar) as tf:
            tf.extractall(tmp, filter="data")
        (tmp / ".sha256").write_text(digest + "\n")
        shutil.rmtree(target, ignore_errors=True)
        tmp.rename(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _packed_files(run_dir: Path) -> list[Path]:
    files = [run_dir / "config.json"]
    for stage in PACKED_STAGES:
        d = run_dir / stage
        if not (d / "final").is_dir():
            if stage == "length":
                continue
            raise FileNotFoundError(f"{d / 'final'}: not found; train the {stage!r} stage first")
        if (d / "config.json").is_file():
            files.append(d / "config.json")
        files += sorted(p for p in (d / "final").rglob("*") if p.is_file())
    if not files[0].is_file():
        raise FileNotFoundError(f"{files[0]}: not found; {run_dir} is not a run directory")
    return files


def pack_run(run_dir: str | Path, out: str | Path, *, report: str | Path | None = None
             ) -> dict[str, Any]:
    """Write the trained run `run_dir` (its final modules and configs, `quality.json` from
    `report`) to the tar `out`, reproducibly (sorted names, zero times and owners). Returns
    {"file", "sha256", "bytes", "files"}."""
    run_dir, out = Path(run_dir), Path(out)
    files = _packed_files(run_dir)

    def add(tf: tarfile.TarFile, name: str, data: bytes) -> None:
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode = len(data), 0, 0o644
        tf.addfile(info, io.BytesIO(data))

    with fs.replacing(out) as tmp, tarfile.open(tmp, "w", format=tarfile.PAX_FORMAT) as tf:
        for f in files:
            add(tf, f.relative_to(run_dir).as_posix(), f.read_bytes())
        if report is not None:
            add(tf, "quality.json", Path(report).read_bytes())
    return {"file": out.name, "sha256": file_digest(out, length=64), "bytes": out.stat().st_size,
            "files": len(files) + (report is not None)}


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m tcat2m_jax.store.shipped",
                                description="Pack a trained run's final modules into a tar.")
    p.add_argument("run", help="the run directory (trained vq, mask, res; length optional)")
    p.add_argument("--out", required=True, help="the tar to write")
    p.add_argument("--report", default=None, help="a quality report to include (quality.json)")
    args = p.parse_args(argv)
    try:
        print(json.dumps(pack_run(args.run, args.out, report=args.report), indent=1))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
