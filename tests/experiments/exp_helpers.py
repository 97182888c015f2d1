"""Helpers shared by the experiment tests."""

from __future__ import annotations

from experiments.cli import main

TINY = [
    "--scenario",
    "merge",
    "--agents",
    "2",
    "3",
    "--trials",
    "2",
    "--episode-s",
    "130",
    "--controller",
    "rule",
    "--no-progress",
]


def run_cli(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse / parser.exit
        return int(exc.code or 0)
