"""Shared test setup: strict numerics, and paths to the golden fixtures and the real data.

The golden fixtures (outputs of the official PyTorch modules, `tests/fixtures/golden/README.md`)
are in the repository, so a clone proves parity on its own; TCAT2M_GOLDEN points the tests at
another copy. The real HumanML3D files are not: they are read from `../shared/data` (relative to
the repository root) or TCAT2M_SHARED_DATA, and the tests that need them skip without them.
"""

from __future__ import annotations

import os
from pathlib import Path

# Tests compile with LLVM's optimisation of the machine code off: every XLA (HLO) pass still runs,
# so the tests check the same programs, whose machine code runs slower and compiles faster; a
# test run is mostly the compiling of small programs (docs/performance.md, "Test suite").
# Benchmarks measure with XLA's default (`./run.sh test` runs their --smoke mode like the tests).
# An `xla_backend_optimization_level` already in XLA_FLAGS is kept.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402 - after XLA_FLAGS, which the backend reads when it starts
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# A [B] divided by [B, 1] must raise, not silently become [B, B].
jax.config.update("jax_numpy_rank_promotion", "raise")
ROOT = Path(__file__).resolve().parents[1]


def _test_compilation_cache() -> None:
    """Compiled programs are kept between test runs (and shared by the xdist workers and the CLI
    processes the tests start) in JAX's persistent compilation cache: `.cache/xla-tests` in the
    repository, or `$TCAT2M_TEST_XLA_CACHE` (`off` disables it). Entries are keyed by the program,
    the jax/jaxlib versions and the backend, so a changed program compiles again; a clean clone
    starts empty. Nothing is written outside the repository unless the variable says so."""
    from tcat2m_jax.runtime.compile_cache import ENV, enable_compilation_cache

    # The CLI, in-process or a child process, reads the same variable (`off` included).
    os.environ[ENV] = os.environ.get("TCAT2M_TEST_XLA_CACHE", str(ROOT / ".cache" / "xla-tests"))
    enable_compilation_cache()
    # Unbounded (no LRU eviction): with a size limit JAX scans every entry of the directory on
    # each write, under a lock, which costs more than the compiles it saves. A worker that reads
    # an entry the other is still writing fails to decompress it and compiles instead.


_test_compilation_cache()
SHARED_DATA = Path(os.environ.get("TCAT2M_SHARED_DATA", ROOT.parent / "shared" / "data"))
# The one place that says where the golden fixtures are (every test reads them through it).
GOLDEN = Path(os.environ.get("TCAT2M_GOLDEN", ROOT / "tests" / "fixtures" / "golden"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data` (real HumanML3D files); skips when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"the real HumanML3D files are not at {SHARED_DATA}: put the folder (with "
                    "humanml3d/, captions/, glove/, kit/) there, beside the repository as "
                    "../shared/data, or point TCAT2M_SHARED_DATA at it")
    return SHARED_DATA


@pytest.fixture(scope="session")
def golden():
    """`golden(name)` -> dict of the arrays of `tests/fixtures/golden/NAME.npz` (`GOLDEN`)."""

    def load(name: str) -> dict[str, np.ndarray]:
        path = GOLDEN / f"{name}.npz"
        if not path.is_file():
            if "TCAT2M_GOLDEN" not in os.environ:  # the repository's own copy: never skipped
                pytest.fail(f"golden fixture missing from the repository: {path}")
            pytest.skip(f"golden fixture not found: {path} (TCAT2M_GOLDEN)")
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}

    return load


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A trained tiny run (all stages) on synthetic data, built once per session
    (`tests/_shared_run.py`): dict with `data`, `workdir`, `config`, `summaries`."""
    from tests import _shared_run

    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    return _shared_run.build(shared / "tcat2m_shared_run")


@pytest.fixture
def unchecked_shapes():
    """jaxtyping's run-time checks (pyproject.toml `addopts`) off for one test: for the tests of
    a function's own argument errors, the ValueError naming the argument that a caller meets
    outside pytest, which the checker's TypeCheckError would otherwise pre-empt."""
    import jaxtyping

    before = jaxtyping.config.jaxtyping_disable
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", before)


@pytest.fixture
def bare_run(tmp_path, monkeypatch):
    """A run directory with only its config.json; loading its models fails the test, so a CLI
    case that uses it must be refused before the pipeline is loaded."""
    import json

    from tcat2m_jax import pipeline
    from tcat2m_jax.config import load_config

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(load_config("tiny").to_dict()))

    def no_load(*args, **kwargs):
        raise AssertionError("the pipeline was loaded before the arguments were checked")

    monkeypatch.setattr(pipeline, "load", no_load)
    return run


def pytest_collection_modifyitems(config, items):
    """Tests that need the shared trained run (minutes to build once) are `slow`: the fast tier
    `pytest -m "not slow"` leaves them out; CI runs everything."""
    for item in items:
        if "tiny_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
