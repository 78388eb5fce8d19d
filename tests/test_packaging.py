"""The wheel that `pip install .` installs: every subpackage and every tracked data file is in it,
and setuptools builds it without a warning (docs/design.md, section 10).

The wheel is built offline from a copy of the files git tracks (a stale `build/` or a file left
untracked in the checkout cannot hide a missing declaration), with the environment's own
setuptools (`--no-build-isolation`; the `test` extra installs it). A fresh-venv `pip install .`
and every entry point from it is `./run.sh unlocked`, run by CI.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow  # a child pip process, ~20 s


def _tracked(*paths: str) -> list[str]:
    """Paths (relative to the repository root) git tracks under `paths`; skips outside a clone."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--", *paths], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"the packaging test reads the tracked files with git: {e}")
    return [p for p in out.split("\0") if p and (ROOT / p).is_file()]  # deleted, not committed


def _require_backend() -> None:
    """The build backend pyproject.toml asks for, in this environment (no download)."""
    wanted = re.search(r'"setuptools>=(\d+)"', (ROOT / "pyproject.toml").read_text())
    assert wanted, "pyproject.toml: [build-system] requires no longer names setuptools>=N"
    try:
        have = metadata.version("setuptools")
    except metadata.PackageNotFoundError:
        have = "none"
    if not have[0].isdigit() or int(have.split(".")[0]) < int(wanted.group(1)):
        pytest.skip(f"building the wheel offline needs setuptools>={wanted.group(1)} in this "
                    f"environment (found {have}); `pip install -e '.[test]'` installs it")


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[list[str], str]:
    """(names in the wheel, pip's verbose build output)."""
    _require_backend()
    base = tmp_path_factory.mktemp("wheel")
    src, out = base / "src", base / "out"
    for rel in _tracked():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    run = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "-v", "-w", str(out), str(src)],
        cwd=base, env=env, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, f"pip wheel failed:\n{log[-4000:]}"
    (wheel,) = out.glob("tcat2m_jax-*.whl")
    with zipfile.ZipFile(wheel) as z:
        return z.namelist(), log


def test_every_subpackage_is_in_the_wheel(built):
    names = set(built[0])
    packages = sorted(str(Path(p).parent) for p in _tracked("tcat2m_jax")
                      if Path(p).name == "__init__.py")
    assert "tcat2m_jax" in packages and len(packages) > 5, packages
    missing = [p for p in packages if f"{p}/__init__.py" not in names]
    assert not missing, f"subpackages left out of the wheel: {missing}"
    # Every module, too: a package can be listed and still lose files.
    modules = [p for p in _tracked("tcat2m_jax") if p.endswith(".py")]
    assert not [m for m in modules if m not in names]
    # configs/ (repository root) ships as tcat2m_jax.configs.
    configs = [f"tcat2m_jax/configs/{Path(p).name}" for p in _tracked("configs")
               if p.endswith(".py")]
    assert "tcat2m_jax/configs/tiny.py" in configs
    assert not [c for c in configs if c not in names], sorted(names)


def test_every_tracked_data_file_is_in_the_wheel(built):
    names = set(built[0])
    data = [p for p in _tracked("tcat2m_jax") if not p.endswith(".py")]
    assert "tcat2m_jax/serve/page/index.html" in data and "tcat2m_jax/assets/bone_map.json" in data
    missing = [p for p in data if p not in names]
    assert not missing, (f"tracked data files left out of the wheel (declare them in "
                         f"pyproject.toml [tool.setuptools.package-data]): {missing}")
    # Nothing but the package and its metadata.
    stray = sorted(n for n in names if not n.startswith(("tcat2m_jax/", "tcat2m_jax-")))
    assert not stray, stray


def test_setuptools_builds_without_a_warning(built):
    # e.g. "Package 'tcat2m_jax.serve.page' is absent from the `packages` configuration", which
    # setuptools prints for data folders that are not declared (and will stop shipping).
    warnings = [line.strip() for line in built[1].splitlines() if re.search("warn", line, re.I)]
    assert not warnings, "\n".join(warnings)
