"""PyTorch reference timings for the TCA-T2M / MoMask modules, measured in the same run as ours.

What it measures (CPU, float32, random weights with torch's default init, eager PyTorch):
- `vq_step_b32_kcb_off` / `vq_step_b32_kcb_on`: one tokenizer training step (batch 32, 64-frame
  windows, 263 features): conv encoder, 6-layer residual VQ (512 codes x 512, EMA update),
  conv decoder, optionally the KCB refiner (6 nn.TransformerDecoderLayer, d 512, 8 heads, ff
  2048), smooth-L1 + 0.02 commitment loss, backward, clip-by-value 0.1, AdamW step.
- `mask_step_b64` / `res_step_b64`: one masked / residual transformer training step (batch 64,
  49 tokens + 1 condition token, latent 384, 6 nn.TransformerEncoderLayer, 6 heads, ff 1024,
  GELU), cross-entropy, backward, AdamW step.
- `generate_b32_196` / `generate_b1_196`: the whole generation pipeline for 32 / 1 motions of
  196 frames: 10 MaskGIT steps with classifier-free guidance 4 (two separate forward calls of
  batch B per step, cond and uncond, as MoMask's `forward_with_cond_scale`), top-k 10% and
  Gumbel sampling, cosine re-masking; residual layers 1..5 with guidance 5; VQ decoder + KCB.
  Each case also reports the split base / residual / decode+kcb (medians over the repeats,
  timed with `time.perf_counter` inside the timed runs).

This is NOT the official code: it is our own re-creation, from the architecture description
(the sizes above, standard torch.nn layers), of the official PyTorch modules' compute, so that
the JAX benchmarks can be compared with PyTorch on the same machine in the same run. Shapes,
layer types and the order of operations follow the official models; details that do not change
the cost order (code reset of dead codes, quantizer dropout, BERT-style random tokens, the
exact contact features fed to the KCB) are simplified. The official models lay transformer
sequences out seq-first, which keeps PyTorch off its fused inference "fast path"; this script
uses `batch_first=True` and disables that fast path (`torch.backends.mha`) so the eager compute
is the same; `--fastpath` turns it back on.

`machine` holds torch's own float32 2048x2048 matmul GFLOP/s measured in this run, the torch
version and `torch.get_num_threads()` (2 by default, `--threads`), so results are compared as
ratios on these shared, noisy machines. `gflop` per case is counted by
`torch.utils.flop_counter` during the warm-up call (matmuls and convolutions; attention
scores under `inference_mode` are not counted, a few percent of the total).

torch is not a dependency of the project; run this from a separate venv:

    python -m venv /tmp/torchref && /tmp/torchref/bin/pip install torch==2.13.0 numpy
    /tmp/torchref/bin/python benchmarks/torch_reference.py [--smoke] [--repeats N] \\
        [--cases vq_step_b32_kcb_off,generate_b32_196] [--threads 2] [--out FILE]

Without torch, `--smoke` prints a JSON document with `"skipped"` and exits 0 (CI); any other
invocation exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

try:
    import torch
    import torch.nn.functional as F
    from torch import nn
except ImportError:  # the project's venv: no torch
    torch = None

_Base: Any = nn.Module if torch is not None else object

INSTALL = ("python -m venv /tmp/torchref && /tmp/torchref/bin/pip install torch==2.13.0 numpy; "
           "then /tmp/torchref/bin/python benchmarks/torch_reference.py")

# Issues 5 and 6: the official PyTorch code on this 2-core machine type (torch 2.13.0, 2 threads).
OFFICIAL_S = {"vq_step_b32_kcb_off": 1.75, "vq_step_b32_kcb_on": 6.66, "mask_step_b64": 3.08,
              "res_step_b64": 3.49, "generate_b32_196": 18.4}
OFFICIAL_BASE_B32_S = 8.64

CASES = ("vq_step_b32_kcb_off", "vq_step_b32_kcb_on", "mask_step_b64", "res_step_b64",
         "generate_b32_196", "generate_b1_196")


@dataclasses.dataclass(frozen=True)
class Sizes:
    # data / tokenizer
    feat: int = 263  # HumanML3D, 22 joints
    contact: int = 48  # KCB memory features per frame
    window: int = 64
    vq_batch: int = 32
    width: int = 512
    code_dim: int = 512
    codes: int = 512
    n_q: int = 6
    down_t: int = 2
    res_depth: int = 3  # dilations 9, 3, 1
    res_dropout: float = 0.2
    commit_weight: float = 0.02
    ema_decay: float = 0.99
    kcb_dim: int = 512
    kcb_layers: int = 6
    kcb_heads: int = 8
    kcb_ff: int = 2048
    kcb_dropout: float = 0.1
    # transformers
    t_batch: int = 64
    tokens: int = 49
    latent: int = 384
    t_layers: int = 6
    t_heads: int = 6
    t_ff: int = 1024
    t_dropout: float = 0.2
    clip_dim: int = 512
    cond_drop: float = 0.1
    # generation
    gen_frames: int = 196
    gen_batch: int = 32
    steps: int = 10
    cond_scale: float = 4.0
    res_cond_scale: float = 5.0
    topk_frac: float = 0.1  # keep the top 10% logits (51 of 512)


PAPER = Sizes()
SMOKE = Sizes(feat=24, contact=8, window=16, vq_batch=2, width=32, code_dim=32, codes=32, n_q=2,
              res_depth=2, kcb_dim=32, kcb_layers=1, kcb_heads=2, kcb_ff=64, t_batch=2, tokens=4,
              latent=32, t_layers=1, t_heads=2, t_ff=64, clip_dim=32, gen_frames=16, gen_batch=2,
              steps=3)


# ----------------------------------------------------------------------------- tokenizer


class ResBlock(_Base):
    """x + Dropout(Conv1x1(ReLU(Conv3_dilated(ReLU(x)))))."""

    def __init__(self, width: int, dilation: int, dropout: float):
        super().__init__()
        self.conv1 = nn.Conv1d(width, width, 3, dilation=dilation, padding=dilation)
        self.conv2 = nn.Conv1d(width, width, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, x):
        return x + self.drop(self.conv2(F.relu(self.conv1(F.relu(x)))))


def resnet1d(s: Sizes) -> Any:
    dilations = [3**i for i in range(s.res_depth)][::-1]  # 9, 3, 1
    return nn.Sequential(*[ResBlock(s.width, d, s.res_dropout) for d in dilations])


def encoder(s: Sizes) -> Any:
    layers = [nn.Conv1d(s.feat, s.width, 3, padding=1), nn.ReLU()]
    for _ in range(s.down_t):
        layers += [nn.Conv1d(s.width, s.width, 4, stride=2, padding=1), resnet1d(s)]
    layers.append(nn.Conv1d(s.width, s.code_dim, 3, padding=1))
    return nn.Sequential(*layers)


def decoder(s: Sizes) -> Any:
    layers = [nn.Conv1d(s.code_dim, s.width, 3, padding=1), nn.ReLU()]
    for _ in range(s.down_t):
        layers += [resnet1d(s), nn.Upsample(scale_factor=2, mode="nearest"),
                   nn.Conv1d(s.width, s.width, 3, padding=1)]
    layers += [nn.Conv1d(s.width, s.width, 3, padding=1), nn.ReLU(),
               nn.Conv1d(s.width, s.feat, 3, padding=1)]
    return nn.Sequential(*layers)


class ResidualVQ(_Base):
    """n_q EMA codebooks (buffers, no gradient); nearest code by squared L2 distance."""

    def __init__(self, s: Sizes):
        super().__init__()
        self.decay = s.ema_decay
        self.register_buffer("codebooks", torch.randn(s.n_q, s.codes, s.code_dim))
        self.register_buffer("code_sum", self.codebooks.clone())
        self.register_buffer("code_count", torch.ones(s.n_q, s.codes))

    def _nearest(self, x, cb):
        dist = (x.pow(2).sum(-1, keepdim=True) - 2.0 * x @ cb.t() + cb.pow(2).sum(-1)[None])
        return dist.argmin(-1)

    def _ema_update(self, q: int, x, idx):
        with torch.no_grad():
            k = self.codebooks.shape[1]
            onehot = F.one_hot(idx, k).to(x.dtype)  # [N, K]
            self.code_sum[q].mul_(self.decay).add_(onehot.t() @ x, alpha=1.0 - self.decay)
            self.code_count[q].mul_(self.decay).add_(onehot.sum(0), alpha=1.0 - self.decay)
            used = (self.code_count[q] >= 1.0).to(x.dtype)[:, None]
            fresh = x[torch.randint(x.shape[0], (k,), device=x.device)]  # dead-code reset
            new = self.code_sum[q] / self.code_count[q].clamp_min(1e-7)[:, None]
            self.codebooks[q].copy_(used * new + (1.0 - used) * fresh)

    def forward(self, z):
        """z [B, D, T] -> (straight-through quantized [B, D, T], commitment loss)."""
        b, d, t = z.shape
        x = z.permute(0, 2, 1).reshape(-1, d)
        residual = x
        quantized = torch.zeros_like(x)
        commit = x.new_zeros(())
        for q in range(self.codebooks.shape[0]):
            cb = self.codebooks[q]
            idx = self._nearest(residual.detach(), cb)
            zq = F.embedding(idx, cb)
            commit = commit + F.mse_loss(residual, zq.detach())
            if self.training:
                self._ema_update(q, residual.detach(), idx)
            residual = residual - zq.detach()
            quantized = quantized + zq
        quantized = x + (quantized - x).detach()  # straight-through
        out = quantized.reshape(b, t, d).permute(0, 2, 1)
        return out, commit / self.codebooks.shape[0]

    def embed(self, codes):
        """codes [B, N, Q] -> summed code vectors [B, D, N]."""
        out = sum(F.embedding(codes[..., q], self.codebooks[q]) for q in range(codes.shape[-1]))
        return out.permute(0, 2, 1)


class KCB(_Base):
    """Contact-conditioned refiner: self-attention over the frames, cross-attention to the
    per-frame contact memory, residual output."""

    def __init__(self, s: Sizes):
        super().__init__()
        self.contact = s.contact
        self.mem_proj = nn.Linear(s.contact, s.kcb_dim)
        self.in_proj = nn.Linear(s.feat, s.kcb_dim)
        layer = nn.TransformerDecoderLayer(s.kcb_dim, s.kcb_heads, s.kcb_ff, s.kcb_dropout,
                                           activation="relu", batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, s.kcb_layers)
        self.out_proj = nn.Linear(s.kcb_dim, s.feat)

    def forward(self, motion):  # [B, T, F]
        contact = torch.sigmoid(motion[..., : self.contact])
        h = self.decoder(self.in_proj(motion), self.mem_proj(contact))
        return motion + self.out_proj(h)


class RVQVAE(_Base):
    def __init__(self, s: Sizes, kcb: bool):
        super().__init__()
        self.encoder = encoder(s)
        self.quantizer = ResidualVQ(s)
        self.decoder = decoder(s)
        self.kcb = KCB(s) if kcb else None

    def forward(self, motion):  # [B, T, F]
        z = self.encoder(motion.permute(0, 2, 1))
        zq, commit = self.quantizer(z)
        out = self.decoder(zq).permute(0, 2, 1)
        if self.kcb is not None:
            out = self.kcb(out)
        return out, commit

    def decode(self, codes):  # [B, N, Q] -> [B, 4N, F]
        out = self.decoder(self.quantizer.embed(codes)).permute(0, 2, 1)
        return self.kcb(out) if self.kcb is not None else out


# ----------------------------------------------------------------------------- transformers


def sinusoid(length: int, dim: int):
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


class TokenTransformer(_Base):
    """Shared backbone of the masked ("mask") and residual ("res") transformers: condition token
    prepended, sinusoidal positions, nn.TransformerEncoder, Linear + GELU + LayerNorm head."""

    def __init__(self, s: Sizes, kind: str):
        super().__init__()
        self.kind, self.s = kind, s
        self.mask_id, self.pad_id = s.codes, s.codes + 1
        self.cond_proj = nn.Linear(s.clip_dim, s.latent)
        self.input_proj = nn.Linear(s.code_dim, s.latent)
        self.register_buffer("pos", sinusoid(s.tokens + 1, s.latent))
        self.pos_drop = nn.Dropout(s.t_dropout)
        layer = nn.TransformerEncoderLayer(s.latent, s.t_heads, s.t_ff, s.t_dropout,
                                           activation="gelu", batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, s.t_layers, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.Linear(s.latent, s.latent), nn.GELU(),
                                  nn.LayerNorm(s.latent))
        if kind == "mask":
            self.token_emb = nn.Embedding(s.codes + 2, s.code_dim)  # + mask id, pad id
            self.logits = nn.Linear(s.latent, s.codes)
        else:
            self.token_emb = nn.Parameter(torch.randn(s.n_q, s.codes, s.code_dim) * 0.02)
            self.quant_emb = nn.Embedding(s.n_q, s.latent)
            self.out_proj = nn.Linear(s.latent, s.code_dim)
            self.out_weight = nn.Parameter(torch.randn(s.n_q, s.codes, s.code_dim) * 0.02)

    def _backbone(self, x, cond, padding):
        """x [B, N, code_dim], cond [B, latent] -> [B, N, latent]."""
        h = torch.cat([cond[:, None], self.input_proj(x)], dim=1)
        h = self.pos_drop(h + self.pos[None, : h.shape[1]])
        key_mask = torch.cat([padding.new_zeros(padding.shape[0], 1), padding], dim=1)
        return self.head(self.encoder(h, src_key_padding_mask=key_mask)[:, 1:])

    def _cond(self, cond, force_uncond: bool):
        if force_uncond:
            cond = torch.zeros_like(cond)
        elif self.training and self.s.cond_drop > 0:
            keep = torch.rand(cond.shape[0], 1, device=cond.device) >= self.s.cond_drop
            cond = cond * keep
        return self.cond_proj(cond)

    def forward(self, ids, cond, padding, q=None, force_uncond: bool = False):
        """mask: ids [B, N] -> logits [B, N, K]; res: ids [B, N, Q] codes, q [B] layer to
        predict (layers < q are summed as input) -> logits [B, N, K]."""
        c = self._cond(cond, force_uncond)
        if self.kind == "mask":
            return self.logits(self._backbone(self.token_emb(ids), c, padding))
        n_q = ids.shape[-1]
        layer = torch.arange(n_q, device=ids.device)
        emb = self.token_emb[layer, ids.clamp_max(self.s.codes - 1)]  # [B, N, Q, D]
        active = (layer[None] < q[:, None]).to(emb.dtype)  # [B, Q]
        x = (emb * active[:, None, :, None]).sum(2)
        h = self.out_proj(self._backbone(x, c + self.quant_emb(q), padding))
        return torch.einsum("bnd,bkd->bnk", h, self.out_weight[q])

    def forward_with_cond_scale(self, ids, cond, padding, scale: float, q=None):
        logits = self(ids, cond, padding, q)
        uncond = self(ids, cond, padding, q, force_uncond=True)
        return uncond + scale * (logits - uncond)


def mask_loss(model: TokenTransformer, codes, cond):
    """Cosine-schedule random masking (~64% of the tokens on average), CE on masked tokens."""
    b, n = codes.shape
    padding = torch.zeros(b, n, dtype=torch.bool)
    ratio = torch.cos(0.5 * math.pi * torch.rand(b))
    num = (ratio * n).round().clamp(min=1)
    ranks = torch.rand(b, n).argsort(1).argsort(1)
    masked = ranks < num[:, None]
    ids = torch.where(masked, torch.full_like(codes, model.mask_id), codes)
    labels = torch.where(masked, codes, torch.full_like(codes, -100))
    logits = model(ids, cond, padding)
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1),
                           ignore_index=-100)


def res_loss(model: TokenTransformer, codes, cond):
    """codes [B, N, Q]: a random layer q in 1..Q-1 per row, CE on all its tokens."""
    b, n, n_q = codes.shape
    padding = torch.zeros(b, n, dtype=torch.bool)
    q = torch.randint(1, n_q, (b,))
    logits = model(codes, cond, padding, q)
    labels = codes.gather(2, q[:, None, None].expand(b, n, 1))[..., 0]
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1))


# ----------------------------------------------------------------------------- sampling


def top_k_filter(logits, frac: float):
    k = max(1, int(round(frac * logits.shape[-1])))
    val, ind = logits.topk(k, dim=-1)
    return torch.full_like(logits, float("-inf")).scatter_(-1, ind, val)


def gumbel_sample(logits, temperature: float = 1.0):
    u = torch.rand_like(logits).clamp(1e-20, 1.0)
    noise = -torch.log(-torch.log(u).clamp_min(1e-20))
    return (logits / max(temperature, 1e-10) + noise).argmax(-1)


def generate(s: Sizes, mask_model, res_model, vq: RVQVAE, cond) -> tuple[Any, dict[str, float]]:
    """MaskGIT base layer, residual layers 1..Q-1, VQ decoder + KCB; returns motion and the
    time of each part."""
    b, n = cond.shape[0], s.gen_frames // 4
    padding = torch.zeros(b, n, dtype=torch.bool)
    lengths = torch.full((b,), n, dtype=torch.float32)
    t0 = time.perf_counter()
    ids = torch.full((b, n), mask_model.mask_id, dtype=torch.long)
    scores = torch.zeros(b, n)
    for t in [i / max(1, s.steps - 1) for i in range(s.steps)]:  # torch.linspace(0, 1, steps)
        num = (math.cos(0.5 * math.pi * t) * lengths).round().clamp(min=1)
        ranks = scores.argsort(1).argsort(1)
        is_mask = ranks < num[:, None]
        ids = torch.where(is_mask, torch.full_like(ids, mask_model.mask_id), ids)
        logits = mask_model.forward_with_cond_scale(ids, cond, padding, s.cond_scale)
        pred = gumbel_sample(top_k_filter(logits, s.topk_frac))
        ids = torch.where(is_mask, pred, ids)
        probs = logits.softmax(-1)
        scores = probs.gather(2, pred[..., None])[..., 0].masked_fill(~is_mask, 1e5)
    t1 = time.perf_counter()
    codes = torch.zeros(b, n, s.n_q, dtype=torch.long)
    codes[..., 0] = ids
    for q in range(1, s.n_q):
        qv = torch.full((b,), q, dtype=torch.long)
        logits = res_model.forward_with_cond_scale(codes, cond, padding, s.res_cond_scale, qv)
        codes[..., q] = gumbel_sample(top_k_filter(logits, s.topk_frac))
    t2 = time.perf_counter()
    motion = vq.decode(codes)
    t3 = time.perf_counter()
    return motion, {"base_s": t1 - t0, "residual_s": t2 - t1, "decode_kcb_s": t3 - t2}


# ----------------------------------------------------------------------------- timing


def adamw(model, weight_decay: float):
    return torch.optim.AdamW(model.parameters(), lr=2e-4, betas=(0.9, 0.99),
                             weight_decay=weight_decay)


def run_timed(fn: Callable[[], Any], repeats: int, count_flops: bool) -> dict[str, Any]:
    """One warm-up call (which also counts FLOPs), then `repeats` timed calls."""
    t0 = time.perf_counter()
    flops = None
    if count_flops:
        flops = count_gflop(fn)
    else:
        fn()
    warmup = time.perf_counter() - t0
    times, parts = [], []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if isinstance(out, dict):
            parts.append(out)
    med = statistics.median(times)
    result: dict[str, Any] = {"warmup_s": warmup, "median_s": med, "min_s": min(times),
                              "max_s": max(times), "repeats": len(times)}
    if flops is not None:
        result["gflop"] = flops
        result["gflops"] = flops / med
    if parts:
        result["split_median_s"] = {k: statistics.median(p[k] for p in parts) for k in parts[0]}
    return result


def vq_step_fn(s: Sizes, kcb: bool) -> Callable[[], Any]:
    """One tokenizer training step per call (batch 32, 64-frame windows)."""
    model = RVQVAE(s, kcb).train()
    opt = adamw(model, 0.0)
    motion = torch.randn(s.vq_batch, s.window, s.feat)

    def step():
        opt.zero_grad(set_to_none=True)
        out, commit = model(motion)
        loss = F.smooth_l1_loss(out, motion) + s.commit_weight * commit
        loss.backward()
        torch.nn.utils.clip_grad_value_(model.parameters(), 0.1)
        opt.step()

    return step


def transformer_step_fn(s: Sizes, kind: str) -> Callable[[], Any]:
    """One masked ("mask") or residual ("res") transformer training step per call."""
    model = TokenTransformer(s, kind).train()
    opt = adamw(model, 1e-5)
    cond = torch.randn(s.t_batch, s.clip_dim)
    if kind == "mask":
        codes = torch.randint(0, s.codes, (s.t_batch, s.tokens))
        loss_fn = mask_loss
    else:
        codes = torch.randint(0, s.codes, (s.t_batch, s.tokens, s.n_q))
        loss_fn = res_loss

    def step():
        opt.zero_grad(set_to_none=True)
        loss_fn(model, codes, cond).backward()
        opt.step()

    return step


def generate_fn(s: Sizes, models: tuple, batch: int) -> Callable[[], dict[str, float]]:
    """The whole generation pipeline for `batch` motions per call; returns its split times."""
    mask_model, res_model, vq = models
    cond = torch.randn(batch, s.clip_dim)

    def call():
        with torch.inference_mode():
            return generate(s, mask_model, res_model, vq, cond)[1]

    return call


def case_fn(name: str, s: Sizes, gen_models: list) -> tuple[Callable[[], Any], dict[str, Any]]:
    """The callable of case `name` and its fixed facts (batch, frames or tokens).
    `gen_models` caches the generation models across the two generation cases."""
    if name.startswith("vq_step"):
        return vq_step_fn(s, name.endswith("kcb_on")), {"batch": s.vq_batch, "frames": s.window}
    if name in ("mask_step_b64", "res_step_b64"):
        return transformer_step_fn(s, name.split("_")[0]), {"batch": s.t_batch,
                                                            "tokens": s.tokens}
    if not gen_models:
        gen_models.extend([TokenTransformer(s, "mask").eval(), TokenTransformer(s, "res").eval(),
                           RVQVAE(s, kcb=True).eval()])
    batch = 1 if name == "generate_b1_196" else s.gen_batch
    return generate_fn(s, tuple(gen_models), batch), {"batch": batch, "frames": s.gen_frames}


def count_gflop(fn: Callable[[], Any]) -> float:
    """GFLOP of one call by `torch.utils.flop_counter` (matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops()) / 1e9


def matmul_gflops(n: int, repeats: int) -> dict[str, float]:
    a, b = torch.randn(n, n), torch.randn(n, n)
    with torch.inference_mode():
        a @ b
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            a @ b
            times.append(time.perf_counter() - t0)
    med, flops = statistics.median(times), 2.0 * n**3
    return {"n": n, "median_s": med, "gflops": flops / med / 1e9,
            "best_gflops": flops / min(times) / 1e9}


def machine_info(smoke: bool) -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "torch_num_threads": torch.get_num_threads(),
        "torch_num_interop_threads": torch.get_num_interop_threads(),
        "mkldnn": bool(torch.backends.mkldnn.is_available()),
        "mha_fastpath": bool(torch.backends.mha.get_fastpath_enabled()),
        "cpu_count": os.cpu_count(),
        "matmul_f32": matmul_gflops(256 if smoke else 2048, 2 if smoke else 5),
    }


def serve(names: list[str], s: Sizes, inp, out, *, smoke: bool = False) -> int:
    """`--serve`: build and warm up `names`, then answer one JSON command per input line.

    For `benchmarks/versus_torch.py`, which alternates these calls with its own so that both
    libraries are timed under the same load. First line out: `{"ready": true, "machine": ...,
    "cases": {name: {"gflop": ..., "batch": ...}}}`. Commands and replies:
        {"op": "run", "case": NAME, "calls": K}   -> {"times": [K seconds], "splits": [...]}
        {"op": "matmul", "n": N, "repeats": R}     -> matmul_gflops(N, R)
        {"op": "quit"}                             -> exits 0
    A bad command gets {"error": "..."} and the server goes on.
    """
    def reply(doc: dict[str, Any]) -> None:
        out.write(json.dumps(doc) + "\n")
        out.flush()

    gen_models: list = []
    fns, facts = {}, {}
    for name in names:
        fns[name], info = case_fn(name, s, gen_models)
        fns[name]()  # warm-up, outside the FLOP counter's overhead
        facts[name] = {**info, "gflop": count_gflop(fns[name])}
    machine = machine_info(smoke)
    reply({"ready": True, "machine": machine, "cases": facts})
    for line in inp:
        try:
            cmd = json.loads(line)
            op = cmd["op"]
            if op == "quit":
                return 0
            if op == "matmul":
                reply(matmul_gflops(int(cmd.get("n", 2048)), int(cmd.get("repeats", 3))))
            elif op == "run":
                fn = fns[cmd["case"]]
                times, splits = [], []
                for _ in range(int(cmd.get("calls", 1))):
                    t0 = time.perf_counter()
                    part = fn()
                    times.append(time.perf_counter() - t0)
                    if isinstance(part, dict):
                        splits.append(part)
                reply({"times": times, "splits": splits})
            else:
                reply({"error": f"unknown op {op!r}; expected run, matmul or quit"})
        except (KeyError, ValueError, TypeError) as e:
            reply({"error": f"bad command {line.strip()!r}: {e!r}"})
    return 0


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true",
                   help="tiny shapes and one repeat: checks the benchmark runs (CI)")
    p.add_argument("--repeats", type=int, default=5, help="timed steady-state repeats")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of: "
                   + ", ".join(CASES))
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--fastpath", action="store_true",
                   help="allow PyTorch's fused transformer inference fast path (the official "
                   "seq-first models do not take it)")
    p.add_argument("--no-flops", action="store_true", help="skip the FLOP count in the warm-up")
    p.add_argument("--out", default=None, help="also write the JSON to this file")
    p.add_argument("--serve", action="store_true",
                   help="build the cases, then time them on request (one JSON command per "
                   "stdin line; used by benchmarks/versus_torch.py)")
    return p.parse_args()


def emit(doc: dict[str, Any], out: str | None) -> None:
    text = json.dumps(doc, indent=2)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")


def main() -> int:
    args = parse_args()
    if torch is None:
        msg = (f"torch is not installed in this Python ({sys.executable}); it is not a project "
               f"dependency. To run this reference: {INSTALL}")
        if args.smoke:
            emit({"benchmark": "torch_reference", "smoke": True, "skipped": msg, "cases": []},
                 args.out)
            return 0
        print(f"error: {msg}", file=sys.stderr)
        return 2
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        print(f"error: unknown cases {unknown}; choose from {list(CASES)}", file=sys.stderr)
        return 2

    torch.set_num_threads(args.threads)
    torch.backends.mha.set_fastpath_enabled(bool(args.fastpath))
    torch.manual_seed(0)
    s = SMOKE if args.smoke else PAPER
    repeats = 1 if args.smoke else args.repeats
    flops = not args.no_flops
    if args.serve:
        return serve(names, s, sys.stdin, sys.stdout, smoke=args.smoke)
    machine = machine_info(args.smoke)
    gen_models: list = []
    cases = []
    for name in names:
        fn, facts = case_fn(name, s, gen_models)
        r = run_timed(fn, repeats, flops)
        r = {"case": name, **r, **facts}
        r["samples_per_s"] = facts["batch"] / r["median_s"]
        if "gflops" in r:
            r["fraction_of_matmul"] = r["gflops"] / machine["matmul_f32"]["gflops"]
        if not args.smoke and name in OFFICIAL_S:
            r["official_s"] = OFFICIAL_S[name]
            r["ratio_to_official"] = r["median_s"] / OFFICIAL_S[name]
        cases.append(r)

    emit({"benchmark": "torch_reference", "smoke": bool(args.smoke), "machine": machine,
          "sizes": dataclasses.asdict(s),
          "official_reference_s": {**OFFICIAL_S, "generate_b32_196_base": OFFICIAL_BASE_B32_S},
          "note": "our PyTorch re-creation of the official modules (not the official code); "
                  "gflop: torch.utils.flop_counter, matmuls/convs, warm-up call",
          "cases": cases}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
