"""The package list for setuptools; everything else about the package is in pyproject.toml.

Every package under `tcat2m_jax/` is found, so a new subpackage ships without being listed here;
the data folders (`assets/`, `assets/models/`, `serve/page/`) are found as namespace packages and
their files are declared in pyproject.toml's `package-data`. `configs/` stays at the repository
root and ships as `tcat2m_jax.configs` (`--config tiny` works from an installed wheel):
pyproject.toml's `packages.find` can only name packages by their own folder, hence this file.
`tests/test_packaging.py` builds the wheel and checks both.
"""

from setuptools import find_namespace_packages, setup

found = find_namespace_packages(include=["tcat2m_jax", "tcat2m_jax.*"], exclude=["*__pycache__*"])
setup(packages=[*found, "tcat2m_jax.configs"])
