"""The CLI's persistent XLA compilation cache (tcat2m_jax/runtime/compile_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import pytest

from tcat2m_jax.runtime.compile_cache import ENV, default_cache_dir, enable_compilation_cache


@pytest.fixture
def restore_cache_config():
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes")
    saved = {k: getattr(jax.config, k) for k in keys}
    yield
    for k, v in saved.items():
        jax.config.update(k, v)


def test_off_and_default_locations(monkeypatch, tmp_path):
    for off in ("off", "OFF", "0", "none"):
        monkeypatch.setenv(ENV, off)
        assert enable_compilation_cache() is None
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "tcat2m_jax" / "xla"


def test_unusable_directory_warns_and_disables(tmp_path, capsys, restore_cache_config):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert enable_compilation_cache(blocker / "xla") is None
    err = capsys.readouterr().err
    assert "compilation cache disabled" in err and ENV in err


def test_enabled_cache_is_used(tmp_path, restore_cache_config):
    d = enable_compilation_cache(tmp_path / "xla")
    assert d == tmp_path / "xla" and jax.config.jax_compilation_cache_dir == str(d)


@pytest.mark.slow  # child processes
def test_a_second_process_reads_what_the_first_wrote(tmp_path):
    """Two processes compile the same program: the first writes entries, the second finds
    them (JAX's '/jax/compilation_cache/cache_hits' event) instead of compiling again."""
    code = ("import jax, jax.numpy as jnp\n"
            "from jax import monitoring\n"
            "from tcat2m_jax.runtime.compile_cache import enable_compilation_cache\n"
            "events = []\n"
            "monitoring.register_event_listener(lambda name, **kw: events.append(name))\n"
            "enable_compilation_cache()\n"
            "f = jax.jit(lambda x: jnp.tanh(x @ x.T).sum())\n"
            "print(float(f(jnp.ones((64, 64)))))\n"
            "import sys; print(' '.join(events), file=sys.stderr)\n")
    env = {**os.environ, ENV: str(tmp_path / "xla"), "JAX_PLATFORMS": "cpu"}
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True)
    entries = list((tmp_path / "xla").iterdir())
    assert entries, first.stderr[-2000:]
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                            text=True, check=True)
    assert second.stdout == first.stdout
    assert "/jax/compilation_cache/cache_hits" in second.stderr, second.stderr[-2000:]
    assert "/jax/compilation_cache/cache_hits" not in first.stderr


def test_public_api_reexport(tmp_path, restore_cache_config):
    import tcat2m_jax

    assert tcat2m_jax.enable_compilation_cache(tmp_path / "c") == tmp_path / "c"
    assert tcat2m_jax.enable_compilation_cache("off") is None
