"""On-disk cache of text features, so that a dataset's captions are encoded once across runs.

    cache = TextFeatureCache("~/.cache/tcat2m/text", encoder)
    tokens, mask, pooled = cache.encode(captions)   # encodes only captions not seen before
    pooled = cache.pooled(captions)                 # [B, E] only

Layout, one folder per encoder identity (its name + a hash of its weights file, so new weights
never reuse old features):

    CACHE_DIR/IDENTITY/index.json   {"format", "identity", "dim", "token_dim", "store_tokens",
                                     "shards": [...], "entries": {sha256(text): [shard, row]}}
    CACHE_DIR/IDENTITY/shard-00000/pooled.npy   [n, E]
                                  tokens.npy   [sum of lengths, E_tok]  real tokens only
                                  offsets.npy  [n + 1]  row r's tokens are tokens[o[r]:o[r+1]]
                                  mask.npy     [sum of lengths] bool  the encoder's mask values

A shard is written to a temporary folder and renamed, then the index is replaced atomically, so
a run killed mid-way leaves a valid cache (at worst an orphan shard folder that is ignored).
One writer per cache folder at a time. Texts are keyed exactly as given (no normalisation).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tcat2m_jax.nn.text import TextEncoder, check_texts

FORMAT = 1


def text_key(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class TextFeatureCache:
    """Wraps a `TextEncoder`; features of each distinct text are computed once and stored.

    Args:
      cache_dir: root folder (created if needed); features go to `cache_dir/encoder.identity/`.
      encoder: any `TextEncoder`.
      store_tokens: also store per-token features (needed by `encode`); False keeps only the
        pooled vectors, for `pooled()`.
      shard_size: new entries per shard file.
      batch_size: captions per call of `encoder.encode`.
    """

    def __init__(self, cache_dir: str | Path, encoder: TextEncoder, *, store_tokens: bool = True,
                 shard_size: int = 8192, batch_size: int = 256):
        if shard_size < 1 or batch_size < 1:
            raise ValueError(f"TextFeatureCache: shard_size and batch_size must be >= 1, got "
                             f"{shard_size} and {batch_size}")
        identity = encoder.identity
        if not identity or "/" in identity or identity.startswith("."):
            raise ValueError(f"TextFeatureCache: encoder identity {identity!r} cannot name a "
                             "folder")
        root = Path(cache_dir).expanduser()
        if root.exists() and not root.is_dir():
            raise NotADirectoryError(f"TextFeatureCache: cache_dir {root} is a file, expected "
                                     "a folder")
        self.encoder = encoder
        self.store_tokens = store_tokens
        self.shard_size = shard_size
        self.batch_size = batch_size
        self.dir = root / identity
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index_path = self.dir / "index.json"
        self._shards: dict[str, dict[str, np.ndarray]] = {}
        self._index = self._read_index()

    # -- index -------------------------------------------------------------------------------

    def _read_index(self) -> dict:
        if not self.index_path.is_file():
            return {"format": FORMAT, "identity": self.encoder.identity, "dim": None,
                    "token_dim": None, "store_tokens": self.store_tokens, "shards": [],
                    "entries": {}}
        try:
            index = json.loads(self.index_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"TextFeatureCache: {self.index_path} is not valid JSON ({e}); "
                             "delete the folder to rebuild the cache") from None
        for field in ("format", "identity", "shards", "entries"):
            if field not in index:
                raise ValueError(f"TextFeatureCache: {self.index_path} lacks field {field!r}")
        if index["format"] != FORMAT or index["identity"] != self.encoder.identity:
            raise ValueError(f"TextFeatureCache: {self.index_path} has format "
                             f"{index['format']} / identity {index['identity']!r}, expected "
                             f"{FORMAT} / {self.encoder.identity!r}")
        if self.store_tokens and not index.get("store_tokens", True):
            raise ValueError(f"TextFeatureCache: {self.dir} was built with store_tokens=False; "
                             "open it with store_tokens=False or use another cache_dir")
        return index

    def _write_index(self) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=".index-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self._index, f)
        os.replace(tmp, self.index_path)

    def __len__(self) -> int:
        return len(self._index["entries"])

    def __contains__(self, text: str) -> bool:
        return text_key(text) in self._index["entries"]

    # -- shards ------------------------------------------------------------------------------

    def _shard(self, name: str) -> dict[str, np.ndarray]:
        if name not in self._shards:
            folder = self.dir / name
            arrays = {}
            for part in ("pooled", "tokens", "offsets", "mask"):
                path = folder / f"{part}.npy"
                if part == "pooled" or self._index.get("store_tokens", True):
                    if not path.is_file():
                        raise FileNotFoundError(f"TextFeatureCache: {path} is missing (listed "
                                                f"in {self.index_path}); delete {self.dir} to "
                                                "rebuild the cache")
                    arrays[part] = np.load(path, mmap_mode="r")
            self._shards[name] = arrays
        return self._shards[name]

    def _write_shard(self, keys: list[str], tokens: list[np.ndarray], masks: list[np.ndarray],
                     pooled: np.ndarray) -> None:
        name = f"shard-{len(self._index['shards']):05d}"
        tmp = Path(tempfile.mkdtemp(dir=self.dir, prefix=".tmp-"))
        np.save(tmp / "pooled.npy", np.ascontiguousarray(pooled, np.float32))
        if self.store_tokens:
            offsets = np.concatenate([[0], np.cumsum([len(t) for t in tokens])]).astype(np.int64)
            np.save(tmp / "tokens.npy", np.concatenate(tokens).astype(np.float32))
            np.save(tmp / "mask.npy", np.concatenate(masks).astype(bool))
            np.save(tmp / "offsets.npy", offsets)
        final = self.dir / name
        if final.exists():  # an orphan left by a killed run (never listed in the index)
            shutil.rmtree(final)
        os.rename(tmp, final)
        self._index["shards"].append(name)
        for row, key in enumerate(keys):
            self._index["entries"][key] = [name, row]
        self._index["dim"] = int(pooled.shape[-1])
        if self.store_tokens and tokens:
            self._index["token_dim"] = int(tokens[0].shape[-1])
        self._write_index()

    # -- encoding ----------------------------------------------------------------------------

    def update(self, texts: Sequence[str]) -> int:
        """Encode and store the texts not cached yet; returns how many were new."""
        texts = check_texts(texts, who="TextFeatureCache")
        entries = self._index["entries"]
        todo = list(dict.fromkeys(t for t in texts if text_key(t) not in entries))
        for start in range(0, len(todo), self.shard_size):
            chunk = todo[start:start + self.shard_size]
            keys, tokens, masks, pooled = [], [], [], []
            for b in range(0, len(chunk), self.batch_size):
                batch = chunk[b:b + self.batch_size]
                tok, mask, pool = self.encoder.encode(batch)
                for i, text in enumerate(batch):
                    # Store up to the last real token; keep the encoder's mask values inside.
                    length = int(np.flatnonzero(mask[i]).max()) + 1 if mask[i].any() else 0
                    keys.append(text_key(text))
                    tokens.append(np.asarray(tok[i, :length]))
                    masks.append(np.asarray(mask[i, :length], bool))
                pooled.append(np.asarray(pool))
            self._write_shard(keys, tokens, masks, np.concatenate(pooled))
        return len(todo)

    def _locate(self, texts: list[str]) -> list[tuple[str, int]]:
        self.update(texts)
        entries = self._index["entries"]
        return [tuple(entries[text_key(t)]) for t in texts]

    def pooled(self, texts: Sequence[str]) -> np.ndarray:
        """texts -> pooled [B, E] (encoding the unseen ones first)."""
        texts = check_texts(texts, who="TextFeatureCache")
        return np.stack([self._shard(s)["pooled"][r] for s, r in self._locate(texts)])

    def encode(self, texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """texts -> (tokens [B, S, E_tok], mask [B, S], pooled [B, E]), like the encoder.

        S is the encoder's fixed `context_length` when it has one (CLIP: 77), else the longest
        stored token sequence among `texts`; positions past a caption's tokens are zero/False.
        """
        if not self.store_tokens:
            raise ValueError(f"TextFeatureCache({self.dir}): built with store_tokens=False; "
                             "use .pooled(texts)")
        texts = check_texts(texts, who="TextFeatureCache")
        rows = []
        for shard, row in self._locate(texts):
            arrays = self._shard(shard)
            lo, hi = int(arrays["offsets"][row]), int(arrays["offsets"][row + 1])
            rows.append((arrays["tokens"][lo:hi], arrays["mask"][lo:hi], arrays["pooled"][row]))
        longest = max(len(t) for t, _, _ in rows)
        s = max(getattr(self.encoder, "context_length", None) or 0, longest)
        token_dim = self._index["token_dim"]
        tokens = np.zeros((len(rows), s, token_dim), np.float32)
        mask = np.zeros((len(rows), s), bool)
        for i, (tok, m, _) in enumerate(rows):
            tokens[i, :len(tok)] = tok
            mask[i, :len(m)] = m
        return tokens, mask, np.stack([p for _, _, p in rows])
