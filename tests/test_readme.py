"""Every command shown in the README runs as written: its --help works and every option
the README gives it exists."""

from __future__ import annotations

import re
from pathlib import Path

import click
import pytest

from mafs_tools.cli.main import cli, main

README = Path(__file__).resolve().parents[1] / "README.md"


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
def test_readme_command_runs_as_written(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    path, command = _resolve(line.split()[1:])
    assert main([*path, "--help"]) == 0, line
    capsys.readouterr()
    known = {opt for param in command.params for opt in param.opts}
    known |= {"--help", "-h"}
    for option in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", line):
        assert option in known, f"{line}: {option} is not an option of mafs {' '.join(path)}"
