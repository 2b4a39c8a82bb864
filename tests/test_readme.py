"""Every command shown in the README exists as written (its --help works, every option the
README gives it exists), and the quick-start commands run as written on the bundled sample
route."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import click
import pytest

from mafs_tools.cli.main import cli, main

README = Path(__file__).resolve().parents[1] / "README.md"
SAMPLE = README.parent / "data" / "samples" / "helsinki-mini"


def _command_lines() -> list[str]:
    text = README.read_text(encoding="utf-8")
    lines = []
    for block in re.findall(r"```(?:bash|text)\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("mafs "):
                lines.append(line)
    return lines


LINES = _command_lines()


def _resolve(tokens: list[str]) -> tuple[list[str], click.Command]:
    path: list[str] = []
    command: click.Command = cli
    ctx = click.Context(cli)
    for token in tokens:
        if not isinstance(command, click.Group):
            break
        if token.isupper():  # a placeholder (SUITE): any of the group's commands
            token = command.list_commands(ctx)[0]
        sub = command.get_command(ctx, token)
        if sub is None:
            break
        path.append(token)
        command = sub
    return path, command


def test_the_readme_shows_every_subcommand() -> None:
    shown = {tuple(_resolve(line.split()[1:])[0]) for line in LINES}
    ctx = click.Context(cli)
    for name in cli.list_commands(ctx):
        command = cli.get_command(ctx, name)
        if isinstance(command, click.Group):
            for sub in command.commands:
                assert (name, sub) in shown, f"mafs {name} {sub} is not in the README"
        else:
            assert (name,) in shown, f"mafs {name} is not in the README"


@pytest.mark.parametrize("line", LINES)
def test_readme_command_exists_as_written(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    path, command = _resolve(line.split()[1:])
    assert main([*path, "--help"]) == 0, line
    capsys.readouterr()
    known = {opt for param in command.params for opt in param.opts}
    known |= {"--help", "-h"}
    for option in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", line):
        assert option in known, f"{line}: {option} is not an option of mafs {' '.join(path)}"


LOCALIZE = "mafs localize site/200m --masks --out site/swa"
CHECK = "mafs check PATH [--json]"


def test_readme_commands_run_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The README's ``mafs localize`` of a route with masks, word for word, on the bundled
    sample (7 frames of Helsinki at 200 m), then ``mafs check --json`` of that route."""
    assert LOCALIZE in LINES and CHECK in LINES  # the test follows the README
    shutil.copytree(SAMPLE, tmp_path / "site" / "200m")
    monkeypatch.chdir(tmp_path)
    assert main(LOCALIZE.split()[1:]) == 0
    capsys.readouterr()
    with (tmp_path / "site" / "swa" / "trajectory.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["frame"] for r in rows] == [f"{i:06d}.jpg" for i in range(7)]
    metrics = json.loads((tmp_path / "site" / "swa" / "metrics.json").read_text())
    assert metrics["method"] == "swa" and metrics["frames"] == 7
    assert metrics["recall_at_10"] > 0.5 and metrics["median_m"] < 10.0
    assert main(["check", "site/200m", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True and report["frames"] == 7 and report["errors"] == 0
