"""Shape of the code base: no library function longer than MAX_FUNCTION_LINES."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mafs_tools", "training", "localization", "annotations")
MAX_FUNCTION_LINES = 80
"""Lines from ``def`` to the last statement, docstring included (click decorators not)."""


def long_functions(root: Path, limit: int) -> list[str]:
    """``path:line name (N lines)`` of every function or method over ``limit`` lines."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines = (node.end_lineno or node.lineno) - node.lineno + 1
                    if lines > limit:
                        where = path.relative_to(root).as_posix()
                        found.append(f"{where}:{node.lineno} {node.name} ({lines} lines)")
    return found


def test_no_library_function_is_over_80_lines() -> None:
    assert long_functions(ROOT, MAX_FUNCTION_LINES) == []


def test_the_length_check_finds_a_long_function(tmp_path: Path) -> None:
    package = tmp_path / "mafs_tools"
    package.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (package / "long.py").write_text(f"def short():\n    pass\n\n\ndef long():\n{body}\n")
    assert long_functions(tmp_path, MAX_FUNCTION_LINES) == ["mafs_tools/long.py:5 long (86 lines)"]
