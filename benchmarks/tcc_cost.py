"""Cost of the TCC alignment loss (`tcat2m_jax.ops.tcc.alignment_loss`), forward + backward.

Run: `python benchmarks/tcc_cost.py [--smoke] [--rss] [--out FILE]`. Prints one JSON document.

Cases: the official all-ordered-pairs layout (P = B (B - 1) 2-cycles), same-category pairs
(P = B: each clip paired with another clip of its category, groups of 8) and random 3-cycles
dense enough for the Gram formulation ("cycles3", where "auto" picks "gram"; each timed beside
"direct"), over a grid of
B, N (steps), D (dims). For each: compile time, steady-state median, XLA temp bytes (peak
temporaries of the compiled program), optionally max RSS of a fresh process per case (`--rss`),
the FLOPs our formulation performs and the FLOPs the official formulation performs, the achieved
GFLOP/s of each beside the float32 matmul GFLOP/s measured in the same run, and the same loss by
the "direct" formulation (vmap over cycles forming every soft neighbour, the official math) as
the alternative, where it fits in memory and time.

How cost grows (forward + backward ~ 3x forward; L = 2, l2 similarity):
* official / direct: 3 * 6 P N^2 D FLOPs and O(P N D) memory (soft neighbours): for all pairs
  ~18 B^2 N^2 D, i.e. quadratic in B, quadratic in N, linear in D.
* ours, all pairs ("pairs"): one [B N, B N] Gram matmul, 2 (B N)^2 D forward and one more in
  the backward pass (symmetric custom JVP), plus ~12 N^3 per ordered pair for the soft
  alignment weights: 4 B^2 N^2 D + 12 B^2 N^3. Still quadratic in B, but the D term is a single
  large matmul and the per-pair work is O(N^3), independent of D; memory O(B^2 N^2)
  (the Gram and the per-pair [N, N] buffers; `chunk_size` caps the per-pair part).
* ours, same-category cycles ("direct", as the official): linear in P.
* ours, dense cycles ("gram"): the Gram matmul as for "pairs" plus ~12 (L - 1) N^3 per cycle.
* L > 2: every extra hop adds one cross block (2 N^2 D) and 4 N^3 per cycle.
Official reference (issue 3, same 2-core machine, float32): B=64 N=16 D=512 all pairs 1.11 s
median (9.7 GFLOP, ~83 GFLOP/s matmul); B=256: 25.9 s and 20.6 GiB.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import _common
import jax
import jax.numpy as jnp
import numpy as np

from tcat2m_jax.ops import tcc

OFFICIAL = {  # (B, N, D) -> (seconds, bytes, matmul GFLOP/s of that machine), from issue 3
    (64, 16, 512): (1.11, None, 83.0),
    (256, 16, 512): (25.9, 20.6 * 2**30, 83.0),
}


def official_flops(p: int, n: int, d: int, length: int = 2) -> float:
    """Forward + backward matmul FLOPs of the official formulation: per cycle L similarity
    matmuls and L - 1 soft-neighbour matmuls of 2 N^2 D each; the backward pass twice that."""
    return 3.0 * p * (2 * length - 1) * 2 * n * n * d


def our_flops(method: str, b: int, n: int, d: int, p: int, length: int = 2) -> float:
    """Forward + backward matmul FLOPs our formulation performs (l2 similarity)."""
    hop = 2 * 2 * n**3  # weights @ cross block, weights @ self block
    if method == "pairs":  # all B^2 pairs, diagonal included; Gram fwd + one bwd matmul
        return 2 * 2.0 * (b * n) ** 2 * d + 3.0 * (2 * b * n * n * d + b * b * hop)
    if method == "gram":
        return 2 * 2.0 * (b * n) ** 2 * d + 3.0 * (2 * b * n * n * d + p * (length - 1) * hop)
    if method == "direct":
        return official_flops(p, n, d, length)
    raise ValueError(f"method: unknown {method!r}")


def category_cycles(b: int, group: int = 8) -> np.ndarray:
    """P = B same-category pairs: clip i with the next clip of its group of `group`."""
    i = np.arange(b)
    j = (i // group) * group + (i % group + 1) % group
    return np.stack([i, j], -1).astype(np.int32)


def random_cycles(b: int, p: int, length: int = 3, seed: int = 0) -> np.ndarray:
    """P cycles of `length` distinct clips each, drawn at random (the Gram formulations' case:
    longer cycles that share clips)."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.permutation(b)[:length] for _ in range(p)]).astype(np.int32)


def _dense_cases(b: int, n: int, d: int, ps: tuple[int, ...]) -> list[dict]:
    """P random 3-cycles for each P in `ps` (P L > 2 B: "auto" picks "gram"), each beside
    "direct"."""
    return [dict(layout="cycles3", b=b, n=n, d=d, p=p, method=m)
            for p in ps for m in ("auto", "direct")]


def grid(smoke: bool) -> list[dict]:
    if smoke:
        return [dict(layout="all_pairs", b=4, n=8, d=16, method="auto"),
                dict(layout="all_pairs", b=4, n=8, d=16, method="direct"),
                *_dense_cases(8, 8, 16, ps=(32, 8)),
                dict(layout="category", b=8, n=8, d=16, method="auto")]
    cases = []
    for b, n, d in [(16, 16, 512), (64, 16, 128), (64, 32, 512), (64, 16, 512), (256, 16, 512)]:
        cases.append(dict(layout="all_pairs", b=b, n=n, d=d, method="auto"))
        if b * b * n * d <= 64 * 64 * 32 * 512:  # direct at B=256 needs ~10 GiB and minutes
            cases.append(dict(layout="all_pairs", b=b, n=n, d=d, method="direct"))
    cases.append(dict(layout="all_pairs", b=256, n=16, d=512, method="auto", chunk=16384))
    for b in (64, 256):
        cases.append(dict(layout="category", b=b, n=16, d=512, method="auto"))
        cases.append(dict(layout="category", b=b, n=16, d=512, method="direct"))
    cases += _dense_cases(64, 16, 512, ps=(2048, 256))
    return cases


def run_case(case: dict, repeats: int) -> dict:
    b, n, d = case["b"], case["n"], case["d"]
    if case["layout"] == "cycles3":
        cycles = random_cycles(b, case["p"])
    else:
        cycles = tcc.all_ordered_pairs(b) if case["layout"] == "all_pairs" else category_cycles(b)
    p, length = cycles.shape
    method = tcc._resolve_method(case["method"], b, (p, length), False)
    embs = jax.random.normal(jax.random.key(0), (b, n, d), jnp.float32)
    cyc = jnp.asarray(cycles)

    def loss_and_grad(x, c):
        return jax.value_and_grad(lambda x: tcc.alignment_loss(
            x, c, method=method, chunk_size=case.get("chunk")))(x)

    timing = _common.time_compiled(loss_and_grad, embs, cyc, repeats=repeats)
    ours, official = our_flops(method, b, n, d, p, length), official_flops(p, n, d, length)
    out = dict(case, p=int(p), length=int(length), method=method, **timing,
               flops=ours, official_flops=official,
               gflops=ours / timing["median_s"] / 1e9,
               official_equiv_gflops=official / timing["median_s"] / 1e9,
               max_rss_bytes=_common.max_rss_bytes())
    return out


def main() -> None:
    args = _common.parse_args(__doc__.splitlines()[0], lambda p: (
        p.add_argument("--rss", action="store_true",
                       help="run each case in a fresh process and record its max RSS"),
        p.add_argument("--layout", default=None, choices=("all_pairs", "category", "cycles3"),
                       help="only the cases of this cycle layout"),
        p.add_argument("--case", default=None, help=argparse.SUPPRESS)))
    repeats = 1 if args.smoke else args.repeats
    if args.case is not None:  # child process of --rss
        print(json.dumps(run_case(json.loads(args.case), repeats)))
        return
    machine = _common.machine_info(args.smoke)
    matmul = machine["matmul_f32"]["gflops"]
    results = []
    for case in [c for c in grid(args.smoke) if args.layout in (None, c["layout"])]:
        if args.rss:
            proc = subprocess.run(
                [sys.executable, str(Path(__file__)), "--case", json.dumps(case),
                 "--repeats", str(repeats)] + (["--smoke"] if args.smoke else []),
                check=True, capture_output=True, text=True)
            res = json.loads(proc.stdout.strip().splitlines()[-1])
        else:
            res = run_case(case, repeats)
            res.pop("max_rss_bytes")  # cumulative in one process: not per case
        res["fraction_of_matmul"] = res["gflops"] / matmul
        ref = OFFICIAL.get((res["b"], res["n"], res["d"]))
        if ref is not None and res["layout"] == "all_pairs":
            # Official time rescaled to this run's matmul speed (the machine is shared).
            official_here = ref[0] * ref[2] / matmul
            res["official_s_reference"] = ref[0]
            res["official_s_rescaled"] = official_here
            res["speedup_vs_official_rescaled"] = official_here / res["median_s"]
            res["speedup_vs_official_raw"] = ref[0] / res["median_s"]
        results.append(res)
        print(json.dumps({k: res[k] for k in ("layout", "b", "n", "d", "p", "method",
                                              "median_s", "compile_s")}),
              file=sys.stderr, flush=True)
    # Same-run ratios: our formulation against the direct one on the same case.
    for r in results:
        twin = [o for o in results if o["method"] == "direct" and r["method"] != "direct"
                and all(o[k] == r[k] for k in ("layout", "b", "n", "d", "p"))]
        if twin:
            r["speedup_vs_direct"] = twin[0]["median_s"] / r["median_s"]
    _common.emit("tcc_cost", args, results, machine=machine,
                 extra={"official_reference": {f"B{k[0]}_N{k[1]}_D{k[2]}": v
                                               for k, v in OFFICIAL.items()}})


if __name__ == "__main__":
    main()
