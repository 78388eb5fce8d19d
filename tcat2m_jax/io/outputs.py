"""The output folder of `generate` / `edit`: file names, no silent overwrite, a merged index.

    OUT/PREFIXii_SLUG.npy          features [T, F]
    OUT/PREFIXii_SLUG_joints.npy   joints [T, J, 3]
    OUT/PREFIXii_SLUG.gif          animation (unless render=False)
    OUT/PREFIXii_SLUG.bvh          BVH (unless bvh=False)
    OUT/index.json                 one entry per motion ever written here (text, frames, files;
                                   `tcat2m export` adds its entries too)

The names are a function of the texts, so a command can check them before it generates
anything (`check_outputs`). A file that exists is never replaced unless `overwrite=True`
(`--overwrite`); `index.json` is merged: entries of other files are kept, entries of the files
written now are replaced.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

INDEX = "index.json"


def sample_stem(out_dir: str | Path, prefix: str, i: int, text: str) -> Path:
    """`OUT/PREFIXii_SLUG`: the common stem of the files of motion `i` of text `text`."""
    slug = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:40] or "motion"
    return Path(out_dir) / f"{prefix}{i:02d}_{slug}"


def bundle_files(out_dir: str | Path, texts: Sequence[str], *, prefix: str = "sample",
                 render: bool = True, bvh: bool = True, formats=None) -> list[Path]:
    """Every file (but `index.json`) that writing motions of `texts` into `out_dir` makes;
    `formats` (`io/motion_export.py`) replaces the `render` / `bvh` switches."""
    from tcat2m_jax.io.motion_export import export_files, parse_formats

    if formats is None:
        formats = ("npy",) + ("gif",) * render + ("bvh",) * bvh
    formats = parse_formats(formats)
    return [f for i, t in enumerate(texts)
            for f in export_files(sample_stem(out_dir, prefix, i, t), formats)]


def check_output_dir(out_dir: str | Path, *, name: str = "out") -> Path:
    """`out_dir` if it is, or can be made, a writable directory; a clear error otherwise."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{name} {out}: exists and is not a directory")
    existing = out
    while not existing.exists():  # the nearest folder that exists must let us create the rest
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(f"{name} {out}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(f"{name} {out}: {existing} is not writable")
    return out


def check_outputs(files: Sequence[Path], *, overwrite: bool, name: str = "out") -> None:
    """FileExistsError naming the files of `files` that exist, unless `overwrite`."""
    taken = [f for f in files if f.exists()]
    if taken and not overwrite:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise FileExistsError(f"{name}: {taken[0]} exists{more}; pass --overwrite "
                              "(overwrite=True) to replace, or choose another output folder")
    for f in taken:
        if f.is_dir():
            raise IsADirectoryError(f"{name}: {f} is a directory")


def read_index(out_dir: str | Path) -> list[dict]:
    """The entries of `OUT/index.json` ([] when there is none); an index that is not a JSON
    list of entries is refused (ValueError naming it), never replaced."""
    path = Path(out_dir) / INDEX
    if not path.exists():
        return []
    try:
        old = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e}); move it away or choose another "
                         "output folder") from None
    if not isinstance(old, list) or not all(isinstance(e, dict) for e in old):
        raise ValueError(f"{path}: expected a JSON list of entries; move it away or choose "
                         "another output folder")
    return old


# The keys of an index entry that name a file (`io/motion_export.py`).
_FILE_KEYS = ("features", "joints", "bvh", "smpl", "mesh", "glb", "animation", "video", "json")


def _files(entry: dict) -> set[str]:
    return {str(entry[k]) for k in _FILE_KEYS if entry.get(k)}


def merge_index(out_dir: str | Path, entries: list[dict]) -> list[dict]:
    """Write `OUT/index.json`: its entries of other files kept (an old entry naming a file of
    `entries` is replaced), then `entries`; returns all."""
    new = set().union(*(_files(e) for e in entries))
    merged = [e for e in read_index(out_dir) if not _files(e) & new] + list(entries)
    path = Path(out_dir) / INDEX
    tmp = path.with_name(INDEX + ".tmp")
    tmp.write_text(json.dumps(merged, indent=2))
    tmp.replace(path)
    return merged
