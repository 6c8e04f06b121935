"""The engine's shape: no import cycles in engine/dem, short kernel signatures, short modules."""

from __future__ import annotations

import ast
from pathlib import Path

ENGINE_DEM = Path(__file__).resolve().parents[1] / "engine" / "dem"
MAX_KERNEL_PARAMETERS = 12
MAX_MODULE_LINES = 500


def _modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text()) for p in ENGINE_DEM.glob("*.py")}


def _imports(tree: ast.Module) -> set[str]:
    """engine.dem modules this one imports (at any depth: lazy imports count too)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith("engine.dem."):
                out.add(node.module.split(".")[2])
            elif node.module == "engine.dem":
                out.update(alias.name for alias in node.names)
    return out


def test_engine_dem_has_no_import_cycles():
    graph = {name: _imports(tree) & set(_modules()) for name, tree in _modules().items()}
    done: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:
        assert name not in path, " -> ".join((*path, name))
        if name in done:
            return
        for dep in graph[name]:
            visit(dep, (*path, name))
        done.add(name)

    for name in graph:
        visit(name, ())


def test_kernel_signatures_are_short():
    for name, tree in _modules().items():
        for node in ast.walk(tree):
            decorators = getattr(node, "decorator_list", [])
            if isinstance(node, ast.FunctionDef) and any(
                    isinstance(d, ast.Name) and d.id.startswith("njit") for d in decorators):
                n = len(node.args.args)
                assert n <= MAX_KERNEL_PARAMETERS, f"{name}.{node.name} takes {n} parameters"


def test_long_modules_say_why():
    for path in ENGINE_DEM.glob("*.py"):
        lines = path.read_text().splitlines()
        if len(lines) > MAX_MODULE_LINES:
            head = "\n".join(lines[:20]).lower()
            assert "longer than" in head or "why this module is long" in head, path.name
