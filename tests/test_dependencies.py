"""The declared dependencies are what the packages import, and nothing more."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mafs_tools", "training", "localization", "annotations")
IMPORT_NAMES = {
    "opencv-python-headless": "cv2",
    "scikit-learn": "sklearn",
    "pyyaml": "yaml",
    "pillow": "PIL",
    "pyserial": "serial",
}
"""Distribution name -> module name, where they differ."""
SHIPPED_WITH = {"mpl_toolkits": "matplotlib"}
"""Modules that come inside another declared distribution."""


def _declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    names = {
        re.split(r"[<>=!~\[; ]", spec, maxsplit=1)[0].lower() for spec in project["dependencies"]
    }
    return {IMPORT_NAMES.get(name, name) for name in names}


def _imported() -> set[str]:
    found: set[str] = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    found.update(alias.name.split(".")[0] for alias in node.names)
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    found.add(node.module.split(".")[0])
    return found


def test_every_declared_dependency_is_imported_by_the_packages() -> None:
    assert sorted(_declared() - _imported()) == []


def test_every_third_party_import_of_the_packages_is_declared() -> None:
    first_party = set(PACKAGES)
    optional = {"ray"}  # the [ray] extra, imported only by --ray
    third_party = {
        SHIPPED_WITH.get(name, name)
        for name in _imported() - first_party - optional
        if name not in sys.stdlib_module_names and name != "__future__"
    }
    assert sorted(third_party - _declared()) == []
