"""The README's "Using it" commands parse as written with the command's own parser."""

import re
import shlex
from pathlib import Path

import pytest

from gpc.app.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"


def using_it_commands() -> list[str]:
    text = README.read_text()
    section = text.split("## Using it", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    commands = []
    for line in block.splitlines():
        line = line.split("  #", 1)[0].strip()
        for part in line.split("&&"):
            part = part.strip()
            if part.startswith("gpc "):
                commands.append(part)
    return commands


def test_the_section_has_commands():
    assert len(using_it_commands()) >= 5


@pytest.mark.parametrize("command", using_it_commands())
def test_a_readme_command_parses(command):
    argv = shlex.split(command)[1:]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse's way of refusing
        pytest.fail(f"`{command}` does not parse (exit {exc.code})")
    assert args.command == argv[0]
