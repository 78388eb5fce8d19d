"""CLIP's byte-level BPE tokenizer in plain Python (no torch, no `regex`, no `ftfy` required).

Behaviour follows OpenAI CLIP's `simple_tokenizer.py` (facts read from that file and from
open_clip's `tokenizer.py`; the code here is written independently):
  * vocabulary: the 256 byte symbols, the same with the end-of-word marker `</w>`, the first
    49152 - 256 - 2 merges of `bpe_simple_vocab_16e6.txt.gz`, then `<|startoftext|>` (49406)
    and `<|endoftext|>` (49407): 49408 ids;
  * cleaning: ftfy.fix_text when ftfy is installed (else NFC and ftfy's straightening of curly
    quotes, which is all that 19412 HumanML3D + KIT-ML captions need), HTML-unescape twice,
    collapse whitespace, strip, lower-case;
  * pre-tokenisation: the special tokens, the English contractions 's 't 're 've 'm 'll 'd,
    runs of letters, single digits, runs of other non-space characters (CLIP's regular
    expression with `\\p{L}` / `\\p{N}`, matched here with `unicodedata` categories);
  * each piece is UTF-8 encoded, mapped to byte symbols and merged by lowest merge rank;
  * `tokenize` gives [SOT] + ids + [EOT] padded with 0 to the context (77), and when too long
    keeps the first 77 with the last one set to EOT (CLIP's `truncate=True`).

The vocabulary file ships in `tcat2m_jax/assets/` (MIT; provenance and licence in
`assets/bpe_simple_vocab_16e6.LICENSE.txt`); an installed `open_clip` or `clip` package's copy
or a user path also works.
"""

from __future__ import annotations

import functools
import gzip
import html
import importlib.util
import re
import unicodedata
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tcat2m_jax.nn.text.base import check_texts

VOCAB_FILE = "bpe_simple_vocab_16e6.txt.gz"
SOT_TOKEN, EOT_TOKEN = "<|startoftext|>", "<|endoftext|>"
CONTEXT_LENGTH = 77
_NUM_MERGES = 49152 - 256 - 2
_CONTRACTIONS = ("'s", "'t", "'re", "'ve", "'m", "'ll", "'d")


def byte_symbols() -> dict[int, str]:
    """CLIP/GPT-2's reversible map from the 256 byte values to printable unicode characters.

    Printable Latin-1 bytes map to themselves; the others to 256, 257, ... in byte order.
    The dict's order (printable bytes first) is the order of the first 256 vocabulary ids.
    """
    printable = (list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
                 + list(range(ord("®"), ord("ÿ") + 1)))
    table = {b: chr(b) for b in printable}
    extra = 0
    for b in range(256):
        if b not in table:
            table[b] = chr(256 + extra)
            extra += 1
    return table


def find_vocab(path: str | Path | None = None) -> Path:
    """The BPE merges file: `path`, else the packaged asset, else an installed open_clip/clip."""
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"CLIP tokenizer: vocabulary file not found: {path} "
                                    f"(expected {VOCAB_FILE})")
        return path
    candidates = [Path(__file__).resolve().parents[2] / "assets" / VOCAB_FILE]
    for package in ("open_clip", "clip"):
        spec = importlib.util.find_spec(package)
        if spec is not None and spec.origin is not None:
            candidates.append(Path(spec.origin).parent / VOCAB_FILE)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"CLIP tokenizer: {VOCAB_FILE} not found (looked in {[str(c) for c in candidates]}). "
        "It ships in tcat2m_jax/assets/; otherwise `pip download --no-deps "
        "open_clip_torch==3.3.0`, unzip it and pass vocab_path=.../open_clip/" + VOCAB_FILE)


def _is_letter(c: str) -> bool:
    return unicodedata.category(c)[0] == "L"


def _is_number(c: str) -> bool:
    return unicodedata.category(c)[0] == "N"


def pre_tokenize(text: str) -> list[str]:
    """Split cleaned text the way CLIP's regular expression does (see the module docstring)."""
    pieces, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if c.isspace():
            i += 1
            continue
        special = next((t for t in (SOT_TOKEN, EOT_TOKEN) if text.startswith(t, i)), None)
        if special is None:
            lowered = text[i:i + 3].lower()
            special = next((t for t in _CONTRACTIONS if lowered.startswith(t)), None)
            if special is not None:
                special = text[i:i + len(special)]
        if special is not None:
            j = i + len(special)
        elif _is_letter(c):
            j = i + 1
            while j < n and _is_letter(text[j]):
                j += 1
        elif _is_number(c):
            j = i + 1
        else:
            j = i + 1
            while j < n and not (text[j].isspace() or _is_letter(text[j])
                                 or _is_number(text[j])):
                j += 1
        pieces.append(text[i:j])
        i = j
    return pieces


def clean(text: str) -> str:
    try:
        import ftfy  # optional, as in CLIP: repairs mojibake; captions rarely need it
    except ImportError:
        ftfy = None
    if ftfy is not None:
        text = ftfy.fix_text(text)
    else:  # the parts of ftfy's defaults that real captions need: NFC and uncurled quotes
        text = unicodedata.normalize("NFC", text)
        text = re.sub("[\u02bc\u2018-\u201b]", "'", re.sub("[\u201c-\u201f]", '"', text))
    text = html.unescape(html.unescape(text)).strip()
    return re.sub(r"\s+", " ", text).strip().lower()


class CLIPTokenizer:
    """`CLIPTokenizer.load()(texts)` -> (ids [B, 77] int32, mask [B, 77] bool)."""

    def __init__(self, merges: Sequence[tuple[str, str]]):
        symbols = list(byte_symbols().values())
        vocab = symbols + [s + "</w>" for s in symbols] + ["".join(m) for m in merges]
        vocab += [SOT_TOKEN, EOT_TOKEN]
        self.encoder = {token: i for i, token in enumerate(vocab)}
        self.decoder = dict(enumerate(vocab))
        self.ranks = {tuple(m): r for r, m in enumerate(merges)}
        self.byte_map = byte_symbols()
        self.byte_unmap = {v: k for k, v in self.byte_map.items()}
        self.sot_id = self.encoder[SOT_TOKEN]
        self.eot_id = self.encoder[EOT_TOKEN]
        self.vocab_size = len(vocab)
        self._bpe = functools.lru_cache(maxsize=1 << 16)(self._bpe_uncached)

    @classmethod
    def load(cls, vocab_path: str | Path | None = None) -> CLIPTokenizer:
        path = find_vocab(vocab_path)
        with gzip.open(path, "rt", encoding="utf-8") as f:
            lines = f.read().split("\n")
        merges = [tuple(line.split()) for line in lines[1:_NUM_MERGES + 1]]
        if len(merges) != _NUM_MERGES or any(len(m) != 2 for m in merges):
            raise ValueError(f"{path}: expected a header line and {_NUM_MERGES} merge lines "
                             "'a b', as in CLIP's bpe_simple_vocab_16e6.txt.gz")
        return cls(merges)

    def _bpe_uncached(self, piece: str) -> tuple[str, ...]:
        if piece in (SOT_TOKEN, EOT_TOKEN):
            return (piece,)
        word = list(piece[:-1]) + [piece[-1] + "</w>"]
        while len(word) > 1:
            pairs = {(a, b) for a, b in zip(word[:-1], word[1:], strict=True)}
            best = min(pairs, key=lambda p: self.ranks.get(p, float("inf")))
            if best not in self.ranks:
                break
            merged, i = [], 0
            while i < len(word):
                if i + 1 < len(word) and (word[i], word[i + 1]) == best:
                    merged.append(word[i] + word[i + 1])
                    i += 2
                else:
                    merged.append(word[i])
                    i += 1
            word = merged
        return tuple(word)

    def encode(self, text: str) -> list[int]:
        """One text -> BPE ids, without start/end tokens."""
        ids = []
        for piece in pre_tokenize(clean(text)):
            if piece not in (SOT_TOKEN, EOT_TOKEN):
                piece = "".join(self.byte_map[b] for b in piece.encode("utf-8"))
            ids.extend(self.encoder[t] for t in self._bpe(piece))
        return ids

    def decode(self, ids: Sequence[int]) -> str:
        """BPE ids -> text (cleaned: lower-case, single spaces); inverse of `encode`."""
        text = "".join(self.decoder[int(i)] for i in ids).replace("</w>", "\0")
        raw = bytes(32 if c == "\0" else self.byte_unmap[c] for c in text)
        return raw.decode("utf-8", errors="replace").strip()

    def __call__(self, texts: Sequence[str], context_length: int = CONTEXT_LENGTH
                 ) -> tuple[np.ndarray, np.ndarray]:
        """texts -> (ids [B, context_length] int32, mask [B, context_length] bool).

        Each row is [SOT] + BPE ids + [EOT], zero-padded; a too-long row keeps its first
        `context_length` ids with the last replaced by EOT, so every row ends with one EOT.
        """
        if context_length < 2:
            raise ValueError(f"CLIPTokenizer: context_length must be >= 2, got {context_length}")
        texts = check_texts(texts, who="CLIPTokenizer")
        ids = np.zeros((len(texts), context_length), np.int32)
        mask = np.zeros((len(texts), context_length), bool)
        for row, text in enumerate(texts):
            tokens = [self.sot_id] + self.encode(text) + [self.eot_id]
            if len(tokens) > context_length:
                tokens = tokens[:context_length - 1] + [self.eot_id]
            ids[row, :len(tokens)] = tokens
            mask[row, :len(tokens)] = True
        return ids, mask
