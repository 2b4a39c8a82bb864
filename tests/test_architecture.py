"""The shape of the code: the CLI is the top floor, imports go one way (no cycle), and each
part of the house imports only the parts ALLOWED below it."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("mafs_tools", "annotations", "training", "localization")
CLI = "mafs_tools.cli"


ALLOWED: dict[str, set[str]] = {
    "core": set(),
    "annotations": {"core"},
    "training": {"core", "annotations"},
    "localization": {"core"},
    "benchsuite": {"core", "localization"},
    "online": {"core", "localization"},
    "cli": {"core", "annotations", "training", "localization", "benchsuite", "online"},
}
"""Part -> the parts its modules may import (the house, floor by floor). ``core`` is
``mafs_tools`` without its ``cli`` and ``benchsuite``; ``localization`` reads exported
model files, so it never imports ``training`` (nor ``annotations``); the suite harness
(``mafs_tools.benchsuite``) and the online sources and sinks (``mafs_tools.online``)
drive ``localization``; the CLI (``mafs_tools.cli``) is the
top floor, which no other part imports."""


def part_of(module: str) -> str:
    """The part of the house (a key of :data:`ALLOWED`) module ``module`` belongs to."""
    if module == CLI or module.startswith(CLI + "."):
        return "cli"
    if module.startswith("mafs_tools.benchsuite"):
        return "benchsuite"
    if module.startswith("mafs_tools.online"):
        return "online"
    top = module.split(".")[0]
    return "core" if top == "mafs_tools" else top


def disallowed_imports(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import from one part into a part it may not import."""
    return sorted(
        f"{name} -> {target}"
        for name, targets in graph.items()
        for target in targets
        if part_of(target) != part_of(name) and part_of(target) not in ALLOWED[part_of(name)]
    )


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((REPO / package).rglob("*.py"))
    }


def _imports(tree: ast.Module, lazy: bool) -> list[ast.Import | ast.ImportFrom]:
    """Imports executed when the module loads (``TYPE_CHECKING`` blocks too) and, with
    ``lazy``, those inside functions as well."""
    found: list[ast.Import | ast.ImportFrom] = []
    stack: list[ast.AST] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        elif lazy or not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            stack.extend(ast.iter_child_nodes(node))
    return found


def import_graph(lazy: bool = False) -> dict[str, set[str]]:
    """Module -> the project modules it imports at module level, and with ``lazy`` also
    inside functions and through the CLI's subcommand registry."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _imports(ast.parse(path.read_text(encoding="utf-8")), lazy):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                    for alias in node.names
                ]
            graph[name].update(t for t in targets if t in modules and t != name)
    if lazy:
        from mafs_tools.cli.main import SUBCOMMANDS

        graph[f"{CLI}.main"].update(target.split(":")[0] for target in SUBCOMMANDS.values())
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph[node]):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_import_graph_has_no_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 80  # every module of the four packages was read
    assert "localization.types" in graph["localization.run"]
    assert cycles(graph) == []


def test_no_cycle_through_lazy_imports_either() -> None:
    """Imports inside functions and the CLI's registry count too: a library function that
    imports the CLI (or ``run`` <-> ``plots``) closes a cycle at run time."""
    graph = import_graph(lazy=True)
    assert "mafs_tools.cli.bench" in graph["mafs_tools.cli.main"]
    assert cycles(graph) == []


def test_every_part_imports_only_the_parts_allowed_below_it() -> None:
    graph = import_graph(lazy=True)
    assert {part_of(name) for name in graph} == set(ALLOWED)
    assert disallowed_imports(graph) == []


def test_the_part_check_finds_an_upward_import() -> None:
    graph = {
        "localization.run": {"training.trainer", "mafs_tools.geo"},
        "mafs_tools.geo": {"mafs_tools.benchsuite.harness"},
        "training.trainer": {"annotations.coco"},
    }
    assert disallowed_imports(graph) == [
        "localization.run -> training.trainer",
        "mafs_tools.geo -> mafs_tools.benchsuite.harness",
    ]


def test_the_cycle_finder_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_no_library_module_imports_the_cli() -> None:
    graph = import_graph(lazy=True)
    offenders = sorted(
        name
        for name, targets in graph.items()
        if not name.startswith(CLI) and any(t.startswith(CLI) for t in targets)
    )
    assert offenders == []


BLOCKER = f"""
import importlib, importlib.abc, pkgutil, sys

class BlockCli(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == {CLI!r} or name.startswith({CLI!r} + "."):
            raise ImportError("the CLI is blocked: " + name)
        return None

sys.meta_path.insert(0, BlockCli())
count = 0
for package in {PACKAGES!r}:
    module = importlib.import_module(package)
    count += 1
    for info in pkgutil.walk_packages(module.__path__, package + "."):
        if info.name == {CLI!r} or info.name.startswith({CLI!r} + "."):
            continue
        importlib.import_module(info.name)
        count += 1
try:
    importlib.import_module({CLI!r} + ".main")
except ImportError:
    print("IMPORTED", count, "CLI BLOCKED")
"""


def test_every_library_module_imports_with_the_cli_blocked() -> None:
    """Each module of the four packages imports in a process where importing
    ``mafs_tools.cli`` raises ImportError (also lazy imports the module runs on load)."""
    done = subprocess.run(
        [sys.executable, "-c", BLOCKER],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    count = int(done.stdout.split()[1])
    expected = sum(1 for name in _modules() if not name.startswith(CLI))
    assert count == expected
    assert done.stdout.strip().endswith("CLI BLOCKED")
