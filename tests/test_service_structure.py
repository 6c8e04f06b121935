"""The project's shape: no import cycles in engine/, service/ and worker/, the service's layers
(HTTP on top of the domain on top of the store), short modules, and an API process without
numba.

An import anywhere in a module counts as an arrow (at module level or inside a function: a
deferred import still runs); only imports under ``if TYPE_CHECKING:`` do not, since they never
run (annotations only).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("engine", "service", "worker")
MAX_MODULE_LINES = 500
# Packages whose shape is their owners' (work in progress there): engine/dem has its own shape
# test (tests/test_engine_structure.py); the others are measured but not held to the rule here.
LENGTH_RULE_EXEMPT = ("engine.dem", "engine.measure", "engine.gap", "engine.calib")


def _module_files() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _module_files()


def _known(name: str) -> str | None:
    """The project module ``name`` is, or lies in (a name imported from a module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:``."""
    out: list[ast.AST] = []
    stack = [tree]
    while stack:
        node = stack.pop()
        out.append(node)
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and ast.unparse(child.test).endswith("TYPE_CHECKING"):
                stack.extend(child.orelse)
                continue
            stack.append(child)
    return out


def _imports(module: str, path: Path) -> set[str]:
    out = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in _runtime_nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(filter(None, (_known(a.name) for a in node.names)))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            for alias in node.names:
                target = f"{base}.{alias.name}"
                found = target if target in MODULES else _known(base)
                if found:
                    out.add(found)
    out.discard(module)
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(GRAPH[v]):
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
                found.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles():
    cycles = _cycles()
    assert not cycles, "\n".join(
        " <-> ".join(c) + ": " + "; ".join(f"{m} -> {sorted(GRAPH[m] & set(c))}" for m in c)
        for c in cycles)


def _reach(sources: list[str]) -> set[str]:
    """Every module reachable from ``sources`` (deferred imports included)."""
    seen: set[str] = set()
    todo = list(sources)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(GRAPH[m])
    return seen


def _in(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


# (modules, packages they may not import directly)
LAYER_RULES = [
    ("engine", ("service", "worker")),
    ("service.store", ("service.domain", "service.http", "service.cli", "service.schemas",
                       "service.client")),
    ("service.schemas", ("service.domain", "service.http", "service.cli", "service.client",
                         "service.store.db", "service.store.models", "service.store.queue")),
    ("service.domain", ("service.http", "service.cli", "service.client")),
    ("worker", ("service.http", "service.domain", "service.cli", "service.client")),
]


def test_layers_import_only_downwards():
    bad = [f"{m} -> {d}" for layer, banned in LAYER_RULES for m in GRAPH if _in(m, layer)
           for d in GRAPH[m] if _in(d, *banned)]
    assert not bad, bad


def test_worker_never_reaches_the_http_layer():
    """Not even through a deferred import of something it imports."""
    reached = _reach([m for m in GRAPH if _in(m, "worker")])
    assert not [m for m in reached if _in(m, "service.http", "service.domain")]


def test_long_modules_say_why():
    for name, path in MODULES.items():
        if _in(name, *LENGTH_RULE_EXEMPT):
            continue
        lines = path.read_text().splitlines()
        if len(lines) > MAX_MODULE_LINES:
            doc = (ast.get_docstring(ast.parse(path.read_text())) or "").lower()
            assert "longer than" in doc or "why this module is long" in doc, (
                f"{name}: {len(lines)} lines and no reason in its docstring")


def test_the_api_process_never_imports_numba(tmp_path: Path):
    code = (
        "import sys\n"
        "from service.config import Settings\n"
        "from service.http.app import create_app\n"
        f"create_app(Settings(db_path={str(tmp_path / 'x.sqlite')!r}, workers=0))\n"
        "import service.domain.workflow, service.domain.bayes_workflow, service.cli.commands\n"
        "heavy = [m for m in ('numba', 'engine.dem.simulation', 'engine.dem.step') "
        "if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]


def test_the_stage_literals_are_the_stage_table():
    """The schemas cannot import the domain: their stage names are tied to the table here."""
    from typing import get_args

    from service.domain.stages import DECIDED, STAGES
    from service.schemas.study import DecidedStage, StageName

    assert set(get_args(StageName)) == {*STAGES, "bayes"}  # bayes: its own state machine
    assert get_args(DecidedStage) == DECIDED

