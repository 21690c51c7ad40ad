"""The package's structure: no import cycles (module-level and deferred imports alike), no private imports.

The import graph is read from the source with ``ast`` (every ``import`` / ``from ... import`` statement at any
depth, so imports inside functions count, and ``importlib.import_module("motorbench....")`` with a literal
name), not from ``sys.modules``, so that a cycle hidden by a deferred import is found too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "motorbench"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(importer: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".")
    if not _is_package(importer):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(importer: str, tree: ast.AST) -> list[tuple[str, list[str]]]:
    """(imported module, names imported from it) for every import statement of the package's own modules."""
    found: list[tuple[str, list[str]]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names if alias.name.split(".")[0] == PACKAGE]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(importer, node)
            if target.split(".")[0] == PACKAGE:
                found.append((target, [alias.name for alias in node.names]))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str) and node.args[0].value.split(".")[0] == PACKAGE):
            found.append((node.args[0].value, []))
    return found


def import_graph() -> dict[str, set[str]]:
    """module -> the package modules it imports. ``from pkg import sub`` counts as importing ``pkg.sub``;
    importing ``a.b.c`` also runs ``a.b`` (an edge to every parent package the importer is not inside)."""
    graph: dict[str, set[str]] = {name: set() for name in MODULES}
    for importer, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for target, names in _imports(importer, tree):
            targets = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES] or [target]
            for t in targets:
                parts = t.split(".")
                for i in range(1, len(parts) + 1):
                    dep = ".".join(parts[:i])
                    if dep in MODULES and dep != importer and not importer.startswith(dep + "."):
                        graph[importer].add(dep)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a closed path [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = visit(start)
            if cycle:
                return cycle
    return None


def test_find_cycle_can_say_no():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_sees_deferred_and_relative_imports():
    graph = import_graph()
    # cli imports the runner inside its command functions only; the controllers use ``..errors``
    assert "motorbench.errors" in graph["motorbench.controllers.base"]
    assert any(dep != "motorbench.errors" and dep.startswith("motorbench.") for dep in graph["motorbench.cli"])
    deferred = set()
    for node in ast.walk(ast.parse(MODULES["motorbench.cli"].read_text(encoding="utf-8"))):
        if isinstance(node, ast.FunctionDef):
            for inner in ast.walk(node):
                if isinstance(inner, ast.ImportFrom) and inner.level == 1 and inner.module:
                    deferred.add(f"motorbench.{inner.module}")
    assert deferred and deferred <= graph["motorbench.cli"]


def test_the_package_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def _private_imports(importer: str, tree: ast.AST) -> list[str]:
    bad = []
    for target, names in _imports(importer, tree):
        for name in names:
            if name.startswith("_") and not (name.startswith("__") and name.endswith("__")):
                bad.append(f"{importer}: from {target} import {name}")
    module_aliases = {}
    for node in ast.walk(tree):  # ``import motorbench.x as m`` / ``from . import x``, then ``m._name``
        if isinstance(node, ast.ImportFrom) and _resolve(importer, node).split(".")[0] == PACKAGE:
            for alias in node.names:
                if f"{_resolve(importer, node)}.{alias.name}" in MODULES:
                    module_aliases[alias.asname or alias.name] = alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == PACKAGE and alias.asname:
                    module_aliases[alias.asname] = alias.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in module_aliases and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            bad.append(f"{importer}: {node.value.id}.{node.attr}")
    return bad


def test_private_import_check_can_say_no():
    tree = ast.parse("from .runner import _hidden, public\nfrom . import results\nresults._secret\n")
    assert _private_imports("motorbench.cli", tree) == [
        "motorbench.cli: from motorbench.runner import _hidden", "motorbench.cli: results._secret"]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_imports_a_private_name_of_another(module):
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    assert _private_imports(module, tree) == []
