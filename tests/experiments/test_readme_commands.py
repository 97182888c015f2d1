"""The README's command-line examples use flags the CLI has (parsed, not run)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from experiments.cli import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"


def _commands() -> list[str]:
    """Every ``layered-atm ...`` line of the README's bash blocks, without its comment
    and with ``[optional]`` parts left out."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.splitlines():
            line = line.split("   #")[0].split("  # ")[0].strip()
            if line.startswith("layered-atm "):
                out.append(re.sub(r"\s*\[[^\]]*\]", "", line))
    return out


COMMANDS = _commands()


def test_the_readme_has_command_line_examples():
    assert len(COMMANDS) >= 10


@pytest.mark.parametrize("line", COMMANDS)
def test_a_readme_command_parses(line):
    argv = shlex.split(line)[1:]
    build_parser().parse_args(argv)  # SystemExit (exit 2) on an unknown flag or choice
