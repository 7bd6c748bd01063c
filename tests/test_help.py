"""Every ``lobench`` command's ``--help`` at 80 columns: it fits, and no sentence is broken mid-way."""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from service.cli import app

runner = CliRunner()


def command_paths(command, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = [path]
    if hasattr(command, "commands"):  # a group (typer's own click, not necessarily the installed one)
        for name, sub in sorted(command.commands.items()):
            out.extend(command_paths(sub, (*path, name)))
    return out


COMMANDS = command_paths(typer.main.get_command(app))


def test_the_walk_finds_the_commands():
    assert {("run",), ("odometry",), ("pipelines", "list"), ("datasets", "list"), ("token", "create")} <= set(COMMANDS)


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p) or "lobench")
def test_help_fits_80_columns_and_keeps_sentences_whole(path):
    result = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
    assert result.exit_code == 0 and "Usage" in result.output
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) <= 80
    prose = [line.strip() for line in lines
             if line.strip() and not re.match(r"\s*([╭│╰]|Usage:)", line)]
    for line, following in zip(prose, prose[1:]):
        # a short line continued by a lower-case word is a docstring's own line break, kept
        assert not (len(line) < 50 and following[0].islower()), (line, following)
