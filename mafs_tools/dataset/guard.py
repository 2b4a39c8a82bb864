"""Guards every command runs before it touches anything: no output onto an input.

An output (a file or a directory a command writes or may delete) must not be one of the
command's inputs, must not contain one, and must not lie inside an input directory.
``--force`` removes only the files an earlier run listed in its manifest
(:func:`remove_previous_run`), never anything else. One writer per output directory at a
time (:func:`output_lock`); stale temp files of an interrupted run are removed on resume
(:func:`remove_stale_temp_files`), and so are the staging folders of a killed run
(:func:`make_staging_folder`, :func:`remove_abandoned_staging`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from mafs_tools.errors import InputError


def _resolved(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.abspath(Path(path).expanduser())).resolve()


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output_apart(
    output: str | os.PathLike[str],
    inputs: Iterable[str | os.PathLike[str] | None],
    option: str = "--out",
) -> None:
    """Refuse (:class:`InputError`, exit 2) when ``output`` is, contains or lies inside
    one of ``inputs`` (``None`` entries are skipped). Symbolic and hard links count."""
    out = _resolved(output)
    for item in inputs:
        if item is None:
            continue
        source = _resolved(item)
        if source == out or _same_file(source, out):
            raise InputError(
                f"{option} {output}: is the input {item}; a command never writes onto its "
                "input: choose another output"
            )
        if out in source.parents:
            raise InputError(
                f"{option} {output}: contains the input {item}, which the command could "
                "overwrite or delete: choose an output outside it"
            )
        if source in out.parents:
            raise InputError(
                f"{option} {output}: lies inside the input {item}: choose an output outside it"
            )


def check_not_inputs(
    outputs: Iterable[str | os.PathLike[str]],
    inputs: Iterable[str | os.PathLike[str]],
    option: str = "--out",
) -> None:
    """Refuse (:class:`InputError`, exit 2) when one of the files ``outputs`` is one of the
    files ``inputs`` (the same resolved path, or a link to the same file): a command never
    writes onto a file it reads. Set-based, for thousands of files (a route's masks)."""
    sources: dict[object, str | os.PathLike[str]] = {}
    for path in inputs:
        sources[_resolved(path)] = path
        identity = _identity(path)
        if identity is not None:
            sources[identity] = path
    for output in outputs:
        source = sources.get(_resolved(output), sources.get(_identity(output) or ()))
        if source is not None:
            raise InputError(
                f"{option} {output}: is the input {source}, which the command reads; a "
                "command never writes onto its input: choose another output"
            )


def _identity(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(device, inode) of an existing file (hard links share it), else None."""
    try:
        info = os.stat(path)
    except OSError:
        return None
    return (info.st_dev, info.st_ino)


def refuse_existing(outputs: Iterable[str | os.PathLike[str]], force: bool) -> None:
    """Without ``force``, refuse (:class:`InputError`, exit 2) when any of the files a
    command is about to write already exists: nothing is replaced without ``--force``.
    The message names the first few and how many there are."""
    if force:
        return
    present = [Path(p) for p in outputs if os.path.lexists(p)]
    if present:
        shown = ", ".join(str(p) for p in present[:3])
        more = f" and {len(present) - 3} more" if len(present) > 3 else ""
        verb = "exists" if len(present) == 1 else "exist"
        raise InputError(f"{shown}{more}: {verb} already; pass --force to replace")


def check_distinct_outputs(
    pairs: Iterable[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
) -> None:
    """Refuse (:class:`InputError`, exit 2) when two inputs would be written to one output
    (``(input, output)`` pairs; e.g. ``a.jpg`` and ``a.png`` both giving ``a.png``), naming
    both: the second would silently replace the first."""
    seen: dict[Path, Path] = {}
    for source, output in pairs:
        key = _resolved(output)
        if key in seen and _resolved(seen[key]) != _resolved(source):
            raise InputError(
                f"{seen[key]} and {source}: both would be written to {output} (same file "
                "stem); rename or move one of them"
            )
        seen.setdefault(key, Path(source))


def remove_previous_run(
    root: str | os.PathLike[str], manifest: str = "manifest.json", scratch: tuple[str, ...] = ()
) -> int:
    """``--force``: delete the files the earlier run listed in ``root/manifest``, the
    manifest itself, stale ``*.part`` temp files, the command's own ``scratch`` folders
    (top-level names, e.g. ``route.partial``) and the folders that become empty; returns
    how many files went.

    Refuses when ``root`` holds a file the manifest does not list (it is not ours to
    delete) or has no manifest at all but is not empty.
    """
    from mafs_tools.dataset.manifest import read_manifest

    root = Path(root)
    if not root.exists():
        return 0
    if not root.is_dir():
        raise InputError(f"{root}: is not a directory; --force only replaces a directory")
    present = {p.relative_to(root).as_posix() for p in root.rglob("*") if not p.is_dir()}

    def owned(name: str) -> bool:
        return name.split("/")[0] in scratch or Path(name).name.endswith(".part")

    if not present:
        return 0
    listed_path = root / manifest
    if not listed_path.is_file() and not all(owned(name) for name in present):
        raise InputError(
            f"{root}: no {manifest} of an earlier run lists its files, so --force deletes "
            "nothing there: choose another output or empty it yourself"
        )
    listed = (
        {entry.path for entry in read_manifest(listed_path)} if listed_path.is_file() else set()
    )
    foreign = sorted(name for name in present - listed - {manifest} if not owned(name))
    if foreign:
        shown = ", ".join(foreign[:3]) + (
            f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        )
        raise InputError(
            f"{root}: holds files no earlier run wrote ({shown}); --force deletes only "
            "what its manifest lists: choose another output or move them away"
        )
    removed = 0
    for name in sorted(present):
        path = root / name
        if name in listed or name == manifest or owned(name):
            path.unlink(missing_ok=True)
            removed += 1
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), reverse=True):
        if not any(folder.iterdir()):
            folder.rmdir()
    return removed


def remove_stale_temp_files(root: str | os.PathLike[str]) -> list[Path]:
    """Delete the ``*.part`` files an interrupted atomic write left under ``root``; call it
    only while holding :func:`output_lock` on ``root``. Returns what was removed."""
    removed = []
    for path in sorted(Path(root).rglob("*.part")):
        if path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


STAGING_MARK = ".partial-"
"""Staging folders are ``.<output name>.partial-<8 random characters>`` beside the output."""


def make_staging_folder(output: str | os.PathLike[str]) -> Path:
    """A new private (0700) staging folder beside ``output`` (resolved, so the final
    renames stay on one file system), for files that move into ``output`` at the end."""
    import tempfile

    resolved = _resolved(output)
    resolved.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{resolved.name}{STAGING_MARK}"
    return Path(tempfile.mkdtemp(prefix=prefix, dir=resolved.parent))


def remove_abandoned_staging(output: str | os.PathLike[str], names: Iterable[str]) -> list[Path]:
    """Delete the staging folders of ``output`` that a killed run left (see
    :func:`make_staging_folder`); call it only while holding :func:`output_lock` on
    ``output``, so no live run owns one. A folder holding anything but the command's own
    ``names`` and ``*.part`` temp entries is left alone. Returns what was removed."""
    import re
    import shutil

    resolved = _resolved(output)
    pattern = re.compile(re.escape(f".{resolved.name}{STAGING_MARK}") + r"[a-z0-9_]{8}")
    own = set(names)
    removed: list[Path] = []
    if not resolved.parent.is_dir():
        return removed
    for folder in sorted(resolved.parent.iterdir()):
        if not (pattern.fullmatch(folder.name) and folder.is_dir() and not folder.is_symlink()):
            continue
        tops = {p.relative_to(folder).parts[0] for p in folder.rglob("*")}
        if all(name in own or name.endswith(".part") for name in tops):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _lock_path(directory: Path) -> Path:
    resolved = _resolved(directory)
    return resolved.parent / f".{resolved.name or 'root'}.mafs-lock"


@contextmanager
def output_lock(directory: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold an exclusive lock on the output ``directory`` for the ``with`` block.

    The lock is ``flock`` on ``.<name>.mafs-lock`` beside the directory (so the directory's
    own listing is untouched) and holds the writer's PID; a second writer gets an
    :class:`InputError` naming that PID. The kernel drops the lock when the process dies.
    """
    import fcntl

    path = _lock_path(Path(directory))
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise InputError(
                f"{directory}: another mafs process (PID {holder}) is writing there; wait for "
                "it to finish or choose another output"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # not a lock file its previous holder removed meanwhile
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        yield path
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)
