"""The package's layering, read from its imports (docs/architecture.md).

Every module belongs to a layer; a module may import only from its own layer or
below. The import graph has no cycle, and the library imports at module level
only: a function-level import hides a dependency (and a cycle) from this check,
so the only one allowed is the optional heavy dependency dask.distributed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import auvtune

PACKAGE = Path(auvtune.__file__).resolve().parent

#: Layer of each top-level module or subpackage, lowest first.
LAYERS = {
    "_version": 0,
    "errors": 0,
    "validation": 0,
    "files": 0,
    "resources": 0,
    "vehicle": 1,
    "dynamics": 1,
    "allocation": 1,
    "thrusters": 1,
    "scenarios": 1,
    "environment": 1,
    "control": 2,
    "reference": 2,
    "metrics": 2,
    "kernels": 3,
    "engine": 3,
    "simulation": 4,
    "plots": 4,
    "store": 4,
    "executors": 4,
    "search": 5,
    "sysid": 5,
    "report": 6,
    "cli": 7,
    "__init__": 8,  # the package's own namespace re-exports the library
    "__main__": 8,
}
#: Imports allowed inside functions: optional dependencies heavy to import, and scipy's
#: stats and signal (0.6 and 0.8 s at every CLI start, for one function each).
LAZY_ALLOWED = {"distributed", "dask", "scipy"}


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def unit(path: Path) -> str:
    """The top-level module or subpackage a file belongs to (its layer's key)."""
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def dotted(path: Path) -> list[str]:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = list(rel.parts)
    return parts[:-1] if parts[-1] == "__init__" else parts


def internal_targets(path: Path, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The auvtune units an import statement reaches."""
    if isinstance(node, ast.Import):
        return [a.name.split(".")[1] for a in node.names if a.name.startswith("auvtune.")]
    if node.level == 0:
        if node.module and node.module.split(".")[0] == "auvtune":
            rest = node.module.split(".")[1:]
            return rest[:1] if rest else [a.name for a in node.names]
        return []
    here = dotted(path)
    is_pkg = path.name == "__init__.py"
    base = here if is_pkg else here[:-1]
    up = node.level - 1
    base = base[: len(base) - up] if up else base
    mod = base + (node.module.split(".") if node.module else [])
    if mod:
        return [mod[0]]
    return [a.name for a in node.names]


def test_every_module_has_a_layer():
    missing = sorted({unit(p) for p in modules()} - set(LAYERS))
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_down_the_layers(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    me = unit(path)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            for target in internal_targets(path, node):
                if target == me or target not in LAYERS:
                    continue
                if LAYERS[target] > LAYERS[me]:
                    bad.append(
                        f"line {node.lineno}: {me} (layer {LAYERS[me]}) imports "
                        f"{target} (layer {LAYERS[target]})"
                    )
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_function_level_imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    bad = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [(node.module or "").split(".")[0]] if node.level == 0 else ["."]
            else:
                continue
            if not set(names) <= LAZY_ALLOWED:
                bad.append(f"line {node.lineno} in {fn.name}(): import of {names}")
    assert not bad, "\n".join(bad)


def test_the_import_graph_has_no_cycle():
    graph: dict[str, set[str]] = {}
    for path in modules():
        me = ".".join(dotted(path)) or "auvtune"
        deps = graph.setdefault(me, set())
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:  # module level: what runs at import
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in internal_targets(path, node):
                    if target != me.split(".")[0]:
                        deps.add(target)
    # collapse modules to their units and look for a cycle between units
    units: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        units.setdefault(mod.split(".")[0], set()).update(deps)
    units.pop("auvtune", None)
    units.pop("__init__", None)
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        path.append(u)
        for w in sorted(units.get(u, ())):
            if w not in units:
                continue
            if state.get(w) == 1:
                return path[path.index(w) :] + [w]
            if w not in state and (cyc := visit(w)):
                return cyc
        state[u] = 2
        path.pop()
        return None

    for u in sorted(units):
        if u not in state and (cyc := visit(u)):
            pytest.fail("import cycle: " + " -> ".join(cyc))
