"""Shared helpers for the microbenchmarks: timing, the machine's matmul throughput, memory, JSON.

Every benchmark imports the package (never copies it), warms up, calls `block_until_ready`,
times compilation separately from steady state and prints one JSON document whose `machine`
entry holds the float32 matmul GFLOP/s measured in the same run, so that results are compared as
ratios on these shared, noisy machines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

import tcat2m_jax.runtime.malloc

# Before any computation: the benchmarks time steady-state steps, so they run with the malloc
# settings of the training commands (tcat2m_jax/runtime/malloc.py; TCAT2M_JAX_MALLOC=system
# opts out).
tcat2m_jax.runtime.malloc.tune_malloc_if_requested(default=True)


def parse_args(description: str, extra: Callable[[argparse.ArgumentParser], None] | None = None,
               argv: list[str] | None = None) -> argparse.Namespace:
    """The options every benchmark takes, plus `extra`'s; `argv` None reads `sys.argv`."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--smoke", action="store_true",
                        help="tiny shapes and one repeat: checks the benchmark runs (CI)")
    parser.add_argument("--repeats", type=int, default=5, help="timed steady-state repeats")
    parser.add_argument("--out", default=None, help="also write the JSON to this file")
    parser.add_argument("--torch-reference", default=None, metavar="JSON",
                        help="JSON of benchmarks/torch_reference.py run on this machine just "
                             "before: adds speed-ups against it to the matching cases")
    if extra is not None:
        extra(parser)
    return parser.parse_args(argv)


def block(tree: Any) -> Any:
    return jax.tree_util.tree_map(
        lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree)


# Untimed calls after the first, before timing: with tcat2m_jax's malloc tuning the heap grows
# for a call or two before every block is reused (tcat2m_jax/runtime/malloc.py), and the benchmarks
# report the steady state.
SETTLE_CALLS = 1


def time_calls(call: Callable[[], Any], calls: int) -> tuple[list[float], Any]:
    """Wall seconds of each of `calls` calls of `call`, which must block on its own results,
    and what the last call returned (None after no call)."""
    times, out = [], None
    for _ in range(calls):
        t0 = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - t0)
    return times, out


def time_compiled(fn: Callable, *args: Any, repeats: int = 5) -> dict[str, float]:
    """Compile `jax.jit(fn)` for `args`, then time steady-state calls.

    Returns `compile_s` (lower + compile), `first_call_s`, and `median_s` / `min_s` / `max_s`
    over `repeats` calls, plus XLA's memory analysis of the compiled program (`temp_bytes`,
    `argument_bytes`, `output_bytes`) where the backend reports it.
    """
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    call = lambda: block(compiled(*args))  # noqa: E731
    (first_call_s,), _ = time_calls(call, 1)
    time_calls(call, SETTLE_CALLS)
    times, _ = time_calls(call, max(1, repeats))
    result = {
        "compile_s": compile_s,
        "first_call_s": first_call_s,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "repeats": len(times),
    }
    result.update(memory_analysis(compiled))
    return result


def compiled_flops(compiled: Any) -> float | None:
    """XLA's FLOP count of a compiled program (None where the backend does not report it)."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else None
    if not cost or "flops" not in cost:
        return None
    return float(cost["flops"])


def memory_analysis(compiled: Any) -> dict[str, int]:
    """XLA's static buffer sizes for a compiled program (peak temporaries, arguments, outputs)."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return {}
    if m is None:
        return {}
    out = {}
    for name in ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes",
                 "generated_code_size_in_bytes"):
        if hasattr(m, name):
            out[name.replace("_size_in", "")] = int(getattr(m, name))
    return out


def max_rss_bytes() -> int:
    """Peak resident memory of this process so far (Linux reports KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class Matmul:
    """One square [n, n] x [n, n] matmul on the default device, compiled and warmed up once;
    `gflops(repeats)` times it again whenever asked (interleaved benchmarks re-measure the
    machine every round)."""

    def __init__(self, n: int = 2048, dtype=jnp.float32):
        key = jax.random.key(0)
        a = jax.random.normal(key, (n, n), dtype)
        b = jax.random.normal(jax.random.fold_in(key, 1), (n, n), dtype)
        compiled = jax.jit(jnp.matmul).lower(a, b).compile()
        self.n = n
        self.call = lambda: compiled(a, b).block_until_ready()
        time_calls(self.call, 1 + SETTLE_CALLS)

    def gflops(self, repeats: int = 5) -> dict[str, float]:
        """{"n", "median_s", "gflops" (at the median), "best_gflops" (at the fastest call)}."""
        times, _ = time_calls(self.call, max(1, repeats))
        flops = 2.0 * self.n**3
        median = statistics.median(times)
        return {"n": self.n, "median_s": median, "gflops": flops / median / 1e9,
                "best_gflops": flops / min(times) / 1e9}


def matmul_gflops(n: int = 2048, repeats: int = 5, dtype=jnp.float32) -> dict[str, float]:
    """Float32 throughput of one large square matmul on the default device, GFLOP/s."""
    return Matmul(n, dtype).gflops(repeats)


def machine_info(smoke: bool) -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "malloc": tcat2m_jax.runtime.malloc.status()._asdict(),
        "matmul_f32": matmul_gflops(n=256 if smoke else 2048, repeats=2 if smoke else 5),
    }


def torch_reference_cases(path: str | None) -> dict[str, dict[str, Any]]:
    """`case -> result` from a `benchmarks/torch_reference.py` JSON (empty without a path)."""
    if not path:
        return {}
    with open(path) as f:
        doc = json.load(f)
    if doc.get("skipped"):
        raise SystemExit(f"--torch-reference {path}: that run was skipped ({doc['skipped']})")
    return {c["case"]: c for c in doc.get("cases", []) if "median_s" in c}


def torch_reference_times(path: str | None) -> dict[str, float]:
    """`case -> median_s` from a `benchmarks/torch_reference.py` JSON (empty without a path)."""
    return {k: float(c["median_s"]) for k, c in torch_reference_cases(path).items()}


def reference_utilisation(reference_gflop: float, median_s: float, matmul_gflops: float
                          ) -> dict[str, float]:
    """Throughput counted with the reference computation's FLOPs (the PyTorch re-creation's
    `torch.utils.flop_counter` count of the same step), as the issues count the official
    code's GFLOP/s. Where our step computes the same result with fewer multiply-adds (the KCB's
    folded memory, the up-sampling as 2-tap convs), this is higher than XLA's count of what
    runs (`gflops`); both are reported."""
    gflops = reference_gflop / median_s
    return {"reference_gflop": reference_gflop, "reference_gflops": gflops,
            "reference_fraction_of_matmul": gflops / matmul_gflops}


def emit(name: str, args: argparse.Namespace, cases: list[dict[str, Any]],
         extra: dict[str, Any] | None = None, machine: dict[str, Any] | None = None) -> None:
    """Print the benchmark's JSON document (and write it to `--out`)."""
    doc = {"benchmark": name, "smoke": bool(args.smoke),
           "machine": machine if machine is not None else machine_info(args.smoke),
           "cases": cases}
    if extra:
        doc.update(extra)
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
