from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mafs_tools.cli.main import SUBCOMMANDS, main


def test_help_lists_every_subcommand(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in SUBCOMMANDS:
        assert name in out


def test_help_does_not_import_heavy_libraries() -> None:
    code = (
        "import sys; from mafs_tools.cli.main import main; main(['--help']); "
        "heavy = [m for m in ('torch', 'cv2', 'osmium', 'rasterio', 'scipy') if m in sys.modules]; "
        "print('HEAVY', heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in out.stdout


def test_bad_usage_exits_2(tmp_path: Path, capsys) -> None:
    assert main(["check", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["no-such-command"]) == 2


def test_broken_metadata_is_reported_by_check(make_route, capsys) -> None:
    from mafs_tools.errors import DatasetError

    assert issubclass(DatasetError, ValueError)
    root = make_route()
    (root / "map" / "map.json").write_text("{not json")
    assert main(["check", str(root)]) == 1
    out = capsys.readouterr().out
    assert "map.json: not valid JSON" in out
