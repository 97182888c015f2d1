"""The ``layered-atm`` command line: one subcommand per job.

Each subcommand lives in the module that owns the job and registers itself with an
``add_parser(subparsers)`` function; bad arguments exit with code 2 and a message
that names the flag.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib import import_module

from layered_atm.validation import ConfigError

# subcommand -> module providing add_parser(subparsers); handlers are set as `func`
SUBCOMMANDS = {
    "simulate": "experiments.simulate",
    "train": "controllers.train_cli",
    "eval": "experiments.evaluate",
    "report": "experiments.report",
    "plot": "experiments.plots",
    "reproduce": "experiments.reproduce",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="layered-atm",
        description="Decentralized air-traffic management of AAM corridor networks.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for _name, module in SUBCOMMANDS.items():
        try:
            mod = import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        mod.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        parser.exit(2, f"layered-atm {args.command}: error: {exc}\n")
    except FileNotFoundError as exc:
        parser.exit(2, f"layered-atm {args.command}: error: {exc}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
