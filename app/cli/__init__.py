"""The `stimnav` command line.

Each subcommand lives in its own module with `add_parser(subparsers)`; the module sets
`func` on its parser.  Errors in the user's input surface as one line on stderr and exit
code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from typing import Any, Sequence

from stimnav.robots.io.record import dumps

# Modules under app.cli that contribute subcommands, in the order `--help` lists them.
SUBCOMMAND_MODULES = [
    "subject",
    "register",
    "targets",
    "plan",
    "efield",
    "export",
    "importing",
    "robot",
    "teleop",
    "simulate",
    "serve",
]

EXIT_USAGE = 2


class CliError(Exception):
    """A problem with what the user asked for; printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    # Let values like "-0.5,1,2" follow an option (argparse would take them for an option
    # name): argparse's own hook for negative numbers, widened to comma lists, for every
    # subcommand (`--joints -10,20,...`, `--target -37,-21,58`).
    NUMBERS = re.compile(r"^-(\d|\.\d)[\d.eE+\-]*(,[^,]*)*$")

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self._negative_number_matcher = self.NUMBERS

    def error(self, message: str) -> None:  # one line, exit 2, like every other input error
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="stimnav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(f"stimnav.app.cli.{name}").add_parser(sub)
    return parser


def print_json(obj: Any) -> None:
    """One JSON object on stdout (numpy arrays and scalars become lists and numbers, NaN null:
    the session record's encoder, `robots.io.record.dumps`)."""
    sys.stdout.write(dumps(obj, separators=(", ", ": ")) + "\n")




def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except (CliError, ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as e:
        sys.stderr.write(f"stimnav {args.command}: error: {_one_line(e)}\n")
        return EXIT_USAGE
    except Exception as e:  # a bug in stimnav, not the user's input
        if os.environ.get("STIMNAV_DEBUG"):
            raise
        sys.stderr.write(
            f"stimnav {args.command}: internal error: {type(e).__name__}: {_one_line(e)} "
            "(set STIMNAV_DEBUG=1 for the traceback and report it)\n"
        )
        return 1


def _one_line(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    if isinstance(e, FileNotFoundError) and e.filename and str(e.filename) not in text:
        text = f"{text}: {e.filename}"
    return " ".join(text.split())
