"""`tcat2m serve`: the local web page and JSON API over a trained run (`tcat2m_jax/serve/`)."""

from __future__ import annotations

import argparse

from tcat2m_jax.cli import checks
from tcat2m_jax.cli.checks import CLIError
from tcat2m_jax.cli.options import add_run_flag, positive_int


def _host_name(text: str) -> str:
    """`--allow-host`: a DNS name (letters, digits, '-', '.')."""
    import re

    if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,252}[A-Za-z0-9])?", text) or ".." in text:
        raise argparse.ArgumentTypeError(f"expected a host name (letters, digits, '-', '.'), "
                                         f"got {text!r}")
    return text


def cmd_serve(args: argparse.Namespace) -> int:
    """A local web page and JSON API over a trained run (`tcat2m_jax/serve/`)."""
    from tcat2m_jax.serve import Limits, serve

    if not 0 <= args.port <= 65535:
        raise CLIError(f"--port: expected a port in [0, 65535], got {args.port}")
    checks.run_config(args.run)
    serve(args.run, host=args.host, port=args.port, allow_remote=args.allow_remote,
          warmup=not args.no_warmup, max_queue=args.queue_size,
          limits=Limits(max_samples=args.max_samples), allowed_hosts=tuple(args.allow_host))
    return 0


def add_serve(sub) -> None:
    """`tcat2m serve`."""
    p = sub.add_parser("serve", help="a local web page and JSON API: type a prompt, watch the "
                                     "motion in 3D (docs/serve.md)")
    add_run_flag(p)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free one)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --host other machines can reach (no authentication)")
    p.add_argument("--allow-host", action="append", type=_host_name, default=[],
                   metavar="NAME",
                   help="also answer requests whose Host header is NAME (besides localhost, "
                        "127.0.0.0/8 and [::1]; repeatable)")
    p.add_argument("--queue-size", type=positive_int("--queue-size"), default=16,
                   help="requests waiting for the model before new ones get 503")
    p.add_argument("--max-samples", type=positive_int("--max-samples"), default=8,
                   help="most motions one request may ask for")
    p.add_argument("--no-warmup", action="store_true",
                   help="start at once; each new length then compiles on its first request")
    p.set_defaults(func=cmd_serve)
