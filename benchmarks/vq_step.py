"""Tokenizer training-step benchmark: paper config, batch 32 / 64, 64-frame windows, KCB and TCC
on / off.

Per case: compile time, steady-state step time (median over `--repeats`, state donated and fed
back as in training), samples/s, achieved GFLOP/s from XLA's cost analysis of the compiled step
next to the float32 matmul GFLOP/s measured in the same run, and XLA's static memory analysis
(arguments + temporaries + outputs - donated aliases = the step's peak device memory). With
`--torch-reference`, also the speed-up against that run and the throughput counted with its
FLOPs (`reference_gflops`, `reference_fraction_of_matmul`: the official computation's
multiply-adds per second, the way issue 5 counts the official step's ~62 GFLOP/s). The
PyTorch re-creation's step has no TCC loss: with `--tcc on` our step does that extra work.
Under a varying load, `benchmarks/versus_torch.py` times both alternately instead.

Reference (issue 5): the official PyTorch step at batch 32 takes a median 1.75 s without KCB and
6.66 s with it on the project machines (~62 GFLOP/s, ~75% of their ~83 GFLOP/s matmul peak).

    python benchmarks/vq_step.py [--smoke] [--batches 32,64] [--repeats 5] [--out f.json]
"""

from __future__ import annotations

import itertools
import json
import statistics
import sys
import time
from collections.abc import Callable

import _common
import jax
import numpy as np

from tcat2m_jax.config import Config, load_config
from tcat2m_jax.nn.build import build_tokenizer
from tcat2m_jax.nn.model_state import count_params
from tcat2m_jax.train.vq_step import init_vq_state, make_vq_step

GIB = 1024**3


def _config(smoke: bool, batch: int, kcb: bool, tcc: bool) -> Config:
    if smoke:
        base = load_config("tiny").replace(
            data={"window_size": 16},
            vq={"width": 32, "code_dim": 32, "num_codes": 32, "num_quantizers": 2, "depth": 1,
                "kcb_layers": 1, "kcb_heads": 2, "kcb_ff_dim": 64})
    else:
        base = load_config("humanml3d")
    return base.replace(vq={"use_kcb": kcb},
                        vq_train={"batch_size": batch,
                                  "tcc_weight": base.vq_train.tcc_weight if tcc else 0.0})


def _batch(config: Config, seed: int = 0) -> dict[str, np.ndarray]:
    b, w, f = config.vq_train.batch_size, config.data.window_size, config.data.feature_dim
    rng = np.random.default_rng(seed)
    pairs = np.arange(b).reshape(-1, 2)  # same-category pairs, both directions: P = B cycles
    return {"motion": rng.normal(size=(b, w, f)).astype(np.float32),
            "cycles": np.concatenate([pairs, pairs[:, ::-1]]).astype(np.int32)}


def build_case(config: Config) -> tuple[Callable[[], dict], dict]:
    """The compiled, donated training step of `config` as a no-argument call (the state is fed
    back inside, as in training; each call blocks and returns the step's metrics), and its
    static facts: parameters, compile time, XLA's FLOP count and memory analysis."""
    model = build_tokenizer(config)
    model_def, state = init_vq_state(model, config)
    n_params = count_params(state.params)
    batch = jax.device_put(_batch(config))
    step = make_vq_step(model_def, config)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch).compile()
    compile_s = time.perf_counter() - t0
    flops = _common.compiled_flops(compiled)
    mem = _common.memory_analysis(compiled)
    try:
        alias = int(compiled.memory_analysis().alias_size_in_bytes)
    except Exception:  # noqa: BLE001
        alias = 0
    peak = None
    if mem:
        peak = mem.get("argument_bytes", 0) + mem.get("temp_bytes", 0) + \
            mem.get("output_bytes", 0) - alias
    holder = {"state": state}

    def call() -> dict:
        holder["state"], metrics = compiled(holder["state"], batch)
        _common.block((holder["state"].step, metrics))
        return metrics

    b = config.vq_train.batch_size
    info = {"batch": b, "window": config.data.window_size, "kcb": config.vq.use_kcb,
            "tcc": config.vq_train.tcc_weight > 0, "params": n_params, "compile_s": compile_s,
            "flops_per_step": flops, "peak_bytes": peak,
            "peak_gib": None if peak is None else peak / GIB, "alias_bytes": alias, **mem}
    return call, info


def run_case(config: Config, repeats: int) -> dict:
    call, info = build_case(config)
    (first_s,), _ = _common.time_calls(call, 1)
    _common.time_calls(call, _common.SETTLE_CALLS)
    times, metrics = _common.time_calls(call, max(1, repeats))
    median = statistics.median(times)
    flops = info["flops_per_step"]
    return {
        **info, "first_call_s": first_s, "median_s": median,
        "min_s": min(times), "max_s": max(times), "repeats": len(times),
        "samples_per_s": info["batch"] / median,
        "gflops": None if flops is None else flops / median / 1e9,
        "loss": float(metrics["loss"]),
    }


def main() -> None:
    def extra(p):
        p.add_argument("--batches", default="32,64", help="comma-separated batch sizes")
        p.add_argument("--kcb", default="off,on", help="KCB settings to run: off,on")
        p.add_argument("--tcc", default="off,on", help="TCC settings to run: off,on")

    args = _common.parse_args(__doc__.splitlines()[0], extra)
    machine = _common.machine_info(args.smoke)
    if args.smoke:
        grid = [(4, True, True)]
        repeats = 1
    else:
        batches = [int(x) for x in args.batches.split(",")]
        kcbs = [x == "on" for x in args.kcb.split(",")]
        tccs = [x == "on" for x in args.tcc.split(",")]
        grid = list(itertools.product(batches, kcbs, tccs))
        repeats = args.repeats
    peak = machine["matmul_f32"]["gflops"]
    cases = []
    for b, kcb, tcc in grid:
        case = run_case(_config(args.smoke, b, kcb, tcc), repeats)
        if case["gflops"] is not None:
            case["fraction_of_matmul"] = case["gflops"] / peak
        cases.append(case)
        print(json.dumps(case), file=sys.stderr, flush=True)  # progress, one line per case
    reference = {"official_pytorch_batch32_median_s": {"kcb_off": 1.75, "kcb_on": 6.66},
                 "official_gflops": 62.0, "official_matmul_gflops": 83.0}
    torch_cases = _common.torch_reference_cases(args.torch_reference)
    for c in cases:
        if c["batch"] == 32 and not args.smoke:
            which = "kcb_on" if c["kcb"] else "kcb_off"
            c["speedup_vs_official"] = reference["official_pytorch_batch32_median_s"][which] \
                / c["median_s"]
            ref = torch_cases.get(f"vq_step_b32_{which}")
            if ref is not None:
                c["torch_reference_s"] = float(ref["median_s"])
                c["speedup_vs_torch_reference"] = c["torch_reference_s"] / c["median_s"]
                if "gflop" in ref:
                    c.update(_common.reference_utilisation(float(ref["gflop"]), c["median_s"],
                                                           peak))
    _common.emit("vq_step", args, cases, extra={"reference": reference,
                                                "max_rss_bytes": _common.max_rss_bytes()},
                 machine=machine)


if __name__ == "__main__":
    main()
