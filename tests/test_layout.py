"""The package layout: the four packages stack ``marine_env`` <- ``shields`` <- ``agents`` <-
``scripts`` (no import runs back up), and no two modules import each other, directly or through
others (the import graph read from the source, imports inside functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("marine_env", "shields", "agents", "scripts")  # each may import those before it


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The first-party modules ``path`` imports (a package's ``__init__`` counts only where
    the import names the package itself)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{alias.name}" for alias in node.names] + [node.module]
        else:
            continue
        for name in names:
            if name in modules:
                out.add(name)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def test_no_import_runs_back_up_the_package_stack():
    rank = {package: i for i, package in enumerate(PACKAGES)}
    upward = [(a, b) for a, targets in _graph().items() for b in targets
              if rank[b.split(".")[0]] > rank[a.split(".")[0]]]
    assert not upward, upward


def test_the_module_import_graph_has_no_cycles():
    graph = {name: {t for t in targets if not t.endswith("__init__")}
             for name, targets in _graph().items()}
    packages = {name for name, path in _modules().items() if path.name == "__init__.py"}
    # a package's face re-exports its modules: an import of the package is not a cycle with them
    graph = {name: targets - packages for name, targets in graph.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                cycles.append(path[path.index(target):] + [target])
            elif target not in state:
                visit(target, path + [target])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles
