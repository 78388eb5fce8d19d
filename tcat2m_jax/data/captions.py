"""HumanML3D / KIT-ML caption files: `texts/ID.txt`, one caption per line.

Line format (docs/design.md section 2), e.g. from HumanML3D `texts/000000.txt`::

    a man kicks something.#a/DET man/NOUN kick/VERB something/PRON#0.0#0.0

i.e. `caption#word/POS word/POS ...#start#end`. The tokens are spaCy lemmas with universal POS
tags. `start`/`end` are seconds: both 0.0 means the whole clip; otherwise the caption describes
the sub-clip of frames `[int(start * fps), int(end * fps))` (the slicing of the official
HumanML3D / MoMask loaders; a NaN start or end counts as 0.0 there and here).

A line that does not parse never crashes the reader and is never silently dropped:
`read_caption_file` returns it as a `CaptionError` (file, line number, reason), and the dataset
counts it under the skip reason `bad_caption_line`. Blank lines are not captions and are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from tcat2m_jax import fs


@dataclass(frozen=True, kw_only=True)
class Caption:
    """One caption: raw text, `word/POS` tokens (may be empty), span in seconds."""

    text: str
    tokens: tuple[str, ...]
    start: float = 0.0
    end: float = 0.0

    @property
    def is_whole_clip(self) -> bool:
        return self.start == 0.0 and self.end == 0.0

    @property
    def words(self) -> tuple[str, ...]:
        return tuple(t.rsplit("/", 1)[0] for t in self.tokens)

    @property
    def pos(self) -> tuple[str, ...]:
        return tuple(t.rsplit("/", 1)[1] for t in self.tokens)

    def frame_span(self, fps: float) -> tuple[int, int] | None:
        """`(first, stop)` frames of the sub-clip, or None for the whole clip."""
        if self.is_whole_clip:
            return None
        return int(self.start * fps), int(self.end * fps)


@dataclass(frozen=True)
class CaptionError:
    """A caption line that did not parse."""

    path: str
    line: int  # 1-based
    reason: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.reason}"


def _parse_seconds(field: str, name: str) -> float:
    try:
        value = float(field)
    except ValueError:
        raise ValueError(f"{name} time {field!r} is not a number") from None
    if math.isnan(value):
        return 0.0  # as the official loaders do
    if math.isinf(value) or value < 0.0:
        raise ValueError(f"{name} time must be finite and >= 0, got {field!r}")
    return value


def parse_caption_line(line: str) -> Caption:
    """Parse one `caption#word/POS ...#start#end` line; ValueError saying what is wrong.

    The caption text may itself contain '#': the last three '#'-separated fields are the
    tokens, start and end. The token field may be empty (captions without POS tags).
    """
    parts = line.strip().split("#")
    if len(parts) < 4:
        raise ValueError(
            f"expected 'caption#word/POS ...#start#end' (4 '#'-separated fields), "
            f"got {len(parts)} field(s)"
        )
    text = "#".join(parts[:-3]).strip()
    token_field, start_field, end_field = parts[-3:]
    if not text:
        raise ValueError("empty caption text")
    tokens = tuple(token_field.split())
    for token in tokens:
        word, sep, pos = token.rpartition("/")
        if not sep or not word or not pos:
            raise ValueError(f"token {token!r} is not of the form word/POS")
    start = _parse_seconds(start_field, "start")
    end = _parse_seconds(end_field, "end")
    if not (start == 0.0 and end == 0.0) and end <= start:
        raise ValueError(f"sub-clip end ({end}) must be > start ({start})")
    return Caption(text=text, tokens=tokens, start=start, end=end)


def parse_caption_lines(
    lines: list[str], *, path: str = "<captions>"
) -> tuple[list[Caption], list[CaptionError]]:
    """Parse lines; returns (captions, errors). Blank lines are skipped without an error."""
    captions: list[Caption] = []
    errors: list[CaptionError] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            captions.append(parse_caption_line(line))
        except ValueError as e:
            errors.append(CaptionError(path=path, line=number, reason=str(e)))
    return captions, errors


MAX_CAPTION_FILE_BYTES = 1024 * 1024  # a HumanML3D caption file holds about 1 KB


def read_caption_file(path: str | Path) -> tuple[list[Caption], list[CaptionError]]:
    """Read `texts/ID.txt`; returns (captions, errors). FileNotFoundError if it is missing.

    A file that is not a regular file (a FIFO, `/dev/urandom`) or holds more than
    `MAX_CAPTION_FILE_BYTES` is one error at line 0, never read; a line that is not UTF-8 or
    holds a NUL byte is an error of its line (the others are still read), never used with
    replacement characters.
    """
    path = Path(path)
    try:
        data = fs.read_small_bytes(path, what="caption file", limit=MAX_CAPTION_FILE_BYTES)
    except ValueError as e:
        return [], [CaptionError(path=str(path), line=0, reason=str(e))]
    lines, errors = [], []
    for number, raw in enumerate(data.split(b"\n"), start=1):
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            errors.append(CaptionError(path=str(path), line=number,
                                       reason=f"not UTF-8 text (byte {e.start})"))
            line = ""
        if "\x00" in line:
            errors.append(CaptionError(path=str(path), line=number, reason="contains a NUL byte"))
            line = ""
        lines.append(line.rstrip("\r"))  # "" keeps the numbering; blank lines are skipped
    captions, parse_errors = parse_caption_lines(lines, path=str(path))
    return captions, sorted(errors + parse_errors, key=lambda e: e.line)


def group_by_span(
    captions: list[Caption], fps: float
) -> dict[tuple[int, int] | None, list[Caption]]:
    """Captions grouped by frame span (None = whole clip), in first-appearance order.

    Captions of the same sub-clip span describe one clip (the official loaders make one entry
    per caption instead; merging them only changes how often such a sub-clip is sampled).
    """
    groups: dict[tuple[int, int] | None, list[Caption]] = {}
    for caption in captions:
        groups.setdefault(caption.frame_span(fps), []).append(caption)
    return groups


def clip_id(source_id: str, span: tuple[int, int] | None) -> str:
    """Record id: the file id for the whole clip, `ID:first-stop` (frames) for a sub-clip."""
    return source_id if span is None else f"{source_id}:{span[0]}-{span[1]}"
