"""Hostile clients of `tcat2m serve`: Host headers, slow and vanishing clients, JSON bombs.

The Host rule and the JSON checks are pure functions (`serve/validation.py`); the connection
cases run a real server on 127.0.0.1 with raw sockets. Those cases never reach the model (they
are refused while the request is read), so the server's service is a stand-in that answers
`/api/health` and has the real `Limits` and the tiny config's `DataConfig`: loading a trained
run would add minutes and test nothing more here.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time

import pytest

from tcat2m_jax.config import load_config
from tcat2m_jax.serve.validation import Limits, RequestError, host_allowed, parse_json_body

# -- the Host rule ----------------------------------------------------------------------------

ANSWERED = ["localhost", "LOCALHOST", "localhost:8000", "127.0.0.1", "127.0.0.1:80",
            "127.1.2.3:65535", "127.255.255.254", "[::1]", "[::1]:8000"]
REFUSED = [
    "127.0.0.1.evil.example",  # the DNS-rebinding name of docs/serve.md
    "127.0.0.1.evil.example:8000", "127.evil.example", "127.", "127", "localhost.evil.example",
    "evil.example", "evil.example:80", "localhost@evil.example", "user@127.0.0.1",
    "127.0.0.1/evil", "127.0.0.1#x", "127.0.0.1?x", "0.0.0.0", "10.0.0.1", "[::]", "[::2]",
    "::1",  # an IPv6 literal must be bracketed in a Host header
    "[::1", "[::1]x", "[::ffff:7f00:1]", "127.0.0.1:", "127.0.0.1:http", "127.0.0.1:99999",
    "127.0.0.1:8000:1", "0177.0.0.1", "127.1", "2130706433", "0x7f.0.0.1", "", None,
    "local host", "localhost\r\nX: y", "127.0.0.1 ", "x" * 300, "localhost:٨٠٠٠",
]


@pytest.mark.parametrize("host", ANSWERED)
def test_loopback_hosts_are_answered(host):
    assert host_allowed(host)


@pytest.mark.parametrize("host", REFUSED)
def test_other_hosts_are_refused(host):
    assert not host_allowed(host)


def test_names_the_user_allowed_are_answered_and_only_those():
    assert host_allowed("Box.Lan:8000", ["box.lan"])
    assert not host_allowed("box.lan.evil.example", ["box.lan"])
    assert not host_allowed("evil.box.lan", ["box.lan"])


# -- JSON bodies ------------------------------------------------------------------------------

BAD_BODIES = [
    (b"[" * 100_000, "body: JSON nested too deeply"),
    (b'{"a":' * 100_000, "body: JSON nested too deeply"),
    (b'{"seed": ' + b"9" * 5000 + b"}", "body: invalid JSON (Exceeds the limit"),
    (b'{"prompt": "\xff"}', "body: expected UTF-8 encoded JSON"),
    (b'{"prompt": "x", "guidance_scale": NaN}', "body: invalid JSON (NaN is not JSON)"),
    (b'{"length": -Infinity}', "body: invalid JSON (-Infinity is not JSON)"),
    (b"", "body: invalid JSON"),
    (b"\x00", "body: invalid JSON"),
]


@pytest.mark.parametrize(("body", "message"), BAD_BODIES)
def test_hostile_bodies_are_400_with_a_message(body, message):
    with pytest.raises(RequestError) as e:
        parse_json_body(body, "application/json")
    assert e.value.status == 400 and e.value.message.startswith(message)


# -- a live server ----------------------------------------------------------------------------


class NoModel:
    """What `App` asks of its service on the paths these cases take (no model job runs)."""

    def __init__(self):
        self.limits = Limits()
        self.data = load_config("tiny").data

    def info(self) -> dict:
        return {"dataset": self.data.dataset}


@pytest.fixture
def server():
    from tcat2m_jax.serve import App, make_server

    logs: list[str] = []
    app = App(NoModel(), max_queue=2, read_timeout=0.5, log=logs.append)
    httpd = make_server(app, "127.0.0.1", 0)
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05},
                              daemon=True)
    thread.start()
    yield httpd, app, logs
    httpd.shutdown()
    app.close()
    httpd.server_close()


def _connect(httpd) -> socket.socket:
    return socket.create_connection(httpd.server_address[:2], timeout=10)


def _answer(sock) -> tuple[int, dict]:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length")))
    while len(body) < length:
        body += sock.recv(65536)
    return int(head.split()[1]), json.loads(body)


def _post_head(declared: int, host: str = "127.0.0.1") -> bytes:
    return (f"POST /api/generate HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json"
            f"\r\nContent-Length: {declared}\r\n\r\n").encode()


def test_the_rebinding_name_gets_403(server):
    httpd, _, _ = server
    with _connect(httpd) as s:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1.evil.example\r\n\r\n")
        status, doc = _answer(s)
    assert status == 403 and "'127.0.0.1.evil.example' is not a loopback name" in doc["error"]


def test_a_client_that_stops_sending_its_body_gets_408_and_frees_its_place(server):
    httpd, app, logs = server
    with _connect(httpd) as s:
        t0 = time.perf_counter()
        s.sendall(_post_head(1000) + b'{"prompt": ')  # 11 of 1000 declared bytes
        status, doc = _answer(s)
        waited = time.perf_counter() - t0
    assert status == 408 and doc["error"] == ("body: not received within 0.5 s "
                                              "(Content-Length 1000)")
    assert waited < 5
    assert app.wait_idle(5) and app._bodies == 0
    assert not any("Traceback" in line for line in logs)


def test_a_client_that_closes_early_gets_no_traceback(server, capfd):
    httpd, app, logs = server
    s = _connect(httpd)
    s.sendall(_post_head(1000) + b'{"prompt": ')
    s.shutdown(socket.SHUT_WR)  # the server reads 11 of 1000 bytes, then end of stream
    status, doc = _answer(s)
    s.close()
    assert status == 400 and doc["error"] == "body: 11 of the 1000 bytes of Content-Length " \
                                             "received"
    assert app.wait_idle(5)
    assert "Traceback" not in capfd.readouterr().err


def test_a_client_that_resets_before_the_answer_leaves_one_line_no_traceback(server, capfd):
    httpd, app, logs = server
    s = _connect(httpd)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.sendall(_post_head(1000))
    s.close()  # RST: the server's read fails or its answer finds no one
    assert app.wait_idle(5)
    time.sleep(0.2)
    assert "Traceback" not in capfd.readouterr().err
    assert not any("Traceback" in line for line in logs)


def test_slow_clients_count_against_the_queue(server):
    httpd, app, _ = server
    slow = [_connect(httpd) for _ in range(app.max_bodies)]  # 3 places: queue 2 + running
    try:
        for s in slow:
            s.sendall(_post_head(1000) + b"{")
        deadline = time.time() + 5
        while app._bodies < app.max_bodies and time.time() < deadline:
            time.sleep(0.01)
        with _connect(httpd) as s:
            s.sendall(_post_head(2) + b"{}")
            status, doc = _answer(s)
        assert status == 503 and doc["error"].startswith("the server is busy: 3 requests are "
                                                         "being sent")
        with _connect(httpd) as s:  # health needs no place
            s.sendall(b"GET /api/health HTTP/1.1\r\nHost: localhost\r\n\r\n")
            assert _answer(s)[0] == 200
    finally:
        for s in slow:
            s.close()


def test_a_client_that_sends_nothing_is_dropped_after_the_read_timeout(server):
    httpd, app, logs = server
    with _connect(httpd) as s:
        t0 = time.perf_counter()
        s.sendall(b"GET /api/hea")  # half a request line, then silence
        assert s.recv(100) == b""  # the server closes the connection
        assert time.perf_counter() - t0 < 5


def test_allowed_host_names_are_answered_by_the_server(server):
    httpd, app, _ = server
    app.allowed_hosts = ("box.lan",)
    for host, status in (("box.lan:8000", 200), ("BOX.LAN", 200), ("box.lan.evil.example", 403)):
        with _connect(httpd) as s:
            s.sendall(f"GET /api/health HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
            assert _answer(s)[0] == status, host


@pytest.mark.parametrize("name", ["evil/x", "a b", "-x", "x..y", "", "a@b"])
def test_allow_host_takes_only_host_names(name, capsys):
    from tcat2m_jax import cli

    with pytest.raises(SystemExit) as e:
        cli.main(["serve", "--run", "r", f"--allow-host={name}"])
    assert e.value.code == 2
    assert f"argument --allow-host: expected a host name (letters, digits, '-', '.'), got " \
           f"{name!r}" in capsys.readouterr().err
