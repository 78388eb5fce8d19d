"""The package's import graph: imports run one way (docs/design.md section 1), and no circle.

Floors, lowest first; a module may import its own package and anything on a lower floor:

    1  config, runtime, formats, fs             foundations: the configuration (schema, --set,
                                                the TCC loss's settings), process knobs
                                                (allocator, compile cache, progress), file
                                                formats without Flax, safe writes
    2  motion, kernels -> ops                   pure math (no Flax); ops may use kernels
    2.5 export                                  saving a motion for animators (BVH, glTF, SMPL,
                                                renders; no Flax)
    3  nn                                       Flax modules, text encoders (`nn/text/`)
    4  data                                     datasets (MiniLM's word vectors through `nn.text`)
    5  store, official, eval, train             side by side, one way: run storage; the official
                                                import (reads and writes runs); eval may use
                                                both; train may use all three
    6  pipeline                                 the Python API
    7  tcat2m_jax (its __init__), serve         the package's face, the HTTP server
    8  cli                                      the command line (its checks, the demo)

Every import counts, those inside functions too (a lazy import still runs when called), read
with `ast` from the source (nothing is imported). A module of the package that no floor names
fails the test, so a new package has to be placed here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "tcat2m_jax"
# Package (first name under tcat2m_jax, or a root module) -> floor. 5.x: one floor, ordered.
FLOORS = {
    "config": 1, "runtime": 1, "formats": 1, "fs": 1, "moved": 1,
    "motion": 2, "kernels": 2, "ops": 2.1,
    "export": 2.5,
    "nn": 3,
    "data": 4,
    "store": 5.0, "official": 5.1, "eval": 5.2, "train": 5.3,
    "pipeline": 6,
    # "": the package's __init__
    "": 7, "serve": 7,
    "cli": 8,
}
NO_FLAX = ("config", "runtime", "formats", "motion", "kernels", "ops", "export")
# Arrows the floors allow that must still never be: (from package, to package, why).
NEVER = [("pipeline", "train",
          "inference reads a run through store/run_dir.py, never training code")]


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package under `root`."""
    out = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The module `name` refers to: itself, or the longest module prefix (a name in it)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> dict[str, int]:
    """Modules of the package that `module` imports -> the line of the first such import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package, up level - 1
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[:len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{alias.name}" for alias in node.names] or [base]
        for name in names:
            if name != PACKAGE and not name.startswith(PACKAGE + "."):
                continue
            target = _resolve(name, modules)
            if target is not None and target != module:
                found.setdefault(target, node.lineno)
    return found


def graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    modules = module_files(root)
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def upward_imports(edges: dict[str, dict[str, int]]) -> list[str]:
    """'a.py:LINE imports b (floor x above floor y)' for every import that runs back up."""
    out = []
    for module, targets in sorted(edges.items()):
        own = FLOORS[package_of(module)]
        for target, line in sorted(targets.items()):
            theirs = FLOORS[package_of(target)]
            if package_of(target) != package_of(module) and theirs >= own:
                out.append(f"{module}:{line} imports {target} (floor {theirs} is not below "
                           f"{package_of(module) or PACKAGE}'s floor {own})")
    return out


def cycles(edges: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


@pytest.fixture(scope="module")
def edges() -> dict[str, dict[str, int]]:
    return graph()


def test_every_package_has_a_floor(edges):
    unplaced = sorted({package_of(m) for m in edges} - set(FLOORS))
    assert not unplaced, f"place these in FLOORS (tests/test_layering.py): {unplaced}"


def test_no_import_runs_back_up(edges):
    up = upward_imports(edges)
    assert not up, "imports that run back up:\n" + "\n".join(up)


def test_nevers(edges):
    bad = [f"{m}:{line} imports {t}: {why}" for src, dst, why in NEVER
           for m, targets in sorted(edges.items()) if package_of(m) == src
           for t, line in sorted(targets.items()) if package_of(t) == dst]
    assert not bad, "\n".join(bad)


def test_no_circle(edges):
    found = cycles(edges)
    assert not found, "modules that import each other in a circle:\n" + "\n".join(
        " <-> ".join(c) for c in found)


def test_pure_floors_never_import_flax():
    bad = []
    for module, path in module_files().items():
        if package_of(module) not in NO_FLAX:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{module}:{node.lineno} imports {n}" for n in names
                    if n == "flax" or n.startswith("flax.")]
    assert not bad, "\n".join(bad)


def test_the_checks_can_fail(tmp_path):
    """The graph reader sees a lazy upward import and a circle (a tiny fake package)."""
    pkg = tmp_path / PACKAGE
    (pkg / "nn").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "nn" / "__init__.py").write_text("")
    (pkg / "nn" / "a.py").write_text("def f():\n    from tcat2m_jax.pipeline import load\n")
    (pkg / "nn" / "b.py").write_text("from . import c\n")
    (pkg / "nn" / "c.py").write_text("import tcat2m_jax.nn.b\n")
    (pkg / "pipeline.py").write_text("from tcat2m_jax.nn import a\n")
    fake = graph(tmp_path)
    assert upward_imports(fake) == ["tcat2m_jax.nn.a:2 imports tcat2m_jax.pipeline (floor 6 is "
                                    "not below nn's floor 3)"]
    assert cycles(fake) == [["tcat2m_jax.nn.a", "tcat2m_jax.pipeline"],
                            ["tcat2m_jax.nn.b", "tcat2m_jax.nn.c"]]
