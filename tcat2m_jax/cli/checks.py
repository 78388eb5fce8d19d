"""Checks of command-line arguments, run before anything heavy is loaded.

`frames` and `seed` are argparse `type=` parsers; the other functions are called at the top of a
command, before a model or a dataset is read: input files and folders exist and are of the
expected kind, outputs can be written and replace nothing unless `--overwrite`, lengths fit the
run's config (read from `RUN/config.json` alone). Each failure is a `CLIError` naming the flag,
which `cli.main` prints as one line `tcat2m: error: ...` with exit code 2.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

from tcat2m_jax.config import (
    MAX_SEED,
    Config,
    DataConfig,
    check_fps,
    check_seed,
    read_config_json,
)


class CLIError(Exception):
    """A bad argument: printed as `tcat2m: error: ...` with exit code 2."""


# ---------------------------------------------------------------------------------------------
# argparse types


def _finite(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite {what}, got {text!r}")
    return value


def frames(text: str) -> float:
    """`--length` (argparse names the flag): a finite number of frames; the range is checked
    against the run's config by `lengths`."""
    return _finite(text, "number of frames")


def seed(text: str) -> int:
    """`--seed` (argparse names the flag): an integer in [0, 2**32 - 1]."""
    try:
        return check_seed(int(text), name="--seed")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, {MAX_SEED}], got "
                                         f"{text!r}") from None


def fps(text: str) -> float:
    """`--fps` (argparse names the flag): frames per second in (0, MAX_FPS]."""
    try:
        return check_fps(_finite(text, "number of frames per second"), name="value")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("value: ")) from None


def finite_float(text: str) -> float:
    """A finite number (argparse names the flag)."""
    return _finite(text, "number")


# The generation flags of `generate` / `edit` and the `Pipeline.settings` argument each sets.
GENERATION_FLAGS = {"time_steps": "steps", "cond_scale": "cond_scale",
                    "res_cond_scale": "res_cond_scale", "temperature": "temperature",
                    "topk_ratio": "topk_ratio", "choice_temperature": "choice_temperature"}


def generation_settings(args, config: Config) -> dict:
    """The `Pipeline.settings` overrides given on the command line, checked against the run's
    generation config before anything is loaded (errors name the flag)."""
    import dataclasses

    settings = {name: getattr(args, flag) for flag, name in GENERATION_FLAGS.items()
                if getattr(args, flag, None) is not None}
    for flag, name in GENERATION_FLAGS.items():
        if name in settings:
            try:
                dataclasses.replace(config.generation, **{name: settings[name]})
            except ValueError as e:
                detail = str(e).split(":", 1)[-1].strip()
                raise CLIError(f"--{flag.replace('_', '-')}: {detail}") from None
    return settings


# ---------------------------------------------------------------------------------------------
# inputs


def input_file(path: Path, flag: str, *, suffixes: Sequence[str] = (), hint: str = "") -> Path:
    """`path` if it is an existing file (with one of `suffixes`, when given)."""
    extra = f" ({hint})" if hint else ""
    if path.is_dir():
        raise CLIError(f"{flag} {path}: is a directory, expected a file{extra}")
    if not path.is_file():
        raise CLIError(f"{flag} {path}: file not found{extra}")
    if suffixes and path.suffix.lower() not in suffixes:
        raise CLIError(f"{flag} {path}: expected a {' / '.join(suffixes)} file{extra}")
    return path


def input_dir(path: Path, flag: str, *, hint: str = "") -> Path:
    """`path` if it is an existing directory."""
    if not path.is_dir():
        extra = f" ({hint})" if hint else ""
        raise CLIError(f"{flag} {path}: directory not found{extra}")
    return path


def float_array(path: Path, flag: str):
    """The `.npy` array of real floats in `path` (`formats.npy.read_float_array`)."""
    from tcat2m_jax.formats.npy import check_magnitude, read_float_array

    input_file(path, flag, suffixes=(".npy",))
    try:
        value = read_float_array(path, what=flag)
        check_magnitude(value, path, what=flag)
        return value
    except ValueError as e:
        raise CLIError(str(e)) from None


def run_config(run: Path) -> Config:
    """`--run`: a run directory; its `config.json` (no model is loaded)."""
    input_dir(run, "--run", hint="a trained run: the --workdir of the training commands")
    if not (run / "config.json").is_file():
        raise CLIError(f"--run {run}: not a tcat2m run directory (no config.json)")
    try:
        return read_config_json(run / "config.json", what="--run config")
    except ValueError as e:
        raise CLIError(str(e)) from None


def lengths(values: Sequence[float] | None, count: int, data: DataConfig, *,
            long: bool) -> list[float] | None:
    """`--length` for `count` prompts: one for all or one each (one each with `--long`),
    every value within the run's [min, max] motion length."""
    if long and (values is None or len(values) != count):
        raise CLIError(f"--long: expected one --length per prompt ({count}), got "
                       f"{0 if values is None else len(values)}")
    if values is None:
        return None
    values = list(values)
    if len(values) == 1:
        values = values * count
    if len(values) != count:
        raise CLIError(f"--length: expected 1 or {count} values, got {len(values)}")
    for v in values:
        try:
            data.check_frames(v, name="--length")
        except ValueError as e:
            raise CLIError(str(e)) from None
    return values


def coordinator(text: str) -> tuple[str, int]:
    """`--coordinator HOST:PORT` -> (host, port); CLIError naming the flag otherwise."""
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise CLIError(f"--coordinator {text!r}: expected HOST:PORT (e.g. 10.0.0.1:1234)")
    return host, int(port)


def wait_for_coordinator(host: str, port: int, timeout: float, *, flag: str) -> None:
    """Return once a TCP connection to `host:port` opens; CLIError naming the address after
    `timeout` seconds of refused or unanswered tries."""
    import socket
    import time

    deadline = time.monotonic() + timeout
    last: OSError | None = None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            with socket.create_connection((host, port), timeout=min(left, 5.0)):
                return
        except OSError as e:
            last = e
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
    reason = f" ({last.strerror or last})" if last is not None else ""
    raise CLIError(f"{flag} {host}:{port}: not reachable within {timeout:g} s{reason}; is "
                   "process 0 running there, and the port open?")


# ---------------------------------------------------------------------------------------------
# outputs


def output_dir(path: Path, flag: str = "--out") -> Path:
    """`path` if it is, or can be made, a writable directory."""
    from tcat2m_jax.export.folder import check_output_dir

    try:
        return check_output_dir(path, name=flag)
    except OSError as e:
        raise CLIError(str(e)) from None


def bundle(path: Path, texts: Sequence[str], *, prefix: str, render: bool,
           overwrite: bool, formats=None) -> Path:
    """`--out` of generate/edit: a writable folder in which the motions' files replace nothing
    (unless `overwrite`) and whose `index.json`, if any, can be merged."""
    from tcat2m_jax.export.folder import check_bundle

    if formats is None:
        formats = ("npy",) + ("gif",) * render + ("bvh",)
    try:
        check_bundle(path, texts, prefix=prefix, formats=formats, name="--out",
                     overwrite=overwrite)
    except (OSError, ValueError) as e:
        raise CLIError(str(e)) from None
    return path


def output_file(path: Path, flag: str, *, suffixes: Sequence[str], overwrite: bool) -> Path:
    """`path` if a file with one of `suffixes` can be written there, replacing none unless
    `overwrite`."""
    if path.is_dir() and not path.is_symlink():
        raise CLIError(f"{flag} {path}: is a directory, expected a {' / '.join(suffixes)} file "
                       "name")
    if path.suffix.lower() not in suffixes:
        raise CLIError(f"{flag} {path}: expected a {' / '.join(suffixes)} file name")
    from tcat2m_jax import fs

    if fs.taken(path) and not overwrite:  # a symlink counts (and is replaced, never followed)
        raise CLIError(f"{flag} {path}: exists; pass --overwrite to replace it")
    output_dir(path.parent, flag)
    return path


def video_support(flag: str) -> None:
    """MP4 output needs the `video` extra (imageio + its ffmpeg binary)."""
    import importlib.util

    if importlib.util.find_spec("imageio") is None or \
            importlib.util.find_spec("imageio_ffmpeg") is None:
        raise CLIError(f"{flag}: writing .mp4 needs the video extra "
                       "(pip install \"tcat2m-jax[video]\"); or write a .gif")
