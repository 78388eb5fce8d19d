"""The HTTP side of `tcat2m serve`: routes, JSON answers, static page files, start and stop.

The standard library's `ThreadingHTTPServer` (one thread per connection) in front of one
`ModelWorker`: handler threads parse and check a request (`validation.py`), queue the model work
and wait for it, so slow clients never hold the model and the model never runs two jobs at
once. Why the standard library and not an ASGI stack: docs/serve.md.

Routes:
    GET  /                            the page (serve/page/index.html)
    GET  /assets/NAME                 the page's files and the vendored three.js (a fixed list)
    GET  /api/health                  status, queue, the run's skeleton, limits, formats
    POST /api/generate                text -> motions (validation.check_generate)
    POST /api/edit                    regenerate a frame range (validation.check_edit)
    GET  /api/motions/ID/I.FORMAT     a download of a motion this server generated
"""

from __future__ import annotations

import ipaddress
import json
import re
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlsplit

from tcat2m_jax.serve.service import Service, random_seed
from tcat2m_jax.serve.validation import (
    RequestError,
    check_edit,
    check_generate,
    host_allowed,
    parse_json_body,
)
from tcat2m_jax.serve.worker import Busy, ModelWorker

PACKAGE = Path(__file__).resolve().parents[1]
# URL name -> (file inside the package, content type). Nothing else is ever read from disk.
STATIC = {
    "index.html": (PACKAGE / "serve" / "page" / "index.html", "text/html; charset=utf-8"),
    "app.js": (PACKAGE / "serve" / "page" / "app.js", "text/javascript; charset=utf-8"),
    "style.css": (PACKAGE / "serve" / "page" / "style.css", "text/css; charset=utf-8"),
    "three.module.min.js": (PACKAGE / "assets" / "three.module.min.js",
                            "text/javascript; charset=utf-8"),
    "OrbitControls.js": (PACKAGE / "assets" / "three.OrbitControls.js",
                         "text/javascript; charset=utf-8"),
    "three.LICENSE.txt": (PACKAGE / "assets" / "three.LICENSE.txt", "text/plain; charset=utf-8"),
}
DOWNLOAD = re.compile(r"/api/motions/([0-9a-f]{16})/(\d{1,4})\.([a-z.0-9]{1,16})")
READ_TIMEOUT = 10.0  # seconds a client may take to send a request line, headers or a body


@dataclass
class Response:
    status: int
    body: bytes
    content_type: str = "application/json"
    headers: dict[str, str] = field(default_factory=dict)


def json_response(status: int, doc: dict, headers: dict[str, str] | None = None) -> Response:
    body = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    return Response(status, body, "application/json", dict(headers or {}))


def error_response(status: int, message: str, headers: dict[str, str] | None = None) -> Response:
    return json_response(status, {"error": message, "status": status}, headers)


def is_loopback(host: str) -> bool:
    """True when every address `host` names is a loopback one (127.0.0.0/8, ::1)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


class App:
    """Routing and the request lifecycle, independent of sockets (`handle` is called by the
    HTTP handler with the parsed request line, headers and body)."""

    def __init__(self, service: Service, *, max_queue: int = 16,
                 request_timeout: float = 600.0, allow_remote: bool = False,
                 allowed_hosts: tuple[str, ...] = (), read_timeout: float = READ_TIMEOUT,
                 log: Callable[[str], None] | None = None):
        self.service = service
        self.worker = ModelWorker(max_queue)
        self.request_timeout = request_timeout
        self.read_timeout = read_timeout
        self.allow_remote = allow_remote
        self.allowed_hosts = tuple(allowed_hosts)
        # Requests with a body (the model's work) in flight, being read or waiting: at most
        # one per queue place and the running job, so slow clients count against the queue.
        self.max_bodies = max_queue + 1
        self._bodies = 0
        self.log = log if log is not None else (lambda line: print(line, file=sys.stderr,
                                                                   flush=True))
        self._static = {name: (path.read_bytes(), kind) for name, (path, kind) in STATIC.items()}
        self.started = time.time()
        self._inflight = 0  # requests being handled, so that a stop can wait for their answers
        self._idle = threading.Condition()

    def begin(self) -> None:
        with self._idle:
            self._inflight += 1

    def admit_body(self) -> bool:
        """Take a place for a request with a body (False: all `max_bodies` are taken)."""
        with self._idle:
            if self._bodies >= self.max_bodies:
                return False
            self._bodies += 1
            return True

    def release_body(self) -> None:
        with self._idle:
            self._bodies -= 1

    def end(self) -> None:
        with self._idle:
            self._inflight -= 1
            self._idle.notify_all()

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no request is being handled (True) or `timeout` seconds pass (False)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._inflight == 0, timeout)

    # -- dispatch -----------------------------------------------------------------------------

    def handle(self, method: str, target: str, headers, body: bytes | None) -> Response:
        try:
            self._check_host(headers.get("Host"))
            path = urlsplit(target).path
            if path.startswith("/api/"):
                return self._api(method, path, headers, body)
            name = "index.html" if path == "/" else path.removeprefix("/assets/")
            if path != "/" and not path.startswith("/assets/") or name not in self._static:
                raise RequestError(404, f"{path}: not found")
            self._method(method, ("GET", "HEAD"))
            content, kind = self._static[name]
            return Response(200, content, kind, {"Cache-Control": "no-cache"})
        except RequestError as e:
            return error_response(e.status, e.message, e.headers)
        except Exception as e:  # noqa: BLE001 - a bug: answered, logged with its traceback
            self.log("".join(traceback.format_exception(e)).rstrip())
            return error_response(500, f"internal error: {type(e).__name__}: {e}")

    def _check_host(self, host: str | None) -> None:
        """Without --allow-remote, only requests addressed to a loopback name are answered: a
        web page elsewhere cannot reach this server through a DNS name that points here
        (`validation.host_allowed`: 127.0.0.0/8, ::1, localhost, --allow-host names)."""
        if self.allow_remote:
            return
        if not host_allowed(host, self.allowed_hosts):
            shown = host if host is None or len(host) <= 100 else host[:100] + "..."
            raise RequestError(403, f"Host: {shown!r} is not a loopback name; this server "
                                    "answers only localhost, 127.0.0.0/8 and [::1] (start it "
                                    "with --allow-host NAME or --allow-remote to serve other "
                                    "names)")

    @staticmethod
    def _method(method: str, allowed: tuple[str, ...]) -> None:
        if method not in allowed:
            raise RequestError(405, f"method {method}: expected {' or '.join(allowed)}",
                               headers={"Allow": ", ".join(allowed)})

    def _api(self, method: str, path: str, headers, body: bytes | None) -> Response:
        service = self.service
        if path == "/api/health":
            self._method(method, ("GET", "HEAD"))
            return json_response(200, {"status": "ok", "uptime_s": round(time.time()
                                                                           - self.started, 1),
                                       "queue": {"waiting": self.worker.waiting(),
                                                 "max": self.worker.max_queue},
                                       **service.info()})
        if path in ("/api/generate", "/api/edit"):
            self._method(method, ("POST",))
            doc = parse_json_body(body or b"", headers.get("Content-Type"))
            check = check_generate if path == "/api/generate" else check_edit
            req = check(doc, service.data, service.limits)
            seed = random_seed() if req.seed is None else req.seed
            run = service.generate if path == "/api/generate" else service.edit
            return json_response(200, self._on_worker(lambda: run(req, seed)))
        match = DOWNLOAD.fullmatch(path)
        if match:
            self._method(method, ("GET",))
            motion_id, sample, fmt = match.group(1), int(match.group(2)), match.group(3)
            content, kind, name = self._on_worker(
                lambda: service.export(motion_id, sample, fmt))
            return Response(200, content, kind,
                            {"Content-Disposition": f'attachment; filename="{name}"'})
        raise RequestError(404, f"{path}: not found (the API is /api/health, /api/generate, "
                                "/api/edit, /api/motions/ID/I.FORMAT)")

    def _on_worker(self, job: Callable[[], object]):
        """Run `job` on the model worker and wait; 503 when the queue is full, 504 after
        `request_timeout` seconds."""
        try:
            future = self.worker.submit(job)
        except Busy as e:
            raise RequestError(503, str(e), headers={"Retry-After": "1"}) from None
        try:
            return future.result(timeout=self.request_timeout)
        except FutureTimeout:
            future.cancel()
            raise RequestError(504, f"the request took more than {self.request_timeout:g} s "
                                    "(the queue was long or the model slow); retry") from None
        except Busy as e:
            raise RequestError(503, str(e), headers={"Retry-After": "1"}) from None

    def close(self) -> None:
        self.worker.stop(timeout=self.request_timeout)


class Handler(BaseHTTPRequestHandler):
    """Adapts `BaseHTTPRequestHandler` to `App.handle` (HTTP/1.1, keep-alive)."""

    protocol_version = "HTTP/1.1"
    server_version = "tcat2m-serve"
    disable_nagle_algorithm = True  # headers and body leave at once (no delayed-ACK stall)
    app: App  # set on the subclass `make_server` builds

    def _serve(self, with_body: bool) -> None:
        t0 = time.perf_counter()
        self.app.begin()
        admitted = False
        try:
            if with_body:
                admitted = self.app.admit_body()
            if with_body and not admitted:
                self.close_connection = True  # the body is not read
                response = error_response(
                    503, f"the server is busy: {self.app.max_bodies} requests are being sent "
                         "or wait for the model; retry", {"Retry-After": "1"})
            else:
                body = self._read_body() if with_body else None
                if isinstance(body, Response):
                    response = body
                else:
                    response = self.app.handle(self.command, self.path, self.headers, body)
            self._send(response, t0)
        finally:
            if admitted:
                self.app.release_body()
            self.app.end()

    def _read_body(self) -> bytes | Response:
        length = self.headers.get("Content-Length")
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            return error_response(411, "Transfer-Encoding: not supported; send Content-Length")
        if length is None or not length.isdigit():
            self.close_connection = True
            return error_response(411, "Content-Length: required (a JSON body)")
        limit = self.app.service.limits.max_body_bytes
        if int(length) > limit:
            self.close_connection = True  # the body is not read
            return error_response(413, f"body: {int(length)} bytes, at most {limit}")
        try:
            body = self.rfile.read(int(length))
        except TimeoutError:
            self.close_connection = True
            return error_response(408, f"body: not received within {self.app.read_timeout:g} s "
                                       f"(Content-Length {int(length)})")
        if len(body) != int(length):  # the client closed early
            self.close_connection = True
            return error_response(400, f"body: {len(body)} of the {int(length)} bytes of "
                                       "Content-Length received")
        return body

    def _send(self, response: Response, t0: float) -> None:
        self.send_response(response.status)
        self.send_header("Content-Type", response.content_type)
        self.send_header("Content-Length", str(len(response.body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        if self.path.startswith("/api/"):
            self.send_header("Cache-Control", "no-store")
        for key, value in response.headers.items():
            self.send_header(key, value)
        if self.close_connection:
            self.send_header("Connection", "close")
        try:
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(response.body)
        except (BrokenPipeError, ConnectionResetError, TimeoutError) as e:
            self.close_connection = True  # the client left: nothing to answer, no traceback
            self.app.log(f"[tcat2m serve] {self.client_address[0]} {self.command} "
                         f"{urlsplit(self.path).path} {response.status}: not sent, the client "
                         f"went away ({type(e).__name__})")
            return
        self.app.log(f"[tcat2m serve] {self.client_address[0]} {self.command} "
                     f"{urlsplit(self.path).path} {response.status} "
                     f"{time.perf_counter() - t0:.3f} s")

    def do_GET(self):  # noqa: N802 - BaseHTTPRequestHandler's names
        self._serve(False)

    def do_HEAD(self):  # noqa: N802
        self._serve(False)

    def do_POST(self):  # noqa: N802
        self._serve(True)

    def do_PUT(self):  # noqa: N802
        self._serve(True)

    def do_DELETE(self):  # noqa: N802
        self._serve(False)

    def log_message(self, format, *args):  # noqa: A002 - the base class's signature
        pass  # _send logs one line per request; http.server's own lines would repeat it


class Server(ThreadingHTTPServer):
    daemon_threads = True  # a hanging client never blocks the shutdown
    allow_reuse_address = True
    log: Callable[[str], None] = staticmethod(lambda line: print(line, file=sys.stderr))

    def handle_error(self, request, client_address):
        """A connection that failed outside a request (reset, timed out): one line, no
        traceback; anything else is a bug and keeps its traceback."""
        error = sys.exc_info()[1]
        if isinstance(error, OSError):
            self.log(f"[tcat2m serve] {client_address[0]}: connection dropped "
                     f"({type(error).__name__}: {error})")
        else:
            super().handle_error(request, client_address)


def make_server(app: App, host: str = "127.0.0.1", port: int = 8000) -> Server:
    """Bind `host:port` (port 0: a free one; `server.server_address` says which)."""
    # `timeout`: StreamRequestHandler puts it on the socket, so a client that stops sending
    # (a request line, headers or a body) frees its thread after `app.read_timeout` seconds.
    handler = type("BoundHandler", (Handler,), {"app": app, "timeout": app.read_timeout})
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    server_class = type("BoundServer", (Server,), {"address_family": family,
                                                   "log": staticmethod(app.log)})
    return server_class((host, port), handler)


def url_of(server: Server) -> str:
    host, port = server.server_address[:2]
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def serve_until_signal(server: Server, app: App, *, on_ready: Callable[[], None] = lambda: None,
                       log: Callable[[str], None] = print) -> int:
    """Serve until SIGINT or SIGTERM, then stop taking connections, let the running model job
    finish, fail the queued ones with 503 and close. Returns the signal number."""
    stop = threading.Event()
    received = []

    def on_signal(signum, _frame):
        received.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2},
                              name="tcat2m-http", daemon=True)
    thread.start()
    try:
        on_ready()
        while not stop.wait(0.5):
            pass
        log(f"[tcat2m serve] {signal.Signals(received[0]).name}: stopping (the running "
            "request finishes, queued ones get 503)")
        server.shutdown()
        app.close()
        app.wait_idle(timeout=10.0)  # the answers of the finished and refused jobs go out
        server.server_close()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return received[0]
