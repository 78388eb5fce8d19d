"""`tcat2m serve` on the command line: refused arguments in one line before the run is
loaded; a real server process stops cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from tcat2m_jax import cli

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("args, message", [
    (["--host", "0.0.0.0"], "--host 0.0.0.0: not a loopback address; serving it lets other "
                            "machines run the model: add --allow-remote"),
    (["--port", "70000"], "--port: expected a port in [0, 65535], got 70000"),
])
def test_bad_arguments_are_one_line_before_loading(bare_run, capsys, args, message):
    assert cli.main(["serve", "--run", str(bare_run), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_a_missing_run_is_one_line(tmp_path, capsys):
    assert cli.main(["serve", "--run", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_server_process_stops_cleanly_on_a_signal(tiny_run, tmp_path, signum):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TCAT2M_COMPILATION_CACHE="off")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tcat2m_jax.cli", "serve", "--run", str(tiny_run["workdir"]),
         "--port", "0", "--no-warmup"], cwd=tmp_path, env=env, stderr=subprocess.PIPE,
        text=True)
    try:
        lines = []
        deadline = time.time() + 180
        url = None
        while url is None and time.time() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            found = re.search(r"ready: (http://127\.0\.0\.1:\d+/)", line)
            url = found and found.group(1)
        assert url, "".join(lines)
        with urllib.request.urlopen(url + "api/health", timeout=30) as r:
            assert json.loads(r.read())["status"] == "ok"
        # A request in flight when the signal comes (no warm-up: it compiles for seconds) is
        # still answered.
        answer = {}
        request = urllib.request.Request(
            url + "api/generate", data=json.dumps({"prompt": "a person walks", "length": 100,
                                                   "seed": 4}).encode(),
            headers={"Content-Type": "application/json"})

        def post():
            with urllib.request.urlopen(request, timeout=120) as r:
                answer.update(status=r.status, doc=json.loads(r.read()))

        client = threading.Thread(target=post)
        client.start()
        time.sleep(1.0)
        proc.send_signal(signum)
        rest = proc.communicate(timeout=120)[1]
        client.join(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, rest
    name = signal.Signals(signum).name
    assert f"{name}: stopping" in rest and "stopped" in rest, rest
    assert answer["status"] == 200 and answer["doc"]["samples"][0]["length"] == 100
    with pytest.raises(OSError):  # the port is closed
        urllib.request.urlopen(url + "api/health", timeout=5)
