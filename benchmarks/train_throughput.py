"""Training throughput of a config's stages against the machine's matmul rate.

Per stage (tokenizer, masked transformer, residual transformer) of `--config` (default the CPU
quality config, `configs/small.py`): the jitted, donated training step at the config's batch
size is compiled once, XLA's cost analysis counts its FLOPs, the steady-state step time is the
median over `--repeats` calls, and the achieved GFLOP/s is set beside the float32 matmul
GFLOP/s measured in the same run (`fraction_of_matmul`: how close the step is to the bound of a
machine that did nothing but matmuls). Steps per second are what a training run on this machine
can reach; the wall time of a stage is about num_steps / steps_per_s plus its validations.

Inputs are random codes / windows of the real shapes (the step's cost does not depend on the
values): tokenizer windows of `data.window_size` frames, transformer clips of
`data.max_motion_length` frames (49 tokens at the default) with lengths uniform in [N/4, N]
tokens, pooled 384-d text features.

`--length-buckets K` (transformer stages): the same step timed on the batches of K equal length
buckets (`transformer_train.length_buckets`), each padded to its longest clip instead of to N;
`bucketed_step_s` is their mean (the buckets are drawn in proportion to their clips, equal
here) and `bucket_speedup` the padded step's median over it.

    python benchmarks/train_throughput.py [--smoke] [--config small] [--repeats 5]
        [--length-buckets 4] [--out f.json]
"""

from __future__ import annotations

import statistics
import sys
import time

import _common
import jax
import numpy as np

from tcat2m_jax.config import Config, load_config
from tcat2m_jax.nn.build import build_stage_model, build_tokenizer
from tcat2m_jax.nn.model_state import count_params
from tcat2m_jax.train.state import init_state
from tcat2m_jax.train.transformer_step import make_transformer_step
from tcat2m_jax.train.vq_step import init_vq_state, make_vq_step

TEXT_DIM = 384  # the offline MiniLM encoder's pooled feature


def _smoke_config() -> Config:
    return load_config("tiny").replace(
        data={"window_size": 16, "max_motion_length": 48},
        vq={"width": 32, "code_dim": 32, "num_codes": 32, "num_quantizers": 3, "depth": 1,
            "use_kcb": False},
        vq_train={"batch_size": 4}, transformer_train={"batch_size": 4},
        transformer={"num_layers": 1, "latent_dim": 32, "ff_dim": 64})


def _vq_case(config: Config):
    model = build_tokenizer(config)
    model_def, state = init_vq_state(model, config)
    b, w, f = config.vq_train.batch_size, config.data.window_size, config.data.feature_dim
    rng = np.random.default_rng(0)
    pairs = np.arange(b).reshape(-1, 2)
    batch = {"motion": rng.normal(size=(b, w, f)).astype(np.float32),
             "cycles": np.concatenate([pairs, pairs[:, ::-1]]).astype(np.int32)}
    return make_vq_step(model_def, config), state, batch, config.vq_train


def bucket_ranges(n: int, buckets: int) -> list[tuple[int, int]]:
    """The token-length ranges [lo, hi] of `buckets` equal buckets of lengths uniform in
    [n // 4, n]."""
    lo = max(1, n // 4)
    edges = [lo + round((n + 1 - lo) * i / buckets) for i in range(buckets + 1)]
    return [(a, b - 1) for a, b in zip(edges, edges[1:], strict=False)]


def _transformer_case(config: Config, stage: str, lengths_range: tuple[int, int] | None = None):
    """The stage's step, state and one batch; `lengths_range` (lo, hi): the clips of a length
    bucket, the batch padded to hi tokens (default: lengths in [N/4, N], padded to N)."""
    model = build_stage_model(stage, config, TEXT_DIM, seed=0)
    model_def, state = init_state(model, config.stage_train(stage))
    b = config.stage_train(stage).batch_size
    n = config.data.max_motion_length // config.data.unit_length
    lo, n = lengths_range or (max(1, n // 4), n)
    q, k = config.vq.num_quantizers, config.vq.num_codes
    rng = np.random.default_rng(0)
    lengths = rng.integers(lo, n + 1, size=b).astype(np.int32)
    codes = rng.integers(0, k, size=(b, n, q)).astype(np.int32)
    codes = np.where(np.arange(n)[None, :, None] < lengths[:, None, None], codes, -1)
    batch = {"codes": codes, "lengths": lengths,
             "cond": rng.normal(size=(b, TEXT_DIM)).astype(np.float32),
             "frames": lengths * config.data.unit_length}
    return make_transformer_step(model_def, stage, config, TEXT_DIM), state, batch, \
        config.stage_train(stage)


def _median_step_s(step, state, batch, repeats: int) -> float:
    compiled = step.lower(state, batch).compile()
    holder = {"state": state}

    def call():
        holder["state"], metrics = compiled(holder["state"], batch)
        _common.block((holder["state"].step, metrics))

    _common.time_calls(call, 1 + _common.SETTLE_CALLS)
    return statistics.median(_common.time_calls(call, max(1, repeats))[0])


def run_stage(stage: str, config: Config, repeats: int, peak_gflops: float,
              length_buckets: int = 1) -> dict:
    step, state, batch, train = (_vq_case(config) if stage == "vq"
                                 else _transformer_case(config, stage))
    batch = jax.device_put(batch)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch).compile()
    compile_s = time.perf_counter() - t0
    flops = _common.compiled_flops(compiled)
    holder = {"state": state}

    def call():
        holder["state"], metrics = compiled(holder["state"], batch)
        _common.block((holder["state"].step, metrics))

    _common.time_calls(call, 1 + _common.SETTLE_CALLS)
    times, _ = _common.time_calls(call, max(1, repeats))
    median = statistics.median(times)
    gflops = None if flops is None else flops / median / 1e9
    out = {"stage": stage, "batch": train.batch_size, "params": count_params(state.params),
           "compile_s": compile_s, "median_s": median, "min_s": min(times),
           "steps_per_s": 1.0 / median, "flops_per_step": flops, "gflops": gflops,
           "fraction_of_matmul": None if gflops is None else gflops / peak_gflops,
           "num_steps": train.num_steps,
           "estimated_stage_s": train.num_steps * median}
    if stage != "vq" and length_buckets > 1:
        n = config.data.max_motion_length // config.data.unit_length
        ranges = bucket_ranges(n, length_buckets)
        per_bucket = [_median_step_s(*_transformer_case(config, stage, r)[:3], repeats)
                      for r in ranges]
        bucketed = float(np.mean(per_bucket))
        out.update({"length_buckets": [list(r) for r in ranges],
                    "bucket_median_s": per_bucket, "bucketed_step_s": bucketed,
                    "bucket_speedup": median / bucketed})
    return out


def main() -> None:
    def extra(p):
        p.add_argument("--config", default="small", help="preset name or config .py")
        p.add_argument("--stages", default="vq,mask,res", help="comma-separated stages")
        p.add_argument("--length-buckets", type=int, default=4,
                       help="also time the transformer steps on this many length buckets (1: no)")

    args = _common.parse_args(__doc__.splitlines()[0], extra)
    machine = _common.machine_info(args.smoke)
    config = _smoke_config() if args.smoke else load_config(args.config)
    peak = machine["matmul_f32"]["gflops"]
    cases = []
    for stage in args.stages.split(","):
        case = run_stage(stage, config, 1 if args.smoke else args.repeats, peak,
                         length_buckets=args.length_buckets)
        cases.append(case)
        print(f"[train_throughput] {case}", file=sys.stderr, flush=True)
    _common.emit("train_throughput", args, cases, extra={"config": config.name},
                 machine=machine)


if __name__ == "__main__":
    main()
