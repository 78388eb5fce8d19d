"""glibc malloc tuning (tcat2m_jax/runtime/malloc.py): who applies it, that it stops the faults."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import textwrap

import pytest

from tcat2m_jax import cli
from tcat2m_jax.runtime.malloc import ENV, tune_malloc, tune_malloc_if_requested


def _glibc() -> bool:
    try:
        ctypes.CDLL(None).gnu_get_libc_version  # noqa: B018
    except (OSError, AttributeError):
        return False
    return sys.platform.startswith("linux")


needs_glibc = pytest.mark.skipif(not _glibc(), reason="glibc (Linux) only")

# Page faults per call of a jitted program whose 48 MiB output is above glibc's largest mmap
# threshold (32 MiB): with glibc's defaults every call maps fresh pages (48 MiB / 4 KiB =
# 12,288 faults); tuned, the freed block is reused once the heap has settled (under load the
# order of frees varies and the heap may grow again now and then, hence the quietest window).
_FAULTS = textwrap.dedent("""
    import resource
    import tcat2m_jax.runtime.malloc
    import jax, jax.numpy as jnp
    f = jax.jit(lambda x: jnp.sin(x) * 2.0)
    x = jnp.ones((12 * 2**20,), jnp.float32)
    for _ in range(20):  # the tuned heap settles within ~10 calls on a quiet machine
        f(x).block_until_ready()
    windows = []  # faults per call over windows of 5 calls; the quietest one is reported
    for _ in range(6):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(5):
            f(x).block_until_ready()
        windows.append((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5)
    print(tcat2m_jax.runtime.malloc.status().applied, min(windows))
""")


def _python(choice: str | None, *args: str, check: bool = True
            ) -> subprocess.CompletedProcess:
    """`python *args` in a fresh process with $TCAT2M_JAX_MALLOC = `choice` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != ENV}
    if choice is not None:
        env[ENV] = choice
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                          check=check, timeout=300)


def _faults_per_call(choice: str) -> tuple[bool, float]:
    out = _python(choice, "-c", _FAULTS).stdout.split()
    return out[-2] == "True", float(out[-1])


def _status_after_import(choice: str | None) -> str:
    return _python(choice, "-c", "import tcat2m_jax.runtime.malloc as m; print(m.status())").stdout


@needs_glibc
@pytest.mark.slow  # child processes
def test_import_tunes_only_on_request():
    assert "applied=False" in _status_after_import(None)
    assert "applied=True" in _status_after_import("tuned")
    assert "applied=False" in _status_after_import("system")


@needs_glibc
@pytest.mark.slow  # child processes
def test_tuning_stops_the_per_call_page_faults():
    tuned_applied, tuned = _faults_per_call("tuned")
    system_applied, system = _faults_per_call("system")
    assert tuned_applied and not system_applied
    assert system > 10_000, system  # glibc's default: a fresh mmap per call
    assert tuned < 0.05 * system, (tuned, system)


def test_opt_out_and_bad_values(monkeypatch):
    for choice in (" System ", "off"):
        monkeypatch.setenv(ENV, choice)
        result = tune_malloc()
        assert not result.applied and choice.strip().lower() in result.reason
    monkeypatch.setenv(ENV, "fast")
    with pytest.raises(ValueError, match=ENV) as e:
        tune_malloc()
    assert "'fast'" in str(e.value) and "tuned" in str(e.value)


def test_training_commands_ask_for_it(monkeypatch, tmp_path):
    import tcat2m_jax.runtime.malloc

    calls = []
    monkeypatch.setattr(tcat2m_jax.runtime.malloc, "tune_malloc_if_requested",
                        lambda *, default: calls.append(default))
    missing = str(tmp_path / "missing")
    cli.main(["train-vq", "--data", missing, "--workdir", str(tmp_path / "w")])
    cli.main(["render", missing, "--out", str(tmp_path / "a.gif")])
    assert calls == [True, False]


def test_bad_value_is_a_cli_error(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(ENV, "fast")
    code = cli.main(["render", str(tmp_path / "x.npy"), "--out", str(tmp_path / "a.gif")])
    assert code == 2 and ENV in capsys.readouterr().err


@pytest.mark.slow  # child processes
def test_bad_value_warns_on_import_and_stops_the_cli(tmp_path):
    code = "import warnings; warnings.simplefilter('always'); import tcat2m_jax"
    warned = _python("fast", "-c", code, check=False)
    assert warned.returncode == 0 and ENV in warned.stderr and "'fast'" in warned.stderr
    cli_run = _python("fast", "-m", "tcat2m_jax.cli", "render", str(tmp_path / "x.npy"),
                      "--out", str(tmp_path / "a.gif"), check=False)
    assert cli_run.returncode == 2
    assert "tcat2m: error:" in cli_run.stderr and ENV in cli_run.stderr


def test_not_requested(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    result = tune_malloc_if_requested(default=False)
    assert not result.applied and "not requested" in result.reason


@needs_glibc
def test_late_tuning_says_it_is_partial():
    import jax.numpy as jnp

    jnp.ones(1).block_until_ready()  # the backend has started in this process
    result = tune_malloc()
    assert result.applied and "keep their arenas" in result.reason
