"""Many routes in one ``mafs localize`` call: a process pool equals serial, reruns skip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mafs_tools.cli.main import main

FAST = [
    "--masks",
    "--particles",
    "200",
    "--min-particles",
    "100",
    "--no-plots",
    "--quiet",
    "--json",
]


def test_many_routes_with_jobs_equal_serial_and_resume(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    routes = [str(make_route(f"r{i}", frames=6, seed=i)) for i in range(3)]
    assert main(["localize", *routes, "--out", str(tmp_path / "serial"), *FAST]) == 0
    serial_lines = capsys.readouterr().out.splitlines()
    assert [json.loads(line)["route"] for line in serial_lines] == routes
    assert main(["localize", *routes, "--out", str(tmp_path / "pool"), "--jobs", "2", *FAST]) == 0
    for name in ("r0", "r1", "r2"):
        serial = (tmp_path / "serial" / name / "trajectory.csv").read_bytes()
        assert serial.count(b"\n") == 7  # a header and six frames
        assert (tmp_path / "pool" / name / "trajectory.csv").read_bytes() == serial
    capsys.readouterr()
    done = tmp_path / "pool" / "r1" / "localize.yaml"
    stamp = done.stat().st_mtime_ns
    (tmp_path / "pool" / "r2" / "localize.yaml").unlink()  # as if killed before it finished
    assert main(["localize", *routes, "--out", str(tmp_path / "pool"), "--jobs", "2", *FAST]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("finished with the same settings; skipped") == 2
    assert [json.loads(line)["route"] for line in captured.out.splitlines()] == [routes[2]]
    assert done.stat().st_mtime_ns == stamp
    assert "filter.particles:" in done.read_text() and "# --particles" in done.read_text()


def test_two_routes_with_one_name_are_refused(
    make_route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first = make_route("a/route", frames=3)
    second = make_route("b/route", frames=3)
    args = ["localize", str(first), str(second), "--out", str(tmp_path / "o"), *FAST]
    assert main(args) == 2
    assert "two routes share a folder name" in capsys.readouterr().err
