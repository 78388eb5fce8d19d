"""PyTorch state_dicts read as flat `{name: np.ndarray}` dicts, without torch or Flax.

    load_state_dict(path, key=None, prefix="") -> {name: array}
    require(state, name, shape=None, source=...) -> array (a clear error naming the key)

Supported: `.npz` (name -> array, e.g. exported once with numpy), and torch checkpoints
(`.pt`/`.pth`/`.tar`/`.ckpt`/`.bin`: `torch.save` zip archives and TorchScript archives), read by
the restricted, tensors-only reader of `formats/torch_zip.py` (torch is never imported, and a
pickle naming any other class is refused). The importers in `official/*.py` and the text
encoders in `nn/text/` map these names onto their parameter trees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcat2m_jax.formats.torch_zip import CheckpointError, read_torch_file, tensors_of

TORCH_SUFFIXES = (".pt", ".pth", ".tar", ".ckpt", ".bin")


def load_state_dict(path: str | Path, *, key: str | None = None,
                    prefix: str = "") -> dict[str, np.ndarray]:
    """Load a flat `{name: array}` dict.

    Args:
      path: `.npz`, or a torch checkpoint (`.pt`, `.pth`, `.tar`, `.ckpt`, `.bin`).
      key: the entry to read when the file wraps several state_dicts (torch: `{"vq_model":
        ..., "opt": ...}`; `.npz`: the names under `key.` or `key/`).
      prefix: keep only names starting with `prefix`, with the prefix removed
        (e.g. `"param/"` for the golden fixtures).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as f:
                raw = {k: f[k] for k in f.files}
        except (ValueError, OSError, EOFError) as e:
            raise CheckpointError(f"{path}: not a readable .npz ({e})") from None
        if key is not None:
            raw = _npz_entry(raw, key, path)
    elif path.suffix in TORCH_SUFFIXES:
        obj = read_torch_file(path)
        if key is not None:
            if not isinstance(obj, dict) or key not in obj:
                entries = sorted(map(str, obj)) if isinstance(obj, dict) else type(obj).__name__
                raise CheckpointError(f"{path}: no entry {key!r}; entries are {entries}")
            obj = obj[key]
        elif isinstance(obj, dict) and obj and not any(isinstance(v, np.ndarray)
                                                       for v in obj.values()):
            nested = sorted(str(k) for k, v in obj.items() if isinstance(v, dict))
            if nested:
                raise CheckpointError(f"{path}: holds several entries {nested}; pass key= to "
                                      "choose the state_dict")
        raw = tensors_of(obj, str(path))
    else:
        raise CheckpointError(f"{path}: expected a .npz or a torch checkpoint "
                              f"({'/'.join(TORCH_SUFFIXES)})")
    if prefix:
        raw = {k[len(prefix):]: v for k, v in raw.items() if k.startswith(prefix)}
    return raw


def _npz_entry(raw: dict[str, np.ndarray], key: str, path: Path) -> dict[str, np.ndarray]:
    for sep in (".", "/"):
        picked = {k[len(key) + 1:]: v for k, v in raw.items() if k.startswith(key + sep)}
        if picked:
            return picked
    tops = sorted({k.split("/")[0].split(".")[0] for k in raw})[:10]
    raise CheckpointError(f"{path}: no entry {key!r} (no names under '{key}.' or '{key}/'); "
                          f"top-level names are {tops}")


def require(state: dict[str, np.ndarray], name: str, shape: tuple[int, ...] | None = None,
            *, source: str = "state_dict") -> np.ndarray:
    """`state[name]`, with a clear error naming the key and the expected shape."""
    if name not in state:
        close = [k for k in state if k.split(".")[-1] == name.split(".")[-1]][:5]
        hint = f" (similar: {close})" if close else ""
        raise KeyError(f"{source}: missing key {name!r}{hint}")
    value = np.asarray(state[name])
    if shape is not None and tuple(value.shape) != tuple(shape):
        raise ValueError(f"{source}: key {name!r} has shape {tuple(value.shape)}, "
                         f"expected {tuple(shape)}")
    return value
