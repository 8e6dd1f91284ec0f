"""The `avgs` command: one entry point, a subcommand per module in `hil.commands`.

Each module in `hil/commands/` defines `register(subparsers)`, which adds its
parser and sets `func` to a handler `(args) -> int`. A bad input ends the
command with one line on stderr, `avgs CMD: error: ...` naming the input, and
exit status 2: an argument argparse refuses, an error of the project's
families, a file that cannot be read or written. Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

import hil.commands
from avgs_fsw.errors import AvgsError

log = logging.getLogger(__name__)

USAGE_EXIT = 2


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose refusals are one line (the usage is left to --help)."""

    def error(self, message: str) -> NoReturn:
        self.exit(USAGE_EXIT, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(text: str) -> str:
    """`text` with its lines joined, so that an error is one line whatever it quotes."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="avgs",
        description="Adaptive Video Guidance System: flight software, simulator and harness.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(hil.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"hil.commands.{mod.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except AvgsError as exc:
        print(f"avgs {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return USAGE_EXIT
    except KeyboardInterrupt:
        print(f"avgs {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`avgs ... | head`): not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:  # a file or device of the user's that cannot be used
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"avgs {args.command}: error: {where}{one_line(exc.strerror or str(exc))}", file=sys.stderr)
        return USAGE_EXIT


if __name__ == "__main__":
    sys.exit(main())
