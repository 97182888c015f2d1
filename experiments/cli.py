"""The ``layered-atm`` command line: one subcommand per job.

Each subcommand lives in the module that owns the job and registers itself with an
``add_parser(subparsers)`` function. Whatever goes wrong with the user's input ends in
one line on stderr that names the input, never a traceback:

* bad arguments and bad input files (:class:`~layered_atm.validation.ConfigError`), an
  output location that cannot be written, a file that cannot be read: exit code 2;
* Ctrl-C: exit code 130, "interrupted; rerun the same command to resume" (every job
  writes its results atomically and resumes where it stopped; ``train`` resumes with
  ``--resume``);
* warnings (e.g. a network whose entry corridors coincide) are printed as
  ``layered-atm CMD: warning: ...`` lines and the job goes on.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence
from importlib import import_module
from pathlib import Path
from typing import Any

from layered_atm.validation import ConfigError

# subcommand -> module providing add_parser(subparsers); handlers are set as `func`
SUBCOMMANDS = {
    "simulate": "experiments.simulate",
    "train": "controllers.train_cli",
    "eval": "experiments.evaluate",
    "report": "experiments.report",
    "plot": "experiments.plots",
    "reproduce": "experiments.reproduce",
    "capacity": "experiments.capacity",
}
# what each subcommand's --out names: a folder it creates, or a prefix of files it writes
OUT_KIND = {
    "train": "dir",
    "eval": "dir",
    "plot": "dir",
    "reproduce": "dir",
    "report": "prefix",
    "capacity": "dir",
}
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
# how to go on after Ctrl-C (default: the same command resumes)
RESUME_HINT = {
    "train": "rerun it with --resume to continue from the last checkpoint",
    "simulate": "rerun the same command",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="layered-atm",
        description="Decentralized air-traffic management of AAM corridor networks.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS.values():
        import_module(module).add_parser(sub)
    return parser


def check_output_location(path: str | Path, kind: str, flag: str = "--out") -> None:
    """Refuse (ConfigError) an output that cannot be written, before any work starts:
    a folder (``kind="dir"``) that is an existing file or lies under one, or whose
    nearest existing parent is not writable; for a file prefix, the same of its folder."""
    p = Path(path)
    folder = p if kind == "dir" else (p.parent if str(p.parent) else Path("."))
    if kind == "prefix" and p.is_dir():
        raise ConfigError(f"{flag} {str(p)!r} is a folder; give a file prefix (e.g. runs/report)")
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        what = (
            "is an existing file"
            if existing == folder
            else f"lies under the file {str(existing)!r}"
        )
        raise ConfigError(f"{flag} {str(p)!r} {what}; give a folder")
    if existing.exists() and not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {str(p)!r}: no permission to write in {str(existing)!r}")


def _os_error_message(exc: OSError) -> str:
    name = exc.filename if exc.filename is not None else ""
    reason = exc.strerror or exc.__class__.__name__
    return f"{reason}: {str(name)!r}" if name else reason


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"layered-atm {args.command}"

    def show_warning(
        message: Any,
        category: Any,
        filename: Any,
        lineno: Any,  # noqa: ANN401
        file: Any = None,
        line: Any = None,
    ) -> None:  # noqa: ANN401
        print(f"{prog}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show_warning
    try:
        kind = OUT_KIND.get(args.command)
        if kind and getattr(args, "out", None):
            check_output_location(args.out, kind)
        return int(args.func(args) or 0)
    except ConfigError as exc:
        parser.exit(EXIT_USAGE, f"{prog}: error: {exc}\n")
    except FileNotFoundError as exc:
        parser.exit(EXIT_USAGE, f"{prog}: error: no such file: {str(exc.filename)!r}\n")
    except OSError as exc:
        parser.exit(EXIT_USAGE, f"{prog}: error: {_os_error_message(exc)}\n")
    except KeyboardInterrupt:
        hint = RESUME_HINT.get(args.command, "rerun the same command to resume")
        parser.exit(EXIT_INTERRUPTED, f"{prog}: interrupted; {hint}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
