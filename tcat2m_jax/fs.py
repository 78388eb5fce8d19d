"""How the package touches the file system for what a user names: every output is written here,
and the inputs that could hang or flood memory are read here.

    inside(root, rel, what=...)         root/rel, refused if rel leaves root (absolute, `..`, NUL)
                                        or passes through a symlinked folder inside root
    taken(path)                         something is at path (a dangling symlink counts)
    replacing(path) -> tmp              context: write `tmp`, then it replaces `path` atomically
    write_bytes / write_text / save_npy / save_npz(path, ...)   through `replacing`
    make_dir(path)                      a folder, refused if a symlink stands at its name
    read_small_bytes(path, what, limit)  a regular file's bytes, at most `limit` (no FIFO, device)
    read_small_text(path, what, limit)  the same, as UTF-8 text
    DiskFullError, disk_full(error)     a write the file system refused for want of space
    free_space(path) -> str             '12.3 MiB free on FOLDER', for messages

Outputs are written to a fresh temporary name beside the target (created with O_EXCL, so no
file planted there is ever followed) and renamed over the target: a symlink at the target's
name is replaced by the new file, never written through, and an interrupted write leaves the
old file (or none), not half a file. Whether an existing target may be replaced at all is the
caller's decision (`export/folder.check_outputs`, `--overwrite`); this module only makes the write
itself safe. A write that runs out of space (ENOSPC, or numpy's "N requested and M written")
becomes one `DiskFullError` naming the target file and the free space; its temporary is removed,
so a full disk leaves no partial file. Folders the program composes inside an output folder are
never followed through a symlink; the output folder the user names may itself be one (their choice).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["DiskFullError", "disk_full", "format_bytes", "free_space", "inside", "make_dir",
           "read_small_bytes", "read_small_text", "replacing", "save_npy", "save_npz", "taken",
           "write_bytes", "write_text"]

DEFAULT_TEXT_LIMIT = 16 * 1024 * 1024  # bytes of one text input (a caption file, a prompt list)


class DiskFullError(OSError):
    """A write refused for want of space: `errno` ENOSPC, `filename` the file or folder, and a
    `strerror` that says the disk is full and how much is free."""

    def __init__(self, path: str | Path, detail: str = ""):
        message = f"the disk is full ({free_space(path)})"
        super().__init__(errno.ENOSPC, message + (f"; {detail}" if detail else ""), str(path))


def disk_full(error: BaseException) -> bool:
    """True for an error that says the file system ran out of space: ENOSPC / EDQUOT, numpy's
    short write ("N requested and M written"), or a message naming ENOSPC (orbax, TensorStore)."""
    if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(error)
    return "No space left on device" in text or "os_error_code='28'" in text or \
        (isinstance(error, OSError) and error.errno is None and " requested and " in text
         and text.rstrip().endswith("written"))


def free_space(path: str | Path) -> str:
    """'12.3 MiB free on /mount/point/folder': the free space of the file system holding `path` (its
    nearest existing parent), for messages."""
    folder = Path(path)
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return f"unknown space free on {folder}"
    return f"{format_bytes(free)} free on {folder}"


def format_bytes(n: int | float) -> str:
    """1536 -> '1.5 KiB'."""
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} bytes" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def taken(path: str | Path) -> bool:
    """True when anything is at `path`, a dangling symlink included (`Path.exists` says no)."""
    return os.path.lexists(path)


def inside(root: str | Path, rel: str | Path, *, what: str = "output") -> Path:
    """`root / rel`, refused (ValueError naming `what`) when `rel` is absolute, holds `..` or a
    NUL byte, or when a folder between `root` and the file is a symlink."""
    root, rel_text = Path(root), str(rel)
    if "\x00" in rel_text:
        raise ValueError(f"{what} {rel_text!r}: contains a NUL byte")
    rel_path = Path(rel_text)
    if rel_path.is_absolute() or ".." in rel_path.parts or not rel_path.parts:
        raise ValueError(f"{what} {rel_text!r}: expected a name inside {root}, not a path "
                         "that leaves it")
    folder = root
    for part in rel_path.parts[:-1]:
        folder = folder / part
        if folder.is_symlink():
            raise ValueError(f"{what} {root / rel_path}: {folder} is a symlink; refusing to "
                             "write through it")
    return root / rel_path


def make_dir(path: str | Path) -> Path:
    """`path` as a folder (parents made); a symlink or a file standing at its name is refused."""
    path = Path(path)
    if path.is_symlink():
        raise FileExistsError(f"{path}: is a symlink; refusing to write through it (move it "
                              "away)")
    if taken(path) and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary file beside `path`; when the block ends without an error it
    replaces `path` (a symlink there included, never followed); on an error it is removed."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        raise IsADirectoryError(f"{path}: is a directory, expected a file name")
    if path.parent.is_symlink() and not path.parent.is_dir():
        raise NotADirectoryError(f"{path}: {path.parent} is a dangling symlink")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name[:60]}.",
                                        suffix=f".tmp{path.suffix}")  # writers that go by suffix
    except OSError as e:
        if disk_full(e):
            raise DiskFullError(path, "nothing was written") from None
        raise
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if disk_full(e) and not isinstance(e, DiskFullError):
            raise DiskFullError(path, "the partial file was removed") from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()  # read once: os.umask sets it too, which threads must not race


def write_bytes(path: str | Path, data: bytes) -> Path:
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def save_npy(path: str | Path, array) -> Path:
    """`np.save` to exactly `path` (no `.npy` appended), through `replacing`."""
    import numpy as np

    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    return write_bytes(path, buffer.getvalue())


def save_npz(path: str | Path, **arrays) -> Path:
    """`np.savez` to exactly `path` (no `.npz` appended), through `replacing`."""
    import numpy as np

    with replacing(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return Path(path)


def read_small_text(path: str | Path, *, what: str, limit: int = DEFAULT_TEXT_LIMIT) -> str:
    """The UTF-8 text of the regular file `path` (`read_small_bytes`); ValueError naming `what`,
    the file and the byte when it is not UTF-8."""
    data = read_small_bytes(path, what=what, limit=limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {path}: not UTF-8 text (byte {e.start}: "
                         f"{data[e.start:e.start + 1]!r})") from None


def read_small_bytes(path: str | Path, *, what: str, limit: int = DEFAULT_TEXT_LIMIT) -> bytes:
    """The bytes of the regular file `path`, refused (ValueError naming `what` and the file)
    when it is a FIFO, a device or a folder, or holds more than `limit` bytes; FileNotFoundError
    when it is missing. Opened without blocking, so a FIFO with no writer does not hang."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except IsADirectoryError:
        raise ValueError(f"{what} {path}: is a directory, expected a text file") from None
    info = os.fstat(fd)
    if stat.S_ISDIR(info.st_mode) or not stat.S_ISREG(info.st_mode):
        os.close(fd)
        kind = "is a directory" if stat.S_ISDIR(info.st_mode) else \
            "not a regular file (a FIFO, device or socket)"
        raise ValueError(f"{what} {path}: {kind}; expected a text file")
    with os.fdopen(fd, "rb") as f:
        if info.st_size > limit:
            raise ValueError(f"{what} {path}: {info.st_size} bytes, expected at most {limit}")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"{what} {path}: more than {limit} bytes")
    return data
