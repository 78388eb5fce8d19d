"""Reading one `.npy` array of real floating-point numbers, with errors that name the file.

Motions, normalisation statistics and joint sequences are all plain `.npy` arrays of floats. Any
other content (an `.npz` archive under a `.npy` name, a pickled object, a truncated or random
file, a structured, complex, integer, boolean or string dtype) raises a `ValueError` that names
the file and says what it holds instead, never an AttributeError or TypeError from deep inside
numpy, and a complex array is never silently cut to its real part. A header that promises more
data than the file holds (a few bytes claiming 1e12 elements) is refused before numpy
allocates anything.

`MAX_ABS` (1e6) bounds the values a motion, a joint sequence or a normalisation file may hold:
features and joints are metres (KIT: millimetres), so a larger value is a damaged or hostile
file; finite but huge values (1e38) would overflow to inf once normalised or squared.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MAX_ABS = 1e6
MIN_STD = 1e-8  # the smallest entry of a Std.npy: (x - mean) / std stays finite for |x| <= MAX_ABS


def _check_npy_size(path: Path, what: str) -> None:
    """ValueError when the `.npy` header of `path` claims more bytes than the file holds."""
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            return  # not .npy (an .npz, random bytes): np.load says what it is
        f.seek(0)
        try:
            version = np.lib.format.read_magic(f)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)  # 3.0 differs only in encoding
            shape, _, dtype = read(f)
        except (ValueError, OSError, EOFError, SyntaxError) as e:
            raise ValueError(f"{what} {path}: not a readable .npy array (header: {e})") \
                from None
        if dtype.hasobject:
            return  # np.load refuses it (no pickles)
        need = int(np.prod(shape, dtype=object)) * dtype.itemsize
        have = path.stat().st_size - f.tell()
    if need > have:
        raise ValueError(f"{what} {path}: not a readable .npy array (its header claims shape "
                         f"{tuple(shape)}, {need} bytes of {dtype}, but the file holds {have}: "
                         "truncated or damaged)")


def check_magnitude(value: np.ndarray, path, *, what: str, max_abs: float = MAX_ABS) -> None:
    """ValueError naming `what` and the file (`path`; None: an array given in memory) when a
    value of `value` is NaN, inf or beyond +-`max_abs`."""
    where = what if path is None else f"{what} {path}"
    finite = np.isfinite(value)
    if not finite.all():
        raise ValueError(f"{where}: contains NaN or infinite values ({int((~finite).sum())})")
    peak = float(np.max(np.abs(value))) if value.size else 0.0
    if peak > max_abs:
        raise ValueError(f"{where}: holds a value of magnitude {peak:.3g}, expected at most "
                         f"{max_abs:g} (metres / millimetres)")


def read_float_array(path: str | Path, *, what: str = "array") -> np.ndarray:
    """The array in the `.npy` file `path`, of a real floating dtype (float16/32/64).

    `what` names the array in messages ("motion", "Std.npy", ...). FileNotFoundError when the
    file is missing; ValueError naming the file for anything else it cannot be.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: not found")
    _check_npy_size(path, what)
    try:
        value = np.load(path, allow_pickle=False)
    except MemoryError:
        raise ValueError(f"{what} {path}: too large to load") from None
    except (ValueError, OSError, EOFError) as e:  # truncated, random bytes, pickled objects
        raise ValueError(f"{what} {path}: not a readable .npy array ({e})") from None
    if isinstance(value, np.lib.npyio.NpzFile):
        keys = list(value.files)[:5]
        value.close()
        raise ValueError(f"{what} {path}: an .npz archive (arrays {keys}), expected one .npy "
                         "array")
    if not isinstance(value, np.ndarray) or not np.issubdtype(value.dtype, np.floating):
        dtype = getattr(value, "dtype", type(value).__name__)
        raise ValueError(f"{what} {path}: dtype {dtype}, expected an array of real floating-"
                         "point numbers")
    return value
