"""``manifest.json``: sha256 and size of every file of a route directory, written last."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from mafs_tools.dataset.atomic import atomic_write_json
from mafs_tools.dataset.jsonfile import json_fields, read_json_object

MANIFEST_NAME = "manifest.json"


@dataclass(frozen=True)
class ManifestEntry:
    path: str
    sha256: str
    size: int


def sha256_of(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, streamed."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(root: str | os.PathLike[str]) -> Path:
    """Hash every file under ``root`` (except the manifest) into ``root/manifest.json``."""
    root = Path(root)
    files = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if rel == MANIFEST_NAME or path.name.endswith(".part"):
            continue
        files[rel] = {"sha256": sha256_of(path), "size": path.stat().st_size}
    return atomic_write_json(root / MANIFEST_NAME, {"version": 1, "files": files})


def update_manifest(root: str | os.PathLike[str], written: list[Path]) -> Path | None:
    """Re-hash the ``written`` files under ``root`` into its ``manifest.json`` (entries
    updated or added, one of a file no longer there dropped, every other entry kept as it
    was), so a command that replaces files
    of a finished route (``mafs segment --force``) leaves it consistent with its manifest.
    Returns the manifest's path, or None when ``root`` has none (an unfinished route)."""
    root = Path(root)
    path = root / MANIFEST_NAME
    if not path.is_file():
        return None
    obj = read_json_object(path, MANIFEST_NAME)
    with json_fields(path):
        files = dict(obj["files"])
    base = Path(os.path.abspath(root))
    for item in written:
        rel = Path(os.path.abspath(item)).relative_to(base).as_posix()
        if not Path(item).is_file():
            files.pop(rel, None)
            continue
        files[rel] = {"sha256": sha256_of(item), "size": Path(item).stat().st_size}
    return atomic_write_json(path, {**obj, "files": dict(sorted(files.items()))})


def read_manifest(path: str | os.PathLike[str]) -> list[ManifestEntry]:
    """Parse ``manifest.json`` into entries."""
    obj = read_json_object(path, MANIFEST_NAME)
    with json_fields(path):
        return [
            ManifestEntry(str(name), str(entry["sha256"]), int(entry["size"]))
            for name, entry in obj["files"].items()
        ]
