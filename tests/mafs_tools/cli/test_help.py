"""The CLI explains itself: every command shows an example, every option says what it does."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import click
import pytest

from mafs_tools.cli.main import SUBCOMMANDS, cli, main
from mafs_tools.cli.options import resolve_device
from mafs_tools.cli.settings import SettingOption


def _commands() -> Iterator[tuple[str, click.Command]]:
    ctx = click.Context(cli)
    yield "mafs", cli
    for name in SUBCOMMANDS:
        command = cli.get_command(ctx, name)
        assert command is not None, name
        yield f"mafs {name}", command
        if isinstance(command, click.Group):
            sub_ctx = click.Context(command)
            for sub_name in command.list_commands(sub_ctx):
                sub = command.get_command(sub_ctx, sub_name)
                assert sub is not None, sub_name
                yield f"mafs {name} {sub_name}", sub


COMMANDS = dict(_commands())


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_an_example_and_every_option_a_help(name: str) -> None:
    command = COMMANDS[name]
    assert command.help and "Example:" in command.help, f"{name}: no example in --help"
    example = command.help.split("Example:", 1)[1]
    assert name.split()[-1] in example, f"{name}: the example does not use the command"
    for param in command.params:
        if isinstance(param, click.Option) and param.name != "help":
            assert param.help, f"{name} {param.opts[0]}: no help text"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_runs(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*name.split()[1:], "--help"]) == 0
    assert "Example:" in capsys.readouterr().out


def test_device_means_the_same_everywhere() -> None:
    import torch

    for name, command in COMMANDS.items():
        for param in command.params:
            if isinstance(param, SettingOption) and param.name == "device":
                assert param.default is None and param.dataclass_default() == "auto", name
            elif param.name == "device":
                assert param.default == "auto", name
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == "cpu"
    with pytest.raises(click.BadParameter):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(click.BadParameter, match="CUDA is not available"):
            resolve_device("cuda")


def test_commands_that_print_results_take_json() -> None:
    printing = ("osm", "simulate", "extract", "check", "localize", "train", "export", "report")
    for name in printing:
        options = {o for p in COMMANDS[f"mafs {name}"].params for o in p.opts}
        assert "--json" in options, name
    for name in ("annotations convert", "annotations from-route"):
        assert "--json" in {o for p in COMMANDS[f"mafs {name}"].params for o in p.opts}


def test_verbose_and_quiet_set_the_logging_level(tmp_path, capsys) -> None:
    missing = str(tmp_path / "nothing.html")
    for flags, level in (
        ([], logging.WARNING),
        (["-v"], logging.INFO),
        (["--quiet"], logging.ERROR),
    ):
        main(["report", str(tmp_path), "--out", missing, *flags])
        assert logging.getLogger("localization").level == level
    capsys.readouterr()
