"""Read `torch.save` checkpoints and TorchScript archives as numpy, without torch, safely.

    read_torch_file(path) -> the saved object: dicts (a state_dict an `OrderedDict` with its
        `_metadata`), lists, tuples, str, int, float, bool, None, `collections.Counter` and
        `np.ndarray` (every tensor rebuilt from its storage)
    torchscript_tensors(obj) -> {"a.b.weight": array}  (the tensors of a TorchScript module tree)
    CheckpointError (ValueError): any file that cannot be read this way, with the file named

Format (what torch >= 1.6 writes; read off archives that torch 2.13 wrote, see
tests/fixtures/README.md): a zip whose entries share one top-level folder (`archive/`, or the
file's stem), holding `data.pkl` (the pickled object), `data/<key>` (raw bytes of each storage),
`byteorder` ("little" or "big"; absent in old archives: little) and `version`. A TorchScript
archive (`torch.jit.save`, e.g. OpenAI's CLIP `ViT-B-32.pt`) has the same `data.pkl` + `data/`,
plus `code/` and `constants.pkl`; its `data.pkl` pickles the module tree as objects of
`__torch__.*` classes whose attributes hold the parameters.

Safety: `data.pkl` is read by an unpickler whose `find_class` allows only what a tensor
checkpoint and the official trainers' bookkeeping need, and maps each to a stand-in defined here
(no torch or other module is ever imported): `torch._utils._rebuild_tensor_v2` /
`_rebuild_parameter` (numpy rebuild), `collections.OrderedDict` (state_dicts, `_metadata`
included), `collections.Counter` (a learning-rate scheduler's `milestones`; rebuilt by
`_counter` from the plain dict its pickle holds), `torch.<T>Storage` (dtype markers, resolved by
`persistent_load`), `argparse.Namespace` and TorchScript `__torch__.*` classes (plain attribute
bags: the pickled attributes are stored as a dict, no code of the class runs), and
`torch.jit._pickle.build_*list` / `restore_type_tag` (plain lists). Anything else is refused with
a `CheckpointError` naming the file and the global ("refused to load os.system"), before any
object of it is created. The list, and why each entry is safe: docs/official_import.md
("What the checkpoint reader accepts").
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import ml_dtypes
import numpy as np

# torch's legacy (pre-1.6, non-zip) format starts with a pickled magic number.
_LEGACY_MAGIC = b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19"

STORAGE_DTYPES: dict[str, np.dtype] = {
    "FloatStorage": np.dtype(np.float32),
    "HalfStorage": np.dtype(np.float16),
    "BFloat16Storage": np.dtype(ml_dtypes.bfloat16),
    "DoubleStorage": np.dtype(np.float64),
    "LongStorage": np.dtype(np.int64),
    "IntStorage": np.dtype(np.int32),
    "ShortStorage": np.dtype(np.int16),
    "CharStorage": np.dtype(np.int8),
    "ByteStorage": np.dtype(np.uint8),
    "BoolStorage": np.dtype(np.bool_),
}


class CheckpointError(ValueError):
    """A checkpoint that cannot be read as tensors (unsafe, corrupt, or of another format)."""


class AttributeBag(dict):
    """A pickled object (`argparse.Namespace`, a TorchScript module) kept as its attributes.

    `type_name` is the pickled class, e.g. "argparse.Namespace" or "__torch__.model.CLIP".
    """

    type_name = "object"

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots) pickles
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{self.type_name}: unexpected pickled state "
                                         f"{type(state).__name__}")
        self.update(state)

    def __reduce__(self):  # never pickled back; keeps `copy` from calling the class
        return (dict, (dict(self),))


def _bag_class(type_name: str) -> type:
    return type(type_name.rsplit(".", 1)[-1], (AttributeBag,), {"type_name": type_name})


class _StorageType:
    """Stand-in for `torch.<T>Storage` in a persistent id: just its dtype."""

    def __init__(self, name: str):
        self.name = name
        self.dtype = STORAGE_DTYPES[name]


class _Storage:
    def __init__(self, data: np.ndarray, key: str):
        self.data = data  # 1-D, the storage's elements
        self.key = key


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    """torch's tensor rebuild, as numpy: a (copied, contiguous) strided view of the storage."""
    if not isinstance(storage, _Storage):
        raise pickle.UnpicklingError("tensor without a storage")
    size, stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)
    offset = int(storage_offset)
    if len(size) != len(stride) or any(s < 0 for s in size) or any(s < 0 for s in stride):
        raise pickle.UnpicklingError(f"tensor with size {size} and stride {stride}")
    data = storage.data
    if 0 in size:
        return np.zeros(size, data.dtype)
    last = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True))
    if offset < 0 or last >= data.size:
        raise pickle.UnpicklingError(
            f"tensor (offset {offset}, size {size}, stride {stride}) reaches element {last} of "
            f"storage data/{storage.key}, which holds {data.size}")
    item = data.dtype.itemsize
    view = np.lib.stride_tricks.as_strided(data[offset:], shape=size,
                                           strides=tuple(s * item for s in stride),
                                           writeable=False)
    return np.array(view)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, *state):
    return data


def _build_list(*items):
    return list(items[0]) if len(items) == 1 and isinstance(items[0], list) else list(items)


def _restore_type_tag(value, type_str=None):
    return value


_COUNTER_KEYS = (int, float, str)


def _counter(*args) -> collections.Counter:
    """`collections.Counter` as its pickle rebuilds it (`Counter.__reduce__` is `(Counter,
    (dict(self),))`; torch's MultiStepLR keeps `milestones` so): from one plain dict of number or
    string keys and number counts, copied with `dict.update` (no method of the argument runs)."""
    if len(args) > 1 or (args and type(args[0]) is not dict):
        raise pickle.UnpicklingError("collections.Counter rebuilt from "
                                     f"{', '.join(type(a).__name__ for a in args)}; expected "
                                     "one plain dict")
    counts = args[0] if args else {}
    for key, count in dict.items(counts):
        if type(key) not in _COUNTER_KEYS or type(count) not in (int, float):
            raise pickle.UnpicklingError(
                f"collections.Counter entry {type(key).__name__}: {type(count).__name__}; "
                "expected number or string keys and number counts")
    out = collections.Counter()
    dict.update(out, counts)
    return out


_ALLOWED: dict[tuple[str, str], Any] = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("collections", "Counter"): _counter,
    ("argparse", "Namespace"): _bag_class("argparse.Namespace"),
    **{("torch.jit._pickle", f"build_{k}list"): _build_list
       for k in ("int", "float", "bool", "double", "tensor")},
    ("torch.jit._pickle", "restore_type_tag"): _restore_type_tag,
}


class _Unpickler(pickle.Unpickler):
    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str, byteorder: str,
                 source: str):
        super().__init__(io.BytesIO(data))
        self.archive, self.prefix, self.byteorder, self.source = archive, prefix, byteorder, source
        self.storages: dict[str, _Storage] = {}

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        if module == "__torch__" or module.startswith("__torch__."):
            return _bag_class(f"{module}.{name}")
        raise CheckpointError(
            f"{self.source}: refused to load {module}.{name}: a checkpoint may hold only "
            "tensors, dicts, lists, tuples, numbers, strings and torch's bookkeeping "
            "(OrderedDict, Counter, Namespace); this file names another class or function, "
            "and it was not run")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {str(pid)[:80]}")
        kind, key, numel = pid[1], str(pid[2]), int(pid[4])
        if key not in self.storages:
            name = f"{self.prefix}data/{key}"
            try:
                raw = self.archive.read(name)
            except KeyError:
                raise pickle.UnpicklingError(f"storage {name} is missing") from None
            dtype = kind.dtype.newbyteorder("<" if self.byteorder == "little" else ">")
            if len(raw) < numel * dtype.itemsize:
                raise pickle.UnpicklingError(f"storage {name} holds {len(raw)} bytes, expected "
                                             f"{numel} x {dtype.itemsize}")
            data = np.frombuffer(raw, dtype, count=numel).astype(kind.dtype, copy=False)
            self.storages[key] = _Storage(data, key)
        return self.storages[key]


def _open(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as f:
            head = f.read(len(_LEGACY_MAGIC))
        if head == _LEGACY_MAGIC:
            raise CheckpointError(
                f"{path}: a legacy (pre-1.6, non-zip) torch file; only zip checkpoints are read "
                "(re-save it with torch >= 1.6: torch.save(torch.load(f), f))")
        raise CheckpointError(f"{path}: not a torch zip archive (torch.save / torch.jit.save "
                              "file); expected a .tar/.pth/.pt written by torch >= 1.6")
    try:
        return zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise CheckpointError(f"{path}: corrupt zip archive ({e})") from None


def _prefix(archive: zipfile.ZipFile, path: Path) -> str:
    pkls = [n for n in archive.namelist() if n.endswith("data.pkl") and n.count("/") <= 1]
    if len(pkls) != 1:
        raise CheckpointError(f"{path}: not a torch zip archive (expected one <name>/data.pkl, "
                              f"found {pkls[:3] or 'none'})")
    return pkls[0][: -len("data.pkl")]


def read_torch_file(path: str | Path) -> Any:
    """The object saved in `path` (`torch.save` zip or `torch.jit.save` archive), tensors as
    numpy arrays (their own dtype: float16/bfloat16 stay so); a state_dict stays an
    `OrderedDict` (with its `_metadata`), a scheduler's `milestones` a `collections.Counter`.
    Raises `CheckpointError` for anything else, or for a pickle that names a class outside the
    allowed set."""
    path = Path(path)
    with _open(path) as archive:
        prefix = _prefix(archive, path)
        names = set(archive.namelist())
        byteorder = "little"
        if f"{prefix}byteorder" in names:
            byteorder = archive.read(f"{prefix}byteorder").decode("ascii", "replace").strip()
            if byteorder not in ("little", "big"):
                raise CheckpointError(f"{path}: byteorder entry {byteorder!r}, expected "
                                      "'little' or 'big'")
        unpickler = _Unpickler(archive.read(f"{prefix}data.pkl"), archive, prefix, byteorder,
                               str(path))
        try:
            return unpickler.load()
        except CheckpointError:
            raise
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
                IndexError, KeyError, zipfile.BadZipFile) as e:
            raise CheckpointError(f"{path}: corrupt torch checkpoint ({e})") from None


def is_torchscript(obj: Any) -> bool:
    return isinstance(obj, AttributeBag) and obj.type_name.startswith("__torch__")


def torchscript_tensors(obj: AttributeBag, prefix: str = "") -> dict[str, np.ndarray]:
    """`{dotted.name: array}` of every tensor attribute in a TorchScript module tree (its
    parameters and buffers, plus any other tensor attribute a module keeps)."""
    out: dict[str, np.ndarray] = {}
    for name, value in obj.items():
        if isinstance(value, np.ndarray):
            out[prefix + name] = value
        elif is_torchscript(value):
            out.update(torchscript_tensors(value, f"{prefix}{name}."))
    return out


def tensors_of(obj: Any, source: str) -> dict[str, np.ndarray]:
    """The flat `{name: array}` of a state_dict-like object (a dict of arrays, or a
    TorchScript module); non-tensor entries are left out."""
    if is_torchscript(obj):
        return torchscript_tensors(obj)
    if not isinstance(obj, dict):
        raise CheckpointError(f"{source}: expected a state_dict (a dict of tensors), found "
                              f"{type(obj).__name__}")
    return {str(k): v for k, v in obj.items() if isinstance(v, np.ndarray)}


# ---------------------------------------------------------------------------------------------
# writing (tests, benchmarks, exports for PyTorch users): the same layout torch.save writes


_STORAGE_NAMES = {np.dtype(v).name: k for k, v in STORAGE_DTYPES.items()}


class Namespace(dict):
    """Written as an `argparse.Namespace` (the official checkpoints' `opt`)."""


class _Writer:
    """Protocol-2 pickle opcodes for the objects a checkpoint holds (written by hand, since the
    `torch.*` globals cannot be imported here)."""

    def __init__(self):
        self.out = bytearray(b"\x80\x02")
        self.storages: list[np.ndarray] = []

    def glob(self, module: str, name: str) -> None:
        self.out += b"c" + f"{module}\n{name}\n".encode()

    def save(self, obj) -> None:
        import struct

        out = self.out
        if obj is None:
            out += b"N"
        elif obj is True or obj is False:
            out += b"\x88" if obj else b"\x89"
        elif isinstance(obj, int):
            if -(2 ** 31) <= obj < 2 ** 31:
                out += b"J" + struct.pack("<i", obj)
            else:
                raw = obj.to_bytes((obj.bit_length() + 8) // 8, "little", signed=True)
                out += b"\x8a" + bytes([len(raw)]) + raw
        elif isinstance(obj, float):
            out += b"G" + struct.pack(">d", obj)
        elif isinstance(obj, str):
            raw = obj.encode("utf-8")
            out += b"X" + struct.pack("<I", len(raw)) + raw
        elif isinstance(obj, (np.ndarray, np.generic)):
            self.tensor(np.asarray(obj))
        elif isinstance(obj, (list, tuple)):
            out += b"(" if isinstance(obj, tuple) else b"]("
            for x in obj:
                self.save(x)
            out += b"t" if isinstance(obj, tuple) else b"e"
        elif isinstance(obj, Namespace):
            self.glob("argparse", "Namespace")
            out += b")\x81"
            self.items(obj)
            out += b"b"
        elif isinstance(obj, dict):
            if isinstance(obj, collections.OrderedDict):
                self.glob("collections", "OrderedDict")
                out += b")R"
            else:
                out += b"}"
            self.items(obj)
        else:
            raise TypeError(f"write_torch_file: cannot write a {type(obj).__name__}")

    def items(self, d: dict) -> None:
        self.out += b"}(" if isinstance(d, Namespace) else b"("
        for k, v in d.items():
            self.save(str(k))
            self.save(v)
        self.out += b"u"

    def tensor(self, a: np.ndarray) -> None:
        if a.dtype.name not in _STORAGE_NAMES:
            raise TypeError(f"write_torch_file: no torch storage for dtype {a.dtype}")
        a = np.ascontiguousarray(a)
        key = str(len(self.storages))
        self.storages.append(a)
        stride, acc = [], 1
        for n in reversed(a.shape):
            stride.insert(0, acc)
            acc *= n
        self.glob("torch._utils", "_rebuild_tensor_v2")
        self.out += b"(("
        self.save("storage")
        self.glob("torch", _STORAGE_NAMES[a.dtype.name])
        self.save(key)
        self.save("cpu")
        self.save(int(a.size))
        self.out += b"tQ"
        self.save(0)
        self.save(tuple(int(n) for n in a.shape))
        self.save(tuple(stride))
        self.save(False)
        self.glob("collections", "OrderedDict")
        self.out += b")RtR"


def write_torch_file(path: str | Path, obj: Any, *, archive: str = "archive") -> Path:
    """Write `obj` (dicts, OrderedDicts, `Namespace`s, lists, tuples, str, int, float, bool,
    None, `np.ndarray`) in the `torch.save` zip layout, loadable by `torch.load` and by
    `read_torch_file`."""
    path = Path(path)
    writer = _Writer()
    writer.save(obj)
    writer.out += b"."
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr(f"{archive}/data.pkl", bytes(writer.out))
        z.writestr(f"{archive}/byteorder", "little")
        for i, a in enumerate(writer.storages):
            z.writestr(f"{archive}/data/{i}", a.astype(a.dtype.newbyteorder("<")).tobytes())
        z.writestr(f"{archive}/version", "3\n")
    return path
