"""`small_disk`: a real small file system for the full-disk cases."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest


@pytest.fixture
def small_disk(tmp_path):
    """`small_disk(size="3m") -> Path`: a real small file system (tmpfs) mounted under
    `tmp_path`, unmounted after the test; skips when mounting is not permitted (not root, or a
    container without the capability)."""
    mounted: list[Path] = []

    def mount(size: str = "3m") -> Path:
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        try:
            done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                                   str(where)], capture_output=True, text=True, check=False)
        except FileNotFoundError:
            pytest.skip("a small tmpfs disk cannot be mounted here: no `mount` command")
        if done.returncode != 0:
            pytest.skip(f"a small tmpfs disk cannot be mounted here (needs root): "
                        f"{done.stderr.strip() or done.returncode}")
        mounted.append(where)
        return where

    try:
        yield mount
    finally:
        for where in reversed(mounted):
            subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)
