"""glibc malloc tuning done by `import tcat2m_jax` (tcat2m_jax/malloc.py)."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import textwrap

import pytest

import tcat2m_jax
from tcat2m_jax.malloc import ENV, tune_malloc


def _glibc() -> bool:
    try:
        ctypes.CDLL(None).gnu_get_libc_version  # noqa: B018
    except (OSError, AttributeError):
        return False
    return sys.platform.startswith("linux")


needs_glibc = pytest.mark.skipif(not _glibc(), reason="glibc (Linux) only")

# Page faults per call of a jitted program whose 48 MiB output is above glibc's largest mmap
# threshold (32 MiB): with glibc's defaults every call maps fresh pages (48 MiB / 4 KiB =
# 12,288 faults); tuned, the freed block is reused once the heap has settled.
_FAULTS = textwrap.dedent("""
    import resource
    import tcat2m_jax
    import jax, jax.numpy as jnp
    f = jax.jit(lambda x: jnp.sin(x) * 2.0)
    x = jnp.ones((12 * 2**20,), jnp.float32)
    for _ in range(30):  # the tuned heap settles within ~10 calls
        f(x).block_until_ready()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        f(x).block_until_ready()
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5
    print(tcat2m_jax.MALLOC.applied, faults)
""")


def _faults_per_call(choice: str) -> tuple[bool, float]:
    env = {**os.environ, ENV: choice}
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True,
                         text=True, check=True, timeout=300).stdout.split()
    return out[-2] == "True", float(out[-1])


@needs_glibc
def test_import_applies_the_tuning():
    if os.environ.get(ENV, "tuned") == "system":
        pytest.skip(f"{ENV}=system in this environment")
    assert tcat2m_jax.MALLOC.applied
    assert tcat2m_jax.MALLOC.reason.startswith("glibc ")


@needs_glibc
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


@needs_glibc
def test_late_tuning_says_it_is_partial():
    import jax.numpy as jnp

    jnp.ones(1).block_until_ready()  # the backend has started in this process
    result = tune_malloc()
    assert result.applied and "keep their arenas" in result.reason
