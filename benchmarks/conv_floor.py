"""The tokenizer's convolutions alone: every convolution of the RVQ-VAE's encoder and decoder at
the training step's shapes, forward + backward (value and the gradients of input, kernel and
bias), each compiled and timed by itself, and their sum against the float32 matmul measured in
the same rounds.

A training step also runs the quantizer, the losses, the optimizer and the copies between these
ops, so its share of the matmul peak (`vq_step.py`'s `fraction_of_matmul`, XLA's FLOP count)
stays below `fraction_of_matmul` here, the share its convolutions reach on their own. The layers
are read off the model itself: the calls of `kernels.conv.conv1d` and
`kernels.upsample.upsample_conv` that its forward pass makes (traced once, nothing computed), so a
config change changes the list. Equal layers are timed once and counted as often as the model has
them. Every layer's input gradient is computed, also the first's (the step does not need that one:
its input is the data), so the sum holds one layer more than the step.

    python benchmarks/conv_floor.py [--smoke] [--batch 32] [--rounds 7] [--out f.json]
"""

from __future__ import annotations

import collections
import contextlib
import statistics
from collections.abc import Callable, Iterator

import _common
import jax
import jax.numpy as jnp
import numpy as np
import vq_step

import tcat2m_jax.nn.conv as nn_conv
from tcat2m_jax.kernels.conv import conv1d
from tcat2m_jax.kernels.upsample import upsample_conv
from tcat2m_jax.nn.build import build_tokenizer

# (op name, x shape, kernel shape, keyword arguments as sorted pairs): one layer's call.
Layer = tuple[str, tuple[int, ...], tuple[int, ...], tuple[tuple[str, object], ...]]
OPS: dict[str, Callable] = {"conv1d": conv1d, "upsample_conv": upsample_conv}


@contextlib.contextmanager
def recording() -> Iterator[list[Layer]]:
    """Record the model's convolution calls (nn/conv.py's references to the two ops)."""
    calls: list[Layer] = []
    saved = nn_conv.conv1d_op, nn_conv.upsample_conv

    def recorder(name):
        def op(x, kernel, bias=None, **kwargs):
            calls.append((name, tuple(x.shape), tuple(kernel.shape),
                          tuple(sorted(kwargs.items()))))
            return OPS[name](x, kernel, bias, **kwargs)
        return op

    nn_conv.conv1d_op, nn_conv.upsample_conv = recorder("conv1d"), recorder("upsample_conv")
    try:
        yield calls
    finally:
        nn_conv.conv1d_op, nn_conv.upsample_conv = saved


def model_layers(config) -> list[Layer]:
    """The convolutions of the encoder and decoder, in call order, at the step's shapes."""
    model = build_tokenizer(config)
    model.eval()  # dropout off: no RNG state to update inside the shape-only trace
    b, w, f = config.vq_train.batch_size, config.data.window_size, config.data.feature_dim
    with recording() as calls:
        jax.eval_shape(lambda x: model.decoder(model.encoder(x)),
                       jax.ShapeDtypeStruct((b, w, f), jnp.float32))
    return calls


def layer_call(layer: Layer, seed: int) -> tuple[Callable[[], object], float]:
    """Forward + backward of one layer, compiled, as a no-argument call; XLA's FLOP count."""
    name, x_shape, k_shape, kwargs = layer
    op = OPS[name]
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=x_shape), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=k_shape) * 0.02, jnp.float32)
    bias = jnp.zeros((k_shape[-1],), jnp.float32)

    def value(x, kernel, bias):
        return op(x, kernel, bias, **dict(kwargs))

    g = jnp.asarray(rng.normal(size=jax.eval_shape(value, x, kernel, bias).shape), jnp.float32)

    def fwd_bwd(x, kernel, bias, g):
        y, vjp = jax.vjp(value, x, kernel, bias)
        return (y, *vjp(g))

    compiled = jax.jit(fwd_bwd).lower(x, kernel, bias, g).compile()
    flops = _common.compiled_flops(compiled) or 0.0
    return (lambda: _common.block(compiled(x, kernel, bias, g))), flops


def describe(layer: Layer) -> str:
    name, x_shape, k_shape, kwargs = layer
    args = ", ".join(f"{k}={v}" for k, v in kwargs)
    return f"{name} x{list(x_shape)} kernel{list(k_shape)}" + (f" {args}" if args else "")


def main(argv: list[str] | None = None) -> None:
    def extra(p):
        p.add_argument("--batch", type=int, default=32, help="the step's batch size")
        p.add_argument("--rounds", type=int, default=7,
                       help="rounds; each measures the matmul, then times every layer once")

    args = _common.parse_args(__doc__.splitlines()[0], extra, argv)
    if args.torch_reference:
        raise SystemExit("conv_floor.py: --torch-reference does not apply (it times our "
                         "convolutions only; versus_torch.py compares whole steps)")
    if args.rounds < 1 or args.batch < 1:
        raise SystemExit(f"conv_floor.py: expected --rounds >= 1 and --batch >= 1, got "
                         f"--rounds {args.rounds} --batch {args.batch}")
    config = vq_step._config(args.smoke, 2 if args.smoke else args.batch, False, False)
    rounds = 1 if args.smoke else args.rounds
    layers = collections.Counter(model_layers(config))
    calls = {layer: layer_call(layer, i) for i, layer in enumerate(layers)}
    matmul = _common.Matmul(256 if args.smoke else 2048)
    times: dict[Layer, list[float]] = {layer: [] for layer in layers}
    matmuls = []
    for _ in range(rounds):
        matmuls.append(matmul.gflops(3)["gflops"])
        for layer, (call, _flops) in calls.items():
            call()  # the previous layer's buffers are gone; settle before timing
            times[layer] += _common.time_calls(call, 1)[0]
    cases, total_s, total_flops = [], 0.0, 0.0
    for layer, count in layers.items():
        median = statistics.median(times[layer])
        flops = calls[layer][1]
        total_s += count * median
        total_flops += count * flops
        cases.append({"layer": describe(layer), "count": count, "median_s": median,
                      "gflop": flops / 1e9, "gflops": flops / median / 1e9 if median else None})
    peak = statistics.median(matmuls)
    gflops = total_flops / total_s / 1e9
    summary = {"batch": config.vq_train.batch_size, "window": config.data.window_size,
               "layers": sum(layers.values()), "distinct_layers": len(layers),
               "total_s": total_s, "total_gflop": total_flops / 1e9, "gflops": gflops,
               "round_matmul_gflops": matmuls, "matmul_gflops": peak,
               "fraction_of_matmul": gflops / peak}
    _common.emit("conv_floor", args, cases, extra={"summary": summary})


if __name__ == "__main__":
    main()
