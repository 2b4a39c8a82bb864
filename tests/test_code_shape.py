"""Shape of the code base (issue 25): no library function longer than MAX_FUNCTION_LINES
and no class longer than MAX_CLASS_LINES, in every package."""

from __future__ import annotations

import ast
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mafs_tools", "training", "localization", "annotations")
MAX_FUNCTION_LINES = 60
"""Lines from ``def`` to the last statement, docstring included (click decorators not)."""
MAX_CLASS_LINES = 250
"""Lines from ``class`` to its last statement."""


def _long(
    root: Path, limit: int, kinds: tuple[type[ast.AST], ...], packages: Sequence[str]
) -> list[str]:
    found = []
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, kinds):
                    lines = (node.end_lineno or node.lineno) - node.lineno + 1
                    if lines > limit:
                        where = path.relative_to(root).as_posix()
                        found.append(f"{where}:{node.lineno} {node.name} ({lines} lines)")
    return found


def long_functions(root: Path, limit: int, packages: Sequence[str] = PACKAGES) -> list[str]:
    """``path:line name (N lines)`` of every function or method over ``limit`` lines."""
    return _long(root, limit, (ast.FunctionDef, ast.AsyncFunctionDef), packages)


def long_classes(root: Path, limit: int, packages: Sequence[str] = PACKAGES) -> list[str]:
    """``path:line name (N lines)`` of every class over ``limit`` lines."""
    return _long(root, limit, (ast.ClassDef,), packages)


def test_no_library_function_is_over_60_lines() -> None:
    assert long_functions(ROOT, MAX_FUNCTION_LINES) == []


def test_no_library_class_is_over_250_lines() -> None:
    assert long_classes(ROOT, MAX_CLASS_LINES) == []


def test_the_length_check_finds_a_long_function(tmp_path: Path) -> None:
    package = tmp_path / "mafs_tools"
    package.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(60))
    (package / "long.py").write_text(f"def short():\n    pass\n\n\ndef long():\n{body}\n")
    assert long_functions(tmp_path, MAX_FUNCTION_LINES) == ["mafs_tools/long.py:5 long (61 lines)"]


def test_the_length_check_finds_a_long_class(tmp_path: Path) -> None:
    package = tmp_path / "annotations"
    package.mkdir()
    methods = "\n".join(f"    def m{i}(self):\n        pass\n" for i in range(90))
    (package / "big.py").write_text(f"class Small:\n    pass\n\n\nclass Big:\n{methods}")
    assert long_classes(tmp_path, MAX_CLASS_LINES) == ["annotations/big.py:5 Big (270 lines)"]
