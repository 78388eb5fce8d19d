"""Checks of what an HTTP client sends, before any of it reaches the model.

Every function here is pure: bytes or decoded JSON in, a frozen request object out, or a
`RequestError` carrying the HTTP status and a one-line message naming the field and what was
expected. Nothing a client sends is ever used as a file path.

Arrays travel in one of two encodings (`encode_array` / `decode_array`):
- "base64" (the default of responses): `{"dtype": "float32", "shape": [T, F], "data": B64}`,
  the little-endian float32 bytes; exact and fast to encode and decode in any language;
- "lists": nested JSON lists of numbers (`[[...], ...]`), readable but ~20x slower to encode.
"""

from __future__ import annotations

import base64
import binascii
import ipaddress
import json
import math
import re
from dataclasses import dataclass

import numpy as np

from tcat2m_jax.config import MAX_SEED, DataConfig, check_seed

ENCODINGS = ("base64", "lists")
MOTION_ID = re.compile(r"[0-9a-f]{16}")


class RequestError(Exception):
    """A request the server refuses: `status` (4xx, or 503 when busy) and a one-line message."""

    def __init__(self, status: int, message: str, *, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = dict(headers or {})


@dataclass(frozen=True, kw_only=True)
class Limits:
    """What one request may ask for (the defaults of `tcat2m serve`)."""

    max_prompt_chars: int = 300
    max_samples: int = 8
    min_cond_scale: float = 0.0
    max_cond_scale: float = 20.0
    max_body_bytes: int = 16 * 1024 * 1024
    max_edit_frames: int = 2000  # frames of a motion sent to /api/edit

    def __post_init__(self):
        for name in ("max_prompt_chars", "max_samples", "max_body_bytes", "max_edit_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


# The old name of `cond_scale` in requests, accepted for one release (answers say so).
OLD_COND_SCALE = "guidance_scale"
COND_SCALE_RENAMED = (f"{OLD_COND_SCALE}: renamed cond_scale (the name of the CLI, the Python API "
                      f"and the config); the old name is accepted until the next release")


@dataclass(frozen=True, kw_only=True)
class _Guided:
    cond_scale: float | None  # classifier-free guidance of the masked transformer; None: the run's
    old_name: bool  # sent as `guidance_scale` (deprecated)

    @property
    def guidance_scale(self) -> float | None:
        """Deprecated: `cond_scale` (removed with the request field's old name)."""
        return self.cond_scale


@dataclass(frozen=True, kw_only=True)
class GenerateRequest(_Guided):
    prompt: str
    length: int | None  # frames (a multiple of the unit length), None: estimated
    seed: int | None  # None: the server picks one and returns it
    num_samples: int
    encoding: str


@dataclass(frozen=True, kw_only=True)
class EditRequest(_Guided):
    prompt: str
    start: int
    end: int
    seed: int | None
    encoding: str
    features: np.ndarray | None  # [T, F] sent by the client, or
    motion: tuple[str, int] | None  # (id, sample) of a motion this server generated


def parse_json_body(body: bytes, content_type: str | None) -> dict:
    """The JSON object of a request body; 415 for another content type, 400 for bad JSON."""
    kind = (content_type or "").split(";")[0].strip().lower()
    if kind != "application/json":
        raise RequestError(415, f"Content-Type: expected application/json, got "
                                f"{content_type or 'none'}")
    try:
        doc = json.loads(body.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise RequestError(400, "body: expected UTF-8 encoded JSON") from None
    except json.JSONDecodeError as e:
        raise RequestError(400, f"body: invalid JSON ({e})") from None
    except RecursionError:
        raise RequestError(400, "body: JSON nested too deeply") from None
    except ValueError as e:  # an integer of more digits than Python converts (4300)
        raise RequestError(400, f"body: invalid JSON ({' '.join(str(e).split()[:12])})") \
            from None
    if not isinstance(doc, dict):
        raise RequestError(400, f"body: expected a JSON object, got {type(doc).__name__}")
    return doc


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def host_allowed(host: str | None, allowed_names=()) -> bool:
    """Whether a request's `Host` header names this machine's loopback: an IP literal in
    127.0.0.0/8 or ::1 (`[::1]`), `localhost`, or one of `allowed_names` (case-insensitive),
    with an optional numeric port. Anything else, a name that merely starts with `127.`
    (`127.0.0.1.evil.example`, a DNS-rebinding name) included, is refused."""
    if not host or len(host) > 255 or any(c.isspace() or c in "/\\@?#" for c in host):
        return False
    name, port = host, ""
    if host.startswith("["):  # [IPv6]:port
        end = host.find("]")
        if end < 0:
            return False
        name, rest = host[1:end], host[end + 1:]
        if rest and not rest.startswith(":"):
            return False
        port = rest[1:]
        if rest == ":":
            return False
        try:
            return _port_ok(port) and ipaddress.IPv6Address(name).is_loopback
        except ValueError:
            return False
    if host.count(":") == 1:
        name, port = host.split(":")
        if not port:
            return False
    elif ":" in host:  # a bare IPv6 literal is not a valid Host
        return False
    if not _port_ok(port):
        return False
    name = name.lower()
    if name == "localhost" or name in {n.lower() for n in allowed_names}:
        return True
    try:
        return ipaddress.IPv4Address(name).is_loopback
    except ValueError:
        return False


def _port_ok(port: str) -> bool:
    return port == "" or (port.isascii() and port.isdigit() and len(port) <= 5
                          and int(port) <= 65535)


def _only(doc: dict, allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise RequestError(400, f"{unknown[0]}: unknown field (expected some of "
                                f"{', '.join(allowed)})")


def _prompt(doc: dict, limits: Limits) -> str:
    if "prompt" not in doc:
        raise RequestError(400, "prompt: required (a sentence describing the motion)")
    prompt = doc["prompt"]
    if not isinstance(prompt, str):
        raise RequestError(400, f"prompt: expected a string, got {type(prompt).__name__}")
    prompt = " ".join(prompt.split())
    if not prompt:
        raise RequestError(400, "prompt: expected a non-empty sentence")
    from tcat2m_jax.config import check_prompt

    try:
        check_prompt(prompt[:limits.max_prompt_chars + 1], name="prompt")
    except ValueError as e:
        if not str(e).startswith("prompt: expected a non-empty"):
            raise RequestError(400, str(e)) from None
        raise RequestError(400, "prompt: expected a non-empty sentence (it holds only "
                                "invisible characters)") from None
    if len(prompt) > limits.max_prompt_chars:
        raise RequestError(400, f"prompt: {len(prompt)} characters, expected at most "
                                f"{limits.max_prompt_chars}")
    return prompt


def _integer(doc: dict, name: str, default=None, *, lo: int | None = None,
             hi: int | None = None) -> int | None:
    value = doc.get(name, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise RequestError(400, f"{name}: expected an integer, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise RequestError(400, f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return value


def _seed(doc: dict) -> int | None:
    if doc.get("seed") is None:
        return None
    try:
        return check_seed(doc["seed"])
    except ValueError as e:
        raise RequestError(400, str(e)) from None


def _cond_scale(doc: dict, limits: Limits) -> dict:
    """`cond_scale` (or its old name `guidance_scale`) -> the request's `_Guided` fields; errors
    name the field the client sent."""
    if "cond_scale" in doc and OLD_COND_SCALE in doc:
        raise RequestError(400, f"cond_scale/{OLD_COND_SCALE}: expected one ({OLD_COND_SCALE} is "
                                "the old name of cond_scale)")
    name = OLD_COND_SCALE if OLD_COND_SCALE in doc else "cond_scale"
    value = doc.get(name)
    if value is None:
        return {"cond_scale": None, "old_name": name == OLD_COND_SCALE}
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RequestError(400, f"{name}: expected a number, got {value!r}")
    if not limits.min_cond_scale <= value <= limits.max_cond_scale:
        raise RequestError(400, f"{name}: expected a number in [{limits.min_cond_scale:g}, "
                                f"{limits.max_cond_scale:g}], got {value!r}")
    return {"cond_scale": float(value), "old_name": name == OLD_COND_SCALE}


def _encoding(doc: dict) -> str:
    value = doc.get("encoding", "base64")
    if value not in ENCODINGS:
        raise RequestError(400, f"encoding: expected one of {', '.join(ENCODINGS)}, "
                                f"got {value!r}")
    return value


def check_generate(doc: dict, data: DataConfig, limits: Limits) -> GenerateRequest:
    """`POST /api/generate`: {"prompt", "length" (frames or "estimate"; default "estimate"),
    "seed", "cond_scale" (the run's; `guidance_scale`, its old name, is accepted for one release),
    "num_samples" (1), "encoding" ("base64")}."""
    _only(doc, ("prompt", "length", "seed", "cond_scale", "num_samples", "encoding",
                OLD_COND_SCALE))
    prompt = _prompt(doc, limits)
    length = doc.get("length", "estimate")
    if length is None or length == "estimate":
        frames = None
    elif isinstance(length, bool) or not isinstance(length, int | float):
        raise RequestError(400, f"length: expected a number of frames or \"estimate\", "
                                f"got {length!r}")
    else:
        try:
            frames = data.check_frames(length, name="length")
        except ValueError as e:
            raise RequestError(400, str(e)) from None
    num_samples = _integer(doc, "num_samples", 1, lo=1, hi=limits.max_samples)
    return GenerateRequest(prompt=prompt, length=frames, seed=_seed(doc), num_samples=num_samples,
                           encoding=_encoding(doc), **_cond_scale(doc, limits))


def check_edit(doc: dict, data: DataConfig, limits: Limits) -> EditRequest:
    """`POST /api/edit`: {"prompt", "start", "end" (frames [start, end) to regenerate), and
    either "features" (the [T, F] motion, an encoded array) or "motion": {"id", "sample"} (one
    this server generated); "seed", "cond_scale", "encoding" as for generate}."""
    _only(doc, ("prompt", "start", "end", "features", "motion", "seed", "cond_scale",
                "encoding", OLD_COND_SCALE))
    prompt = _prompt(doc, limits)
    for name in ("start", "end"):
        if name not in doc:
            raise RequestError(400, f"{name}: required (frames [start, end) are regenerated)")
    start = _integer(doc, "start", lo=0, hi=limits.max_edit_frames)
    end = _integer(doc, "end", lo=1, hi=limits.max_edit_frames)
    if start >= end:
        raise RequestError(400, f"start/end: expected start < end, got {start}, {end}")
    if ("features" in doc) == ("motion" in doc):
        raise RequestError(400, "features/motion: expected exactly one: the motion's features "
                                "or {\"id\", \"sample\"} of a motion this server generated")
    features = motion = None
    if "features" in doc:
        features = decode_array(doc["features"], "features")
        if features.ndim != 2 or features.shape[1] != data.feature_dim:
            raise RequestError(400, f"features: expected shape [T, {data.feature_dim}], got "
                                    f"{list(features.shape)}")
        if not data.min_motion_length <= len(features) <= limits.max_edit_frames:
            raise RequestError(400, f"features: {len(features)} frames, expected "
                                    f"[{data.min_motion_length}, {limits.max_edit_frames}]")
        if end > len(features):
            raise RequestError(400, f"end: {end} is past the motion's {len(features)} frames")
    else:
        motion = check_motion_ref(doc["motion"])
    return EditRequest(prompt=prompt, start=start, end=end, seed=_seed(doc),
                       encoding=_encoding(doc), features=features, motion=motion,
                       **_cond_scale(doc, limits))


def check_motion_ref(ref) -> tuple[str, int]:
    """{"id": 16 hex digits, "sample": i} -> (id, i)."""
    if not isinstance(ref, dict) or set(ref) - {"id", "sample"} or "id" not in ref:
        raise RequestError(400, "motion: expected {\"id\": ID, \"sample\": INDEX} of a motion "
                                "this server generated")
    if not isinstance(ref["id"], str) or not MOTION_ID.fullmatch(ref["id"]):
        raise RequestError(400, f"motion.id: expected 16 hex digits, got {ref['id']!r}")
    sample = _integer(ref, "sample", 0, lo=0, hi=1023)
    return ref["id"], sample


def encode_array(array: np.ndarray, encoding: str):
    """float32 `array` -> the JSON value of `encoding` (see the module docstring)."""
    array = np.ascontiguousarray(array, dtype="<f4")
    if encoding == "lists":
        return array.astype(np.float64).round(6).tolist()
    return {"dtype": "float32", "shape": list(array.shape),
            "data": base64.b64encode(array.tobytes()).decode("ascii")}


def decode_array(value, name: str) -> np.ndarray:
    """The JSON value of an array in either encoding -> float32 array; 400 naming `name` when it
    is neither, has the wrong size, or holds NaN/inf."""
    if isinstance(value, dict):
        if set(value) != {"dtype", "shape", "data"} or value["dtype"] != "float32":
            raise RequestError(400, f"{name}: expected {{\"dtype\": \"float32\", \"shape\": "
                                    f"[...], \"data\": BASE64}} or nested lists of numbers")
        shape = value["shape"]
        if not isinstance(shape, list) or not all(
                isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
            raise RequestError(400, f"{name}.shape: expected a list of sizes, got {shape!r}")
        if not isinstance(value["data"], str):
            raise RequestError(400, f"{name}.data: expected a base64 string")
        try:
            raw = base64.b64decode(value["data"], validate=True)
        except (binascii.Error, ValueError):
            raise RequestError(400, f"{name}.data: not valid base64") from None
        if len(raw) != 4 * math.prod(shape):
            raise RequestError(400, f"{name}.data: {len(raw)} bytes, expected "
                                    f"{4 * math.prod(shape)} for float32 shape {shape}")
        array = np.frombuffer(raw, "<f4").reshape(shape).astype(np.float32)
    elif isinstance(value, list):
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):
            array = None
        if array is None or array.dtype.kind not in "iuf":
            raise RequestError(400, f"{name}: expected nested lists of numbers of one shape")
        array = array.astype(np.float32)
    else:
        raise RequestError(400, f"{name}: expected an encoded array, got "
                                f"{type(value).__name__}")
    if not np.all(np.isfinite(array)):
        raise RequestError(400, f"{name}: contains NaN or inf")
    return array


__all__ = ["ENCODINGS", "MAX_SEED", "EditRequest", "GenerateRequest", "Limits", "RequestError",
           "check_edit", "check_generate", "check_motion_ref", "decode_array", "encode_array",
           "host_allowed", "parse_json_body"]
