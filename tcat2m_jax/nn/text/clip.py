"""The CLIP text tower in Flax NNX (ViT-B/32: width 512, 12 layers, 8 heads, 77 tokens, E 512).

Architecture (OpenAI CLIP `model.py`, and Hugging Face `CLIPTextModelWithProjection`, which
computes the same function; facts from those sources, code written here):
  x = token_embedding[ids] + positional_embedding[:S]
  12 pre-norm residual blocks: x += attn(ln_1(x)) with a causal mask; x += mlp(ln_2(x)),
      mlp = c_proj(quick_gelu(c_fc(x))), quick_gelu(x) = x * sigmoid(1.702 x), LayerNorm eps 1e-5
  x = ln_final(x)
  pooled = x[end-of-text position] @ text_projection
Padding after the end-of-text token never influences real tokens (the mask is causal), so no
padding mask is needed, and `encode` runs only the first 16/32/64/77 positions (the smallest
that holds the batch's longest caption); outputs are zero-padded back to 77.

Weights: the OpenAI `.pt` file (a TorchScript archive or a plain state_dict, read without torch
by the tensors-only reader of `formats/torch_zip.py`; keys `token_embedding.weight`,
`positional_embedding`, `transformer.resblocks.N.attn.in_proj_weight`, `ln_final.*`,
`text_projection`), a `.npz`
export of it, or Hugging Face safetensors of `CLIPTextModelWithProjection` / `CLIPModel`
(keys `text_model.*`, `text_projection.weight`). The shapes are read from the weights; the
head count comes from a Hugging Face `config.json` beside the weights, else is width / 64
(every released CLIP), unless given.

    encoder = CLIPTextEncoder.load(weights="ViT-B-32.pt")    # or get_text_encoder("clip", ...)
    tokens, mask, pooled = encoder.encode(["a person walks"])  # [1, 77, 512], [1, 77], [1, 512]
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.formats.state_dict import load_state_dict, require
from tcat2m_jax.nn.text.base import bucket, check_loaded, file_digest, run_batched
from tcat2m_jax.nn.text.clip_tokenizer import CLIPTokenizer

HF_PREFIX = "text_model."
WEIGHTS_HELP = (
    "pass weights=PATH to OpenAI's ViT-B-32.pt (the file the `clip` package downloads), to a "
    ".npz export of that state_dict, or to the "
    "model.safetensors of Hugging Face openai/clip-vit-base-patch32 (or a folder holding it); "
    "random_init=True builds random weights for tests and benchmarks")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CLIPTextConfig:
    """CLIP text tower shape (defaults: ViT-B/32)."""

    vocab_size: int = 49408
    context_length: int = 77
    width: int = 512
    num_layers: int = 12
    num_heads: int = 8
    embed_dim: int = 512
    layer_norm_eps: float = 1e-5
    eot_id: int = 49407

    def __post_init__(self):
        if self.width % self.num_heads:
            raise ValueError(f"CLIPTextConfig.width: expected a multiple of num_heads="
                             f"{self.num_heads}, got {self.width}")
        if not 0 <= self.eot_id < self.vocab_size:
            raise ValueError(f"CLIPTextConfig.eot_id: expected in [0, vocab_size="
                             f"{self.vocab_size}), got {self.eot_id}")


def quick_gelu(x: jax.Array) -> jax.Array:
    """CLIP's GELU approximation x * sigmoid(1.702 x)."""
    return x * jax.nn.sigmoid(1.702 * x)


class CLIPBlock(nnx.Module):
    """Pre-norm residual block with causal self-attention: [B, S, W] -> [B, S, W]."""

    def __init__(self, cfg: CLIPTextConfig, *, rngs: nnx.Rngs):
        w = cfg.width
        self.num_heads = cfg.num_heads
        self.ln_1 = nnx.LayerNorm(w, epsilon=cfg.layer_norm_eps, rngs=rngs)
        self.q_proj = nnx.Linear(w, w, rngs=rngs)
        self.k_proj = nnx.Linear(w, w, rngs=rngs)
        self.v_proj = nnx.Linear(w, w, rngs=rngs)
        self.out_proj = nnx.Linear(w, w, rngs=rngs)
        self.ln_2 = nnx.LayerNorm(w, epsilon=cfg.layer_norm_eps, rngs=rngs)
        self.c_fc = nnx.Linear(w, 4 * w, rngs=rngs)
        self.c_proj = nnx.Linear(4 * w, w, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        b, s, w = x.shape
        heads = lambda y: y.reshape(b, s, self.num_heads, w // self.num_heads)
        h = self.ln_1(x)
        att = jax.nn.dot_product_attention(heads(self.q_proj(h)), heads(self.k_proj(h)),
                                           heads(self.v_proj(h)), is_causal=True,
                                           implementation="xla")
        x = x + self.out_proj(att.reshape(b, s, w))
        return x + self.c_proj(quick_gelu(self.c_fc(self.ln_2(x))))


class CLIPTextTower(nnx.Module):
    """ids [B, S] (S <= context_length, one EOT per row) -> (hidden [B, S, W], pooled [B, E]).

    hidden = the final-LayerNorm hidden states (Hugging Face's `last_hidden_state`),
    pooled = hidden at each row's first EOT token, times `text_projection` (CLIP's
    `encode_text`, Hugging Face's `text_embeds`).
    """

    def __init__(self, cfg: CLIPTextConfig, *, rngs: nnx.Rngs):
        self.cfg = cfg
        w = cfg.width
        self.token_embedding = nnx.Embed(cfg.vocab_size, w, rngs=rngs)
        self.positional_embedding = nnx.Param(
            0.01 * jax.random.normal(rngs.params(), (cfg.context_length, w)))
        self.blocks = nnx.List([CLIPBlock(cfg, rngs=rngs) for _ in range(cfg.num_layers)])
        self.ln_final = nnx.LayerNorm(w, epsilon=cfg.layer_norm_eps, rngs=rngs)
        self.text_projection = nnx.Param(
            w**-0.5 * jax.random.normal(rngs.params(), (w, cfg.embed_dim)))

    def __call__(self, ids: jax.Array) -> tuple[jax.Array, jax.Array]:
        s = ids.shape[1]
        if s > self.cfg.context_length:
            raise ValueError(f"CLIPTextTower: {s} tokens exceed the context length "
                             f"{self.cfg.context_length}")
        x = self.token_embedding(ids) + self.positional_embedding[:s][None]
        for block in self.blocks:
            x = block(x)
        x = self.ln_final(x)
        eot = jnp.argmax(ids == self.cfg.eot_id, axis=1)  # first EOT of each row
        pooled = jnp.take_along_axis(x, eot[:, None, None], axis=1)[:, 0]
        return x, pooled @ self.text_projection[...]


# ----------------------------------------------------------------------------------------------
# Weights.


def openai_to_hf(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Rename an OpenAI CLIP state_dict's text keys to Hugging Face `CLIPTextModel` names.

    The fused `attn.in_proj_weight` [3W, W] is split in q, k, v order; `text_projection`
    [W, E] (used as x @ P) becomes the Linear weight [E, W]. Visual-tower keys are dropped.
    (Mapping as in transformers' `convert_clip_original_pytorch_to_hf.py`.)
    """
    out = {
        HF_PREFIX + "embeddings.token_embedding.weight": require(state, "token_embedding.weight"),
        HF_PREFIX + "embeddings.position_embedding.weight": require(state, "positional_embedding"),
        HF_PREFIX + "final_layer_norm.weight": require(state, "ln_final.weight"),
        HF_PREFIX + "final_layer_norm.bias": require(state, "ln_final.bias"),
        "text_projection.weight": require(state, "text_projection").T,
    }
    i = 0
    while f"transformer.resblocks.{i}.ln_1.weight" in state:
        src, dst = f"transformer.resblocks.{i}.", f"{HF_PREFIX}encoder.layers.{i}."
        for a, b in [("ln_1", "layer_norm1"), ("ln_2", "layer_norm2"), ("attn.out_proj",
                     "self_attn.out_proj"), ("mlp.c_fc", "mlp.fc1"), ("mlp.c_proj", "mlp.fc2")]:
            for p in ("weight", "bias"):
                out[f"{dst}{b}.{p}"] = require(state, f"{src}{a}.{p}")
        for p in ("weight", "bias"):
            q, k, v = np.split(require(state, f"{src}attn.in_proj_{p}"), 3, axis=0)
            out[f"{dst}self_attn.q_proj.{p}"] = q
            out[f"{dst}self_attn.k_proj.{p}"] = k
            out[f"{dst}self_attn.v_proj.{p}"] = v
        i += 1
    return out


def config_from_hf_state(state: dict[str, np.ndarray], *, num_heads: int | None = None,
                         eot_id: int = 49407) -> CLIPTextConfig:
    """Read the tower's shape from Hugging Face-named weights."""
    vocab, width = require(state, HF_PREFIX + "embeddings.token_embedding.weight").shape
    context = require(state, HF_PREFIX + "embeddings.position_embedding.weight").shape[0]
    embed_dim = require(state, "text_projection.weight").shape[0]
    layers = 0
    while f"{HF_PREFIX}encoder.layers.{layers}.layer_norm1.weight" in state:
        layers += 1
    return CLIPTextConfig(vocab_size=vocab, context_length=context, width=width,
                          num_layers=layers, num_heads=num_heads or max(1, width // 64),
                          embed_dim=embed_dim, eot_id=eot_id)


def random_hf_state(cfg: CLIPTextConfig, seed: int = 0,
                    scale: float = 0.2) -> dict[str, np.ndarray]:
    """Seeded random weights under Hugging Face key names (random-init encoders, tests).

    Built with numpy on the host (no per-shape XLA compiles); LayerNorm scales are 1 + noise.
    """
    rng = np.random.default_rng(seed)
    w, p = cfg.width, HF_PREFIX
    r = lambda *shape: (scale * rng.standard_normal(shape, np.float32))
    state = {p + "embeddings.token_embedding.weight": r(cfg.vocab_size, w),
             p + "embeddings.position_embedding.weight": r(cfg.context_length, w),
             p + "final_layer_norm.weight": 1 + r(w), p + "final_layer_norm.bias": r(w),
             "text_projection.weight": r(cfg.embed_dim, w) * w**-0.5}
    for i in range(cfg.num_layers):
        q = f"{p}encoder.layers.{i}."
        for name in ("layer_norm1", "layer_norm2"):
            state[q + name + ".weight"], state[q + name + ".bias"] = 1 + r(w), r(w)
        for name, (o, n) in {"self_attn.q_proj": (w, w), "self_attn.k_proj": (w, w),
                             "self_attn.v_proj": (w, w), "self_attn.out_proj": (w, w),
                             "mlp.fc1": (4 * w, w), "mlp.fc2": (w, 4 * w)}.items():
            state[q + name + ".weight"], state[q + name + ".bias"] = r(o, n) * n**-0.5, r(o)
    return state


def _assign(param: nnx.Variable, value: np.ndarray, name: str, source: str) -> None:
    if tuple(param.shape) != tuple(value.shape):
        raise ValueError(f"{source}: {name} has shape {tuple(value.shape)}, expected "
                         f"{tuple(param.shape)}")
    param.set_value(jnp.asarray(value, jnp.float32))


def load_hf_state(model: CLIPTextTower, state: dict[str, np.ndarray], *,
                  source: str = "state_dict") -> None:
    """Copy Hugging Face-named CLIP text weights into `model` in place (shapes checked)."""
    def put(param, name, transpose=False):
        value = require(state, name, source=source)
        _assign(param, value.T if transpose else value, name, source)

    put(model.token_embedding.embedding, HF_PREFIX + "embeddings.token_embedding.weight")
    put(model.positional_embedding, HF_PREFIX + "embeddings.position_embedding.weight")
    put(model.ln_final.scale, HF_PREFIX + "final_layer_norm.weight")
    put(model.ln_final.bias, HF_PREFIX + "final_layer_norm.bias")
    put(model.text_projection, "text_projection.weight", transpose=True)
    for i, block in enumerate(model.blocks):
        p = f"{HF_PREFIX}encoder.layers.{i}."
        for norm, name in [(block.ln_1, "layer_norm1"), (block.ln_2, "layer_norm2")]:
            put(norm.scale, p + name + ".weight")
            put(norm.bias, p + name + ".bias")
        for linear, name in [(block.q_proj, "self_attn.q_proj"), (block.k_proj,
                             "self_attn.k_proj"), (block.v_proj, "self_attn.v_proj"),
                             (block.out_proj, "self_attn.out_proj"), (block.c_fc, "mlp.fc1"),
                             (block.c_proj, "mlp.fc2")]:
            put(linear.kernel, p + name + ".weight", transpose=True)
            put(linear.bias, p + name + ".bias")


def read_clip_weights(path: str | Path) -> dict[str, np.ndarray]:
    """Read CLIP text weights from any supported file, renamed to Hugging Face keys."""
    path = Path(path)
    if path.is_dir():
        if not (path / "model.safetensors").is_file():
            raise FileNotFoundError(f"text encoder 'clip': {path} holds no model.safetensors; "
                                    + WEIGHTS_HELP)
        path = path / "model.safetensors"
    if not path.is_file():
        raise FileNotFoundError(f"text encoder 'clip': weights file not found: {path}; "
                                + WEIGHTS_HELP)
    if path.suffix == ".safetensors":
        from safetensors.numpy import load_file

        state = load_file(str(path))
    elif path.suffix in (".pt", ".pth", ".bin"):
        state = _read_torch(path)
    else:
        state = load_state_dict(path)
    if any(k.startswith("model.") for k in state) and "token_embedding.weight" not in state:
        state = {k[len("model."):]: v for k, v in state.items() if k.startswith("model.")}
    if HF_PREFIX + "embeddings.token_embedding.weight" in state:
        return state
    if "token_embedding.weight" in state:
        return openai_to_hf(state)
    raise ValueError(f"{path}: not a CLIP text state_dict (no 'token_embedding.weight' or "
                     f"'{HF_PREFIX}embeddings.token_embedding.weight'; first keys "
                     f"{sorted(state)[:5]})")


def _heads_from_hf_config(weights: Path) -> int | None:
    """`num_attention_heads` from a Hugging Face `config.json` beside the weights, if any."""
    folder = weights if weights.is_dir() else weights.parent
    path = folder / "config.json"
    if weights.suffix not in ("", ".safetensors", ".bin") or not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ValueError(f"{path}: not valid JSON (read for num_attention_heads)") from None
    d = d.get("text_config", d)  # a CLIPModel config nests the text tower's
    return d.get("num_attention_heads") if isinstance(d, dict) else None


def _read_torch(path: Path) -> dict[str, np.ndarray]:
    """OpenAI's `.pt` (a TorchScript archive) or a `torch.save` state_dict, read as tensors
    only (`formats/torch_zip.py`: no torch, no pickled code runs)."""
    from tcat2m_jax.formats.torch_zip import read_torch_file, tensors_of

    obj = read_torch_file(path)
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    return {k: np.asarray(v, np.float32) for k, v in tensors_of(obj, str(path)).items()
            if np.issubdtype(v.dtype, np.floating) or v.dtype.name == "bfloat16"}


class CLIPTextEncoder:
    """CLIP's text tower as a `TextEncoder`: tokens [B, 77, W] (final hidden states, zero at
    padding), mask [B, 77] (SOT..EOT), pooled [B, E] (CLIP's `encode_text`, not normalised)."""

    name = "clip"

    def __init__(self, model: CLIPTextTower, tokenizer: CLIPTokenizer, *, identity: str,
                 max_batch: int = 256):
        if max_batch < 1:
            raise ValueError(f"CLIPTextEncoder: max_batch must be >= 1, got {max_batch}")
        if tokenizer.eot_id != model.cfg.eot_id:
            raise ValueError(f"CLIPTextEncoder: tokenizer EOT id {tokenizer.eot_id} != model "
                             f"eot_id {model.cfg.eot_id}")
        self.tokenizer = tokenizer
        self.max_batch = max_batch
        self.cfg = model.cfg
        self._identity = identity
        graphdef, params = nnx.split(model)

        def forward(params, ids, mask):
            hidden, pooled = nnx.merge(graphdef, params)(ids)
            return hidden * mask[..., None].astype(hidden.dtype), pooled

        # `forward(params, ids [b, S], mask [b, S]) -> (tokens [b, S, E], pooled [b, E])`,
        # jitted once per (b, S) bucket; `encode` tokenises, buckets and calls it.
        self.params = params
        self.forward = jax.jit(forward)

    @classmethod
    def load(cls, *, weights: str | Path | None = None, random_init: bool = False,
             seed: int = 0, config: CLIPTextConfig | None = None, num_heads: int | None = None,
             vocab_path: str | Path | None = None, max_batch: int = 256) -> CLIPTextEncoder:
        """From a weights file (`weights=`), or random (`random_init=True`, `config`, `seed`)."""
        tokenizer = CLIPTokenizer.load(vocab_path)
        if weights is not None:
            if random_init:
                raise ValueError("CLIPTextEncoder.load: give weights= or random_init=True, "
                                 "not both")
            state = read_clip_weights(weights)
            num_heads = num_heads or _heads_from_hf_config(Path(weights))
            cfg = config_from_hf_state(state, num_heads=num_heads, eot_id=tokenizer.eot_id)
            model = nnx.eval_shape(lambda: CLIPTextTower(cfg, rngs=nnx.Rngs(0)))
            load_hf_state(model, state, source=str(weights))
            check_loaded(model, str(weights))
            path = Path(weights)
            path = path / "model.safetensors" if path.is_dir() else path
            identity = f"clip-{file_digest(path)}"
        elif random_init:
            cfg = config or CLIPTextConfig()
            model = nnx.eval_shape(lambda: CLIPTextTower(cfg, rngs=nnx.Rngs(0)))
            load_hf_state(model, random_hf_state(cfg, seed), source="random_init")
            digest = hashlib.sha256(repr(cfg).encode()).hexdigest()[:8]
            identity = f"clip-random-seed{seed}-{digest}"
        else:
            raise FileNotFoundError("text encoder 'clip': no weights given; " + WEIGHTS_HELP)
        if cfg.vocab_size < tokenizer.vocab_size:
            raise ValueError(f"CLIPTextEncoder: vocab_size {cfg.vocab_size} is smaller than the "
                             f"tokenizer's {tokenizer.vocab_size}")
        return cls(model, tokenizer, identity=identity, max_batch=max_batch)

    @property
    def identity(self) -> str:
        return self._identity

    @property
    def dim(self) -> int:
        return self.cfg.embed_dim

    @property
    def token_dim(self) -> int:
        return self.cfg.width

    @property
    def context_length(self) -> int:
        """S of every `encode` result (77): CLIP always pads to its full context."""
        return self.cfg.context_length

    def encode(self, texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """texts -> (tokens [B, 77, W], mask [B, 77], pooled [B, E])."""
        c = self.cfg.context_length
        ids, mask = self.tokenizer(texts, context_length=c)
        # Causal attention: positions up to EOT never see the padding after it, so running
        # only the first s = bucket(longest) positions gives the same features, ~c/s x cheaper.
        s = bucket(int(mask.sum(1).max()), minimum=16, maximum=c)
        tokens, pooled = run_batched(lambda i, m: self.forward(self.params, i, m),
                                     ids[:, :s], mask[:, :s], max_batch=self.max_batch)
        if s < c:
            tokens = np.pad(tokens, ((0, 0), (0, c - s), (0, 0)))
        return tokens, mask, pooled
