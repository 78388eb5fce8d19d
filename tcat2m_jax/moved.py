"""Import paths of release 0.1 that moved (issue 34's new house), kept working for one release.

`import tcat2m_jax.io.run_dir` (or `from tcat2m_jax.io.shipped import shipped_run`) still
works: it warns `DeprecationWarning` naming the new path and hands back the moved module itself
(the same object, so `isinstance` checks and monkeypatching act on the real module). The paths
go away in the release after 0.1. `python -m` under an old path is not kept: run the new one
(`python -m tcat2m_jax.store.shipped`). Names that changed module as well: `read_bvh` and
`bvh_forward_kinematics` are in `formats.bvh` (the BVH text format), `check_joints` in
`export.joints`; `tcat2m_jax.io.bvh` and `tcat2m_jax.io.export` no longer hand them on.

    MOVED[old dotted path] -> new dotted path
    install()   puts the alias finder first on `sys.meta_path` (the package's __init__ does)
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

__all__ = ["MOVED", "install"]

_IO = {
    "bone_names": "export.bone_names", "bvh": "export.bvh", "bvh_dataset": "data.bvh_dataset",
    "export": "export.joints", "final_dir": "store.final", "import_evaluator": "official.evaluator",
    "import_transformers": "official.transformers", "import_vq": "official.tokenizer",
    "mesh": "export.mesh", "motion_export": "export", "official": "official.release",
    "official_config": "official.options", "outputs": "export.folder",
    "progress": "runtime.progress", "render": "export.render", "render_mesh": "export.render_mesh",
    "run_dir": "store.run_dir", "shipped": "store.shipped", "smpl_npz": "export.smpl_npz",
    "state_dict": "official.fill", "text_cache": "store.text_cache",
}
MOVED: dict[str, str] = {
    **{f"tcat2m_jax.io.{old}": f"tcat2m_jax.{new}" for old, new in _IO.items()},
    "tcat2m_jax.config_overrides": "tcat2m_jax.config.overrides",
    "tcat2m_jax.tcc_params": "tcat2m_jax.config.tcc",
    "tcat2m_jax.malloc": "tcat2m_jax.runtime.malloc",
    "tcat2m_jax.compile_cache": "tcat2m_jax.runtime.compile_cache",
    "tcat2m_jax.data.arrays": "tcat2m_jax.formats.npy",
    "tcat2m_jax.nn.models": "tcat2m_jax.nn.build",
    "tcat2m_jax.train.step": "tcat2m_jax.train.step_builder",
}
_OLD_PACKAGE = "tcat2m_jax.io"  # gone: only its moved modules are found under it


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname == _OLD_PACKAGE or fullname in MOVED:
            return importlib.machinery.ModuleSpec(fullname, self,
                                                  is_package=fullname == _OLD_PACKAGE)
        return None

    def create_module(self, spec):
        if spec.name == _OLD_PACKAGE:
            module = types.ModuleType(spec.name, "Moved in 0.2: see tcat2m_jax.moved.MOVED.")
            module.__path__ = []
            return module
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; the old path goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


def install() -> None:
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.insert(0, _Alias())
