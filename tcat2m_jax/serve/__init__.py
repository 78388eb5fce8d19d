"""`tcat2m serve`: a local web page and a JSON API over one trained run.

    validation.py  checks of every request (pure): fields, ranges, array encodings
    worker.py      the one model worker and its bounded queue
    service.py     what a checked request does with the Python API; stored motions, downloads
    app.py         HTTP routes, static files, binding, graceful stop
    page/          the page (HTML, JS, CSS); three.js is vendored in tcat2m_jax/assets/

Usage and API: docs/serve.md.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from tcat2m_jax.serve.app import App, is_loopback, make_server, serve_until_signal, url_of
from tcat2m_jax.serve.service import Service
from tcat2m_jax.serve.validation import Limits

__all__ = ["App", "Limits", "Service", "is_loopback", "make_server", "serve"]


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def serve(run_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8000,
          allow_remote: bool = False, warmup: bool = True, max_queue: int = 16,
          limits: Limits | None = None, allowed_hosts: tuple[str, ...] = (),
          log: Callable[[str], None] = _say) -> int:
    """Load the run, bind, compile the common programs, serve until SIGINT/SIGTERM.

    ValueError before anything is loaded for a non-loopback `host` without `allow_remote`.
    `allowed_hosts`: names a request's `Host` header may carry besides the loopback ones
    (docs/serve.md). Returns the signal number that stopped the server."""
    from tcat2m_jax.pipeline import load

    if not allow_remote and not is_loopback(host):
        raise ValueError(f"--host {host}: not a loopback address; serving it lets other "
                         "machines run the model: add --allow-remote to do so")
    if allow_remote and not is_loopback(host):
        log(f"[tcat2m serve] WARNING: listening on {host}, reachable from other machines; "
            "there is no authentication, anyone who can connect can generate")
    run_dir = Path(run_dir)
    log(f"[tcat2m serve] loading {run_dir} ...")
    service = Service(load(run_dir), limits=limits, run_name=str(run_dir))
    app = App(service, max_queue=max_queue, allow_remote=allow_remote,
              allowed_hosts=allowed_hosts, log=log)
    try:
        server = make_server(app, host, port)
    except BaseException:
        app.close()
        raise
    if warmup:
        log("[tcat2m serve] compiling the programs a request runs (once; cached for later "
            "starts) ...")
        seconds = service.warmup(log)
        log(f"[tcat2m serve] warm-up done in {seconds:.1f} s")
    url = url_of(server)
    signum = serve_until_signal(
        server, app, log=log,
        on_ready=lambda: log(f"[tcat2m serve] ready: {url}  (API: {url}api/health; "
                             "Ctrl-C stops)"))
    log(f"[tcat2m serve] stopped ({signum})")
    return signum
