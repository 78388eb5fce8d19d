"""Generation and transformer-training cost at the paper's sizes (random weights).

Cases:
- `generate`: the whole pipeline (10 base MaskGIT steps with guidance, cond and uncond in one
  batched call; residual layers 1..5 with guidance; VQ decoder + KCB; de-normalisation; FK) for
  batch 1 and 32 at 196 frames, and batch 32 with mixed lengths (40..196 frames) with and without
  length bucketing (the unbucketed run computes every row at 49 tokens, as the official code).
- `train_step`: one jitted masked-transformer / residual-transformer step at batch 64, 49 tokens.

Reference (issue 6, measured on this 2-core machine type with the official PyTorch modules,
torch 2.13.0, 2 threads, ~83 GFLOP/s float32 matmul): base-transformer training step 3.08 s,
residual step 3.49 s, whole pipeline 18.4 s per 32 motions at 196 frames. Compare ratios: the
machine's matmul GFLOP/s measured in this run is in `machine`.

    python benchmarks/generate.py [--smoke] [--out FILE]
"""

from __future__ import annotations

from collections.abc import Callable

import _common
import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.config import load_config
from tcat2m_jax.nn.build import build_stage_model
from tcat2m_jax.nn.rvq_vae import RVQVAE
from tcat2m_jax.pipeline import Pipeline
from tcat2m_jax.train.state import init_state
from tcat2m_jax.train.transformer_step import make_transformer_step

OFFICIAL = {"pipeline_b32_196_s": 18.4, "mask_step_b64_s": 3.08, "res_step_b64_s": 3.49}
TEXT_DIM = 512  # CLIP ViT-B/32, as the paper


def build(config):
    vq = RVQVAE(config.vq, config.data, rngs=nnx.Rngs(0))
    vq.eval()
    q, k, d = config.vq.num_quantizers, config.vq.num_codes, config.vq.code_dim
    codebook = jax.random.normal(jax.random.key(1), (q, k, d)) * 0.1
    mask = build_stage_model("mask", config, TEXT_DIM, seed=2)
    res = build_stage_model("res", config, TEXT_DIM, seed=3)
    mask.eval()
    res.eval()
    return Pipeline(config=config, vq_model=vq, codebook=codebook, mask_model=mask,
                    res_model=res, text_encoder=None)


def generate_fn(pipe, frames, *, bucket=True) -> Callable[[int], None]:
    """`call(seed)`: the whole pipeline for `frames` (one motion per entry), random conditions."""
    cond = np.asarray(jax.random.normal(jax.random.key(5), (len(frames), TEXT_DIM)), np.float32)
    frames = np.asarray(frames, np.int32)

    def call(seed: int) -> None:
        pipe.generate_from_features(cond, frames, key=jax.random.key(seed), bucket=bucket)

    return call


def time_generate(pipe, frames, *, repeats, bucket=True):
    call = generate_fn(pipe, frames, bucket=bucket)
    (first,), _ = _common.time_calls(lambda: call(0), 1)
    settle = iter(range(100, 100 + _common.SETTLE_CALLS))
    _common.time_calls(lambda: call(next(settle)), _common.SETTLE_CALLS)
    seeds = iter(range(1, repeats + 1))
    times, _ = _common.time_calls(lambda: call(next(seeds)), repeats)
    med = float(np.median(times))
    return {"first_call_s": first, "compile_s_est": max(0.0, first - med), "median_s": med,
            "min_s": float(np.min(times)), "samples_per_s": len(frames) / med,
            "repeats": repeats}


def train_step_fn(config, stage, batch_size) -> tuple[Callable[[], None], float]:
    """The jitted masked ("mask") or residual ("res") transformer step as a no-argument call
    (state fed back inside; blocks), and XLA's FLOP count of one step."""
    model = build_stage_model(stage, config, TEXT_DIM, seed=0)
    tr = config.stage_train(stage)
    model_def, state = init_state(model, tr)
    step = make_transformer_step(model_def, stage, config, TEXT_DIM)
    n, q, k = config.data.max_motion_length // 4, config.vq.num_quantizers, config.vq.num_codes
    rng = np.random.default_rng(0)
    batch = {"codes": jnp.asarray(rng.integers(0, k, (batch_size, n, q)), jnp.int32),
             "lengths": jnp.full((batch_size,), n, jnp.int32),
             "frames": jnp.full((batch_size,), 4 * n, jnp.int32),
             "cond": jnp.asarray(rng.normal(size=(batch_size, TEXT_DIM)), jnp.float32)}
    flops = _common.compiled_flops(step.lower(state, batch).compile()) or 0.0
    holder = {"state": state}

    def call() -> None:
        holder["state"], m = step(holder["state"], batch)
        jax.block_until_ready(m)

    return call, flops


def time_train_step(config, stage, batch_size, *, repeats):
    call, flops = train_step_fn(config, stage, batch_size)
    (first,), _ = _common.time_calls(call, 1)
    _common.time_calls(call, _common.SETTLE_CALLS)
    times, _ = _common.time_calls(call, repeats)
    med = float(np.median(times))
    return {"first_call_s": first, "median_s": med, "min_s": float(np.min(times)),
            "gflop": flops / 1e9, "gflops": flops / med / 1e9 if flops else None,
            "repeats": repeats}


def main():
    args = _common.parse_args(__doc__.splitlines()[0])
    config = load_config("tiny" if args.smoke else "humanml3d")
    repeats = 1 if args.smoke else args.repeats
    machine = _common.machine_info(args.smoke)
    pipe = build(config)
    full = config.data.max_motion_length
    rng = np.random.default_rng(0)
    mixed = (rng.integers(10, full // 4 + 1, 32) * 4).tolist()
    torch_times = _common.torch_reference_times(args.torch_reference)
    torch_case = {"generate_b1_196": "generate_b1_196", "generate_b32_196": "generate_b32_196",
                  "train_step_mask_b64": "mask_step_b64", "train_step_res_b64": "res_step_b64"}
    cases = []
    for name, frames, bucket in (
        ("generate_b1_196", [full], True),
        ("generate_b32_196", [full] * (4 if args.smoke else 32), True),
        ("generate_b32_mixed_bucketed", mixed[: 4 if args.smoke else 32], True),
        ("generate_b32_mixed_unbucketed", mixed[: 4 if args.smoke else 32], False),
    ):
        r = time_generate(pipe, frames, repeats=repeats, bucket=bucket)
        r.update(case=name, batch=len(frames), frames=frames if "mixed" in name else frames[0])
        if name == "generate_b32_196" and not args.smoke:
            r["official_s"] = OFFICIAL["pipeline_b32_196_s"]
            r["speedup_vs_official"] = OFFICIAL["pipeline_b32_196_s"] / r["median_s"]
        cases.append(r)
    for stage, ref in (("mask", "mask_step_b64_s"), ("res", "res_step_b64_s")):
        r = time_train_step(config, stage, 8 if args.smoke else 64, repeats=repeats)
        r.update(case=f"train_step_{stage}_b64", batch=8 if args.smoke else 64)
        if not args.smoke:
            r["official_s"] = OFFICIAL[ref]
            r["speedup_vs_official"] = OFFICIAL[ref] / r["median_s"]
        if r.get("gflops"):
            r["fraction_of_matmul"] = r["gflops"] / machine["matmul_f32"]["gflops"]
        cases.append(r)
    for r in cases:
        ref = torch_times.get(torch_case.get(r["case"], ""))
        if ref is not None and not args.smoke:
            r["torch_reference_s"] = ref
            r["speedup_vs_torch_reference"] = ref / r["median_s"]
    _common.emit("generate", args, cases, machine=machine,
                 extra={"config": config.name, "official_reference": OFFICIAL})


if __name__ == "__main__":
    main()
