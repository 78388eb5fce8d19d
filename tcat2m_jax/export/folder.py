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
written now are replaced. Every file is written through `tcat2m_jax.fs`: a symlink at a file's
name counts as a file that exists, and with `overwrite` it is replaced, never followed; a name
that would leave OUT (a `prefix` holding `/` or `..`) or a folder inside OUT that is a symlink
is refused.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

from tcat2m_jax import fs

INDEX = "index.json"


def sample_stem(out_dir: str | Path, prefix: str, i: int, text: str) -> Path:
    """`OUT/PREFIXii_SLUG`: the common stem of the files of motion `i` of text `text`;
    ValueError when `prefix` would put it elsewhere than in OUT (a `/`, `..`, NUL)."""
    if not isinstance(prefix, str) or "/" in prefix or "\\" in prefix or "\x00" in prefix \
            or prefix.startswith("."):
        raise ValueError(f"prefix {prefix!r}: expected a plain file-name prefix (no '/', '\\', "
                         "NUL or leading '.')")
    slug = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:40] or "motion"
    return fs.inside(out_dir, f"{prefix}{i:02d}_{slug}", what="prefix")


def bundle_files(out_dir: str | Path, texts: Sequence[str], *, prefix: str = "sample",
                 render: bool = True, bvh: bool = True, formats=None) -> list[Path]:
    """Every file (but `index.json`) that writing motions of `texts` into `out_dir` makes;
    `formats` (`export/__init__.py`) replaces the `render` / `bvh` switches."""
    from tcat2m_jax.export import export_files, parse_formats

    if formats is None:
        formats = ("npy",) + ("gif",) * render + ("bvh",) * bvh
    formats = parse_formats(formats)
    return [f for i, t in enumerate(texts)
            for f in export_files(sample_stem(out_dir, prefix, i, t), formats)]


def check_bundle(out_dir: str | Path, texts: Sequence[str], *, overwrite: bool,
                 name: str = "out", prefix: str = "sample", formats=None) -> Path:
    """Everything `Motions.save` checks before it writes: OUT is (or can be made) a folder,
    none of the motions' files exists unless `overwrite`, none leaves OUT, and its
    `index.json` (if any) can be merged. Returns OUT."""
    out = check_output_dir(out_dir, name=name)
    check_outputs(bundle_files(out, texts, prefix=prefix, formats=formats), name=name,
                  overwrite=overwrite, root=out)
    read_index(out)
    return out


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


def check_outputs(files: Sequence[Path], *, overwrite: bool, name: str = "out",
                  root: str | Path | None = None) -> None:
    """FileExistsError naming the files of `files` that exist (a symlink counts), unless
    `overwrite`; with `root`, ValueError for a file outside it or under a symlinked folder."""
    if root is not None:
        for f in files:
            try:
                rel = Path(f).relative_to(root)
            except ValueError:
                raise ValueError(f"{name}: {f} is outside {root}") from None
            fs.inside(root, rel, what=name)
    taken = [f for f in files if fs.taken(f)]
    if taken and not overwrite:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise FileExistsError(f"{name}: {taken[0]} exists{more}; pass --overwrite "
                              "(overwrite=True) to replace, or choose another output folder")
    for f in taken:
        if f.is_dir() and not f.is_symlink():
            raise IsADirectoryError(f"{name}: {f} is a directory")


def read_index(out_dir: str | Path) -> list[dict]:
    """The entries of `OUT/index.json` ([] when there is none); an index that is not a JSON
    list of entries is refused (ValueError naming it), never replaced."""
    path = Path(out_dir) / INDEX
    if path.is_symlink():
        raise ValueError(f"{path}: is a symlink; refusing to read or replace it (move it away "
                         "or choose another output folder)")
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


# The keys of an index entry that name a file (`export/__init__.py`).
_FILE_KEYS = ("features", "joints", "bvh", "smpl", "mesh", "glb", "animation", "video", "json")


def _files(entry: dict) -> set[str]:
    return {str(entry[k]) for k in _FILE_KEYS if entry.get(k)}


def merge_index(out_dir: str | Path, entries: list[dict]) -> list[dict]:
    """Write `OUT/index.json`: its entries of other files kept (an old entry naming a file of
    `entries` is replaced), then `entries`; returns all."""
    new = set().union(*(_files(e) for e in entries))
    merged = [e for e in read_index(out_dir) if not _files(e) & new] + list(entries)
    fs.write_text(Path(out_dir) / INDEX, json.dumps(merged, indent=2))
    return merged
