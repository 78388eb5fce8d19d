"""`--set section.field=value`: config fields from the command line, typed by the dataclasses.

    parse_set("vq.width=256") -> Override(section="vq", field="width", text="256")
    apply_overrides(config, overrides, *, sections=None) -> Config

A value is read as its field's annotated type: `int`, `float` (finite), `bool` (true/false,
yes/no, 1/0, on/off), `str`, `str | None` ("none" or "null" give None), a `Literal` (one of its
values) or `tuple[int, ...]` (comma-separated, "" for the empty tuple). Then the section is
rebuilt, so its own checks run (`config.VQConfig.__post_init__`, ...). Every error is a
ValueError naming the override, the section.field and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, NamedTuple

from tcat2m_jax.config import Config, section_types

__all__ = ["Override", "apply_overrides", "parse_set"]

_TRUE, _FALSE = ("true", "yes", "1", "on"), ("false", "no", "0", "off")


class Override(NamedTuple):
    section: str
    field: str
    text: str

    def __str__(self) -> str:
        return f"--set {self.section}.{self.field}={self.text}"


def parse_set(text: str) -> Override:
    """`section.field=value` -> an Override (the value still text); argparse's `type=`."""
    key, eq, value = text.partition("=")
    section, dot, field = key.strip().partition(".")
    if not eq or not dot or not section or not field or "." in field:
        raise ValueError(f"--set {text}: expected section.field=value (e.g. vq.width=256)")
    return Override(section, field, value.strip())


def _describe(kind: Any) -> str:
    if typing.get_origin(kind) is Literal:
        return "one of " + ", ".join(repr(v) for v in typing.get_args(kind))
    if _optional(kind) is not None:
        return f"{_describe(_optional(kind))} or none"
    if typing.get_origin(kind) is tuple:
        return "comma-separated integers"
    return {bool: "true or false", int: "an integer", float: "a finite number",
            str: "a string"}.get(kind, str(kind))


def _optional(kind: Any) -> Any:
    """T for `T | None`, else None."""
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(kind)) == 2:
            return args[0]
    return None


def _value(text: str, kind: Any) -> Any:
    """`text` as a value of the annotated type `kind`; ValueError when it is not one."""
    inner = _optional(kind)
    if inner is not None:
        return None if text.lower() in ("none", "null") else _value(text, inner)
    if typing.get_origin(kind) is Literal:
        for choice in typing.get_args(kind):
            if str(choice) == text:
                return choice
        raise ValueError(text)
    if typing.get_origin(kind) is tuple:
        return tuple(int(part) for part in text.split(",") if part.strip()) if text else ()
    if kind is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise ValueError(text)
    if kind is int:
        return int(text)
    if kind is float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(text)
        return value
    if kind is str:
        return text
    raise ValueError(f"unsupported field type {kind}")


def apply_overrides(config: Config, overrides: typing.Sequence[Override], *,
                    sections: typing.Sequence[str] | None = None) -> Config:
    """`config` with every override applied in order (a later one wins); `sections`: the only
    sections that may be set (None: all)."""
    known = section_types()
    changes: dict[str, dict[str, Any]] = {}
    for item in overrides:
        allowed = list(known) if sections is None else list(sections)
        if item.section not in allowed:
            what = "unknown section" if item.section not in known else "section not settable here"
            raise ValueError(f"{item}: {what} {item.section!r}; expected one of "
                             f"{', '.join(allowed)}")
        cls = known[item.section]
        hints = typing.get_type_hints(cls)
        fields = [f.name for f in dataclasses.fields(cls)]
        if item.field not in fields:
            raise ValueError(f"{item}: {item.section} has no field {item.field!r}; expected "
                             f"one of {', '.join(fields)}")
        kind = hints[item.field]
        try:
            value = _value(item.text, kind)
        except ValueError:
            raise ValueError(f"{item}: {item.section}.{item.field} expects "
                             f"{_describe(kind)}, got {item.text!r}") from None
        changes.setdefault(item.section, {})[item.field] = value
    for section, fields in changes.items():
        try:
            config = config.replace(**{section: fields})
        except ValueError as e:  # the section's own checks: "config vq.width: expected >= 1"
            items = " ".join(str(o) for o in overrides if o.section == section)
            raise ValueError(f"{items}: {e}") from None
    return config
