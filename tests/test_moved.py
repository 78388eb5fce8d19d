"""Release 0.1's import paths (tcat2m_jax/moved.py): each warns and is the moved module itself."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from tcat2m_jax.moved import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_warns_and_is_the_new_module(old):
    new = importlib.import_module(MOVED[old])
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=MOVED[old].replace(".", r"\.")):
        alias = importlib.import_module(old)
    assert alias is new


def test_from_import_of_a_name_and_unknown_module_in_a_fresh_process():
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            "try:\n    from tcat2m_jax.io.shipped import shipped_run\n"
            "except DeprecationWarning as w:\n    print('warned', w)\n"
            "warnings.simplefilter('ignore')\n"
            "from tcat2m_jax.io.shipped import shipped_run\n"
            "from tcat2m_jax.store.shipped import shipped_run as new\n"
            "assert shipped_run is new\n"
            "try:\n    import tcat2m_jax.io.not_a_module\n"
            "except ModuleNotFoundError:\n    print('refused')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "warned tcat2m_jax.io.shipped moved to tcat2m_jax.store.shipped" in out.stdout
    assert "refused" in out.stdout
