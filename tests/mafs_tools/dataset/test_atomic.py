"""The shared writers: strict JSON, fresh temporary files only, a full disk as one error."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mafs_tools.dataset import atomic
from mafs_tools.dataset.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text

NAN, INF = float("nan"), float("inf")


def _strict(text: str) -> object:
    """RFC 8259 JSON: NaN and Infinity are not numbers there."""

    def refuse(constant: str) -> None:
        raise ValueError(f"non-JSON constant {constant}")

    return json.loads(text, parse_constant=refuse)


NOT_JSON = {
    "NaN at the top": (NAN, "the value"),
    "NaN in a dict": ({"rmse_m": NAN}, "rmse_m"),
    "Infinity deep": ({"a": [1, {"b": [0.0, INF]}]}, "a.1.b.1"),
    "-Infinity in a tuple": ({"t": (1.0, -INF)}, "t.1"),
}


@pytest.mark.parametrize(("obj", "where"), NOT_JSON.values(), ids=NOT_JSON.keys())
def test_json_files_are_strict_and_a_nan_is_named_not_written(
    tmp_path: Path, obj: object, where: str
) -> None:
    target = tmp_path / "m.json"
    with pytest.raises(ValueError, match=rf"not JSON: {where} is not a finite number"):
        atomic_write_json(target, obj)
    assert list(tmp_path.iterdir()) == []
    atomic_write_json(target, atomic.json_safe(obj))  # null for what is undefined
    assert "NaN" not in target.read_text() and "Infinity" not in target.read_text()
    _strict(target.read_text())


def test_json_safe_keeps_finite_values() -> None:
    assert atomic.json_safe({"a": [1, 2.5, NAN], "b": (INF, "x"), "c": None}) == {
        "a": [1, 2.5, None],
        "b": [None, "x"],
        "c": None,
    }


def _plant(folder: Path, victim: Path, target: str) -> list[Path]:
    """Symlinks to ``victim`` at every name a careless writer might use for ``target``."""
    planted = [folder / target]
    for pid in range(os.getpid() - 20, os.getpid() + 20):
        planted += [folder / f".{target}.{pid}.partial", folder / f".{target}.part"]
        planted.append(folder / f".{target}.part.onnx")
    for link in planted:
        if not os.path.lexists(link):
            link.symlink_to(victim)
    return planted


WRITERS = {
    "bytes": lambda p: atomic_write_bytes(p, b"new"),
    "text": lambda p: atomic_write_text(p, "new"),
    "json": lambda p: atomic_write_json(p, {"new": 1}),
    "stream": lambda p: _stream(p),
    "by name": lambda p: _by_name(p),
    "npy": lambda p: _npy(p),
}


def _stream(path: Path) -> None:
    with atomic.atomic_open(path) as handle:
        handle.write(b"new")


def _by_name(path: Path) -> None:
    with atomic.atomic_path(path, suffix=".part.onnx") as tmp:
        tmp.write_bytes(b"new")


def _npy(path: Path) -> None:
    with atomic.atomic_npy(path, (2, 3)) as array:
        array[...] = 7


@pytest.mark.parametrize("write", WRITERS.values(), ids=WRITERS.keys())
def test_no_writer_follows_a_planted_symlink(tmp_path: Path, write: object) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"VICTIM")
    folder = tmp_path / "out"
    folder.mkdir()
    _plant(folder, victim, "result.bin")
    write(folder / "result.bin")  # type: ignore[operator]
    assert victim.read_bytes() == b"VICTIM"
    assert not (folder / "result.bin").is_symlink()  # replaced by rename, not written through
    leftovers = [p for p in folder.iterdir() if not p.is_symlink() and p.name != "result.bin"]
    assert leftovers == []


def test_an_error_in_the_block_leaves_nothing_and_passes_through(tmp_path: Path) -> None:
    target = tmp_path / "x.bin"
    # the block's own read names its file: it passes through unchanged
    with pytest.raises(FileNotFoundError), atomic.atomic_open(target) as handle:
        handle.write(b"half")
        (tmp_path / "missing").read_bytes()
    with pytest.raises(KeyError), atomic.atomic_path(target):
        raise KeyError("x")
    assert list(tmp_path.iterdir()) == []


FULL_DISK = {
    "bytes": "atomic_write_bytes(target, bytes(200_000))",
    "json": "atomic_write_json(target, {'x': 'y' * 200_000})",
    "npy": "exec('with atomic_npy(target, (400, 500)) as a:\\n    a[...] = 1')",
}


@pytest.mark.parametrize("write", FULL_DISK.values(), ids=FULL_DISK.keys())
def test_a_full_disk_is_one_output_error_and_no_file(tmp_path: Path, write: str) -> None:
    """RLIMIT_FSIZE stands for a full disk: the write fails (EFBIG like ENOSPC); the
    memory-mapped ``.npy`` has its blocks allocated first, so it fails the same way
    instead of dying of SIGBUS."""
    script = f"""
import resource, signal, sys
from pathlib import Path
from mafs_tools.dataset.atomic import *  # noqa: F403
from mafs_tools.errors import OutputError
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, 50_000))
target = Path({str(tmp_path / "out.bin")!r})
try:
    {write}
except OutputError as exc:
    print(exc)
    sys.exit(2)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert done.stdout.strip() == (
        f"{tmp_path / 'out.bin'}: cannot write: File too large; free some space or write elsewhere"
    )
    assert list(tmp_path.iterdir()) == []


def test_an_output_error_is_an_os_error_with_exit_code_2() -> None:
    from mafs_tools.errors import OutputError

    assert issubclass(OutputError, OSError) and OutputError.exit_code == 2


def test_npy_files_read_back_with_numpy(tmp_path: Path) -> None:
    with atomic.atomic_npy(tmp_path / "a.npy", (3, 4, 5)) as array:
        array[...] = np.arange(60, dtype=np.uint8).reshape(3, 4, 5)
    assert np.array_equal(np.load(tmp_path / "a.npy"), np.arange(60).reshape(3, 4, 5))
    assert [p.name for p in tmp_path.iterdir()] == ["a.npy"]
