"""The kernel modules' own tests check the CPU forms (against the plain expressions written out
in the tests), whatever TCAT2M_KERNELS says; tests/kernels/test_settings.py compares the two
settings on the whole models."""

from __future__ import annotations

import pytest

from tcat2m_jax import kernels


@pytest.fixture(autouse=True)
def cpu_kernels():
    with kernels.using("cpu"):
        yield
