"""A `tcat2m serve` server on 127.0.0.1 over the shared tiny run, started once per session."""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from dataclasses import dataclass

import pytest


@dataclass
class Live:
    url: str  # http://127.0.0.1:PORT/
    app: object  # tcat2m_jax.serve.App
    pipe: object  # the server's Pipeline
    warmup_lines: list[str]

    def request(self, path: str, body=None, *, method: str | None = None,
                headers: dict[str, str] | None = None, timeout: float = 120.0):
        """(status, headers, body bytes) of one request; a dict body is sent as JSON."""
        data = body
        hdrs = dict(headers or {})
        if isinstance(body, dict):
            data = json.dumps(body).encode()
            hdrs.setdefault("Content-Type", "application/json")
        req = urllib.request.Request(self.url.rstrip("/") + path, data=data, headers=hdrs,
                                     method=method)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return r.status, dict(r.headers), r.read()
        except urllib.error.HTTPError as e:
            return e.code, dict(e.headers), e.read()

    def json(self, path: str, body=None, **kwargs):
        status, headers, content = self.request(path, body, **kwargs)
        return status, json.loads(content)


@pytest.fixture(scope="session")
def live(tiny_run):
    """The server: the run loaded, every warm-up program compiled, serving on a free port."""
    from tcat2m_jax.pipeline import load
    from tcat2m_jax.serve import App, Service, make_server
    from tcat2m_jax.serve.app import url_of

    pipe = load(tiny_run["workdir"])
    service = Service(pipe, run_name="tiny")
    logs: list[str] = []
    app = App(service, max_queue=16, log=logs.append)
    server = make_server(app, "127.0.0.1", 0)
    lines: list[str] = []
    service.warmup(lines.append)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                              daemon=True)
    thread.start()
    yield Live(url=url_of(server), app=app, pipe=pipe, warmup_lines=lines)
    server.shutdown()
    app.close()
    server.server_close()
