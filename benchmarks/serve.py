"""`tcat2m serve` against the Python API it wraps: batch-1 latency, and a load test.

Cases:
- `generate_b1_196_python`: `Pipeline.generate([prompt], [196], seed=s)` in this process;
- `generate_b1_196_api`: the same request through `POST /api/generate` on 127.0.0.1 (a
  keep-alive connection; JSON encoded, sent, parsed and the arrays decoded to numpy), timed in
  rounds alternating with the Python API's calls; `ratio_to_python` = API median / Python median,
  per encoding ("base64", the default, and "lists");
- `load`: N requests (196 frames, batch 1, distinct seeds) from C concurrent clients: answered,
  failed (non-200) and lost (no answer, or another request's seed), latency percentiles and
  throughput.

The server runs in this process (the `tcat2m serve` code: `App`, `ModelWorker`, the handler
threads); the one program the timed requests run is compiled before timing. With `--run RUN`
it serves that trained run; without, a run of random weights at the `--config` sizes (the
paper's, `humanml3d`, by default; `tiny` under --smoke) with the offline MiniLM text encoder.

    python benchmarks/serve.py --run runs/demo/run [--rounds 5] [--requests 50 --clients 8]
    python benchmarks/serve.py --smoke
"""

from __future__ import annotations

import base64
import http.client
import json
import statistics
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import _common
import numpy as np

PROMPT = "a person walks forward then turns left"


def extra_args(parser) -> None:
    parser.add_argument("--run", default=None, help="a trained run directory (default: "
                                                    "random weights at --config sizes)")
    parser.add_argument("--config", default=None, help="sizes of the random-weight run "
                                                       "(humanml3d; tiny under --smoke)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    parser.add_argument("--requests", type=int, default=50, help="load test: requests")
    parser.add_argument("--clients", type=int, default=8, help="load test: concurrent clients")


def random_pipeline(config_name: str):
    """A Pipeline of random weights at the config's sizes, with the config's text encoder."""
    import jax
    from flax import nnx

    from tcat2m_jax.config import load_config
    from tcat2m_jax.nn.rvq_vae import RVQVAE
    from tcat2m_jax.pipeline import Pipeline
    from tcat2m_jax.train.transformer_loop import build_stage_model, text_encoder_for

    config = load_config(config_name)
    encoder = text_encoder_for(config)
    vq = RVQVAE(config.vq, config.data, rngs=nnx.Rngs(0))
    q, k, d = config.vq.num_quantizers, config.vq.num_codes, config.vq.code_dim
    codebook = jax.random.normal(jax.random.key(1), (q, k, d)) * 0.1
    models = [build_stage_model(s, config, encoder.dim, seed=i + 2)
              for i, s in enumerate(("mask", "res"))]
    for m in (vq, *models):
        m.eval()
    return Pipeline(config=config, vq_model=vq, codebook=codebook, mask_model=models[0],
                    res_model=models[1], text_encoder=encoder)


def decode(array) -> np.ndarray:
    """An array of the response as a client decodes it (docs/serve.md): either encoding."""
    if isinstance(array, list):
        return np.asarray(array, np.float32)
    return np.frombuffer(base64.b64decode(array["data"]), "<f4").reshape(array["shape"])


class Client:
    """One keep-alive HTTP connection; `generate(body)` -> (status, doc, arrays decoded)."""

    def __init__(self, port: int):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)

    def generate(self, body: dict):
        self.conn.request("POST", "/api/generate", json.dumps(body),
                          {"Content-Type": "application/json"})
        response = self.conn.getresponse()
        doc = json.loads(response.read())
        if response.status == 200:
            for s in doc["samples"]:
                s["joints"], s["features"] = decode(s["joints"]), decode(s["features"])
        return response.status, doc

    def close(self):
        self.conn.close()


def time_latency(pipe, port: int, frames: int, *, rounds: int, calls: int, encoding: str):
    """Alternating rounds: `calls` Python API calls, then `calls` API requests."""
    client = Client(port)
    py_times, api_times, seed = [], [], 0
    body = {"prompt": PROMPT, "length": frames, "encoding": encoding}
    for _ in range(rounds):
        for _ in range(calls):
            seed += 1
            t0 = time.perf_counter()
            pipe.generate([PROMPT], [frames], seed=seed).motion(0)
            py_times.append(time.perf_counter() - t0)
        for _ in range(calls):
            seed += 1
            t0 = time.perf_counter()
            status, doc = client.generate({**body, "seed": seed})
            api_times.append(time.perf_counter() - t0)
            if status != 200:
                raise SystemExit(f"POST /api/generate answered {status}: {doc}")
    client.close()
    py, api = statistics.median(py_times), statistics.median(api_times)
    return [
        {"case": f"generate_b1_{frames}_python", "median_s": py, "min_s": min(py_times),
         "calls": len(py_times)},
        {"case": f"generate_b1_{frames}_api_{encoding}", "encoding": encoding, "median_s": api,
         "min_s": min(api_times), "calls": len(api_times), "ratio_to_python": api / py,
         "ratio_of_minima": min(api_times) / min(py_times), "overhead_ms": 1000 * (api - py)},
    ]


def load_test(port: int, frames: int, *, requests: int, clients: int) -> dict:
    seeds = list(range(10_000, 10_000 + requests))
    local = threading.local()

    def one(seed):
        if not hasattr(local, "client"):
            local.client = Client(port)
        t0 = time.perf_counter()
        try:
            status, doc = local.client.generate({"prompt": PROMPT, "length": frames,
                                                 "seed": seed})
        except OSError as e:  # no answer: counted as lost
            return None, None, time.perf_counter() - t0, str(e)
        return status, doc.get("seed"), time.perf_counter() - t0, doc.get("error")

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=clients) as pool:
        results = list(pool.map(one, seeds))
    wall = time.perf_counter() - t0
    latency = np.asarray([r[2] for r in results])
    answered = [r for r in results if r[0] is not None]
    ok = [r for r in answered if r[0] == 200]
    # Lost: no answer, or an answer that is not the request's own (another seed).
    lost = sum(r[0] is None or (r[0] == 200 and r[1] != s) for r, s in zip(results, seeds,
                                                                          strict=True))
    return {"case": f"load_{requests}x{clients}_b1_{frames}", "requests": requests,
            "clients": clients, "answered": len(answered), "ok": len(ok),
            "failed": len(answered) - len(ok), "lost": lost,
            "errors": sorted({str(r[3]) for r in answered if r[0] != 200})[:3],
            "wall_s": wall, "throughput_per_s": len(ok) / wall,
            **{f"p{q}_s": float(np.percentile(latency, q)) for q in (50, 90, 95, 99)},
            "max_s": float(latency.max())}


def main(argv=None):
    args = _common.parse_args(__doc__.splitlines()[0], extra_args, argv)
    if min(args.rounds, args.requests, args.clients) < 1:
        raise SystemExit(f"expected --rounds, --requests, --clients >= 1, got {args.rounds}, "
                         f"{args.requests}, {args.clients}")
    from tcat2m_jax.serve import App, Service, make_server

    if args.run:
        from tcat2m_jax.pipeline import load

        pipe, source = load(args.run), args.run
    else:
        name = args.config or ("tiny" if args.smoke else "humanml3d")
        pipe, source = random_pipeline(name), f"random weights, {name} sizes"
    machine = _common.machine_info(args.smoke)
    service = Service(pipe, run_name=str(source))
    app = App(service, max_queue=max(16, args.clients), log=lambda line: None)
    server = make_server(app, "127.0.0.1", 0)
    port = server.server_address[1]
    frames = pipe.config.data.max_motion_length // pipe.unit * pipe.unit
    t0 = time.perf_counter()
    pipe.generate([PROMPT], [frames])  # compiles the one program every timed request runs
    compile_s = time.perf_counter() - t0
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        rounds, calls = (1, 2) if args.smoke else (args.rounds, 3)
        cases = time_latency(pipe, port, frames, rounds=rounds, calls=calls, encoding="base64")
        cases += time_latency(pipe, port, frames, rounds=rounds, calls=calls,
                              encoding="lists")[1:]
        requests, clients = (10, 4) if args.smoke else (args.requests, args.clients)
        cases.append(load_test(port, frames, requests=requests, clients=clients))
    finally:
        server.shutdown()
        app.close()
        server.server_close()
    _common.emit("serve", args, cases, machine=machine,
                 extra={"run": str(source), "config": pipe.config.name, "frames": frames,
                        "first_call_s": compile_s})


if __name__ == "__main__":
    main()
