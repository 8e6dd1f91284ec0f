"""The `avgs` command: one entry point, a subcommand per module in `hil.commands`.

Each module in `hil/commands/` defines `register(subparsers)`, which adds its
parser and sets `func` to a handler `(args) -> int`. `COMMANDS` names them
with their one-line help: only the module of the command being run is
imported (the others stand in the listing of `avgs --help` by their help
line), so that a command starts without importing what the others need
(SciPy, Matplotlib, SQLite, the simulator). A bad input ends the
command with one line on stderr, `avgs CMD: error: ...` naming the input, and
exit status 2: an argument argparse refuses, an error of the project's
families, a file that cannot be read or written. Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import logging
import os
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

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


@dataclass(frozen=True, slots=True)
class Command:
    """One subcommand: the module that registers it and its line in `avgs --help`."""

    module: str
    help: str


#: Every subcommand, by name (a test checks each module registers its command with this help).
COMMANDS: dict[str, Command] = {
    "bench": Command("hil.commands.bench", "run the benchmarks (medians over repeats)"),
    "calibrate": Command("hil.commands.calibrate",
                         "calibrate the lab rating's constants for a scenario (as the paper did)"),
    "campaign": Command("hil.commands.campaign", "Monte Carlo campaign of SIL landings (paired modes, resumable)"),
    "drivers": Command("hil.commands.drivers", "list the installed camera drivers and their options; check one"),
    "fsw": Command("hil.commands.fsw", "run the flight software (AVGS loop at 1 Hz)"),
    "fuzz": Command("hil.commands.fuzz", "send hostile traffic at the links and report what it changed"),
    "keygen": Command("hil.commands.keygen", "make a MAVLink 2 signing key file (mode 0600)"),
    "plots": Command("hil.commands.plots", "draw the pictures of a run directory"),
    "replay": Command("hil.commands.replay", "fly a recorded landing again on its recorded scans and compare"),
    "report": Command("hil.commands.report", "write the HTML report and figures of a campaign directory"),
    "score": Command("hil.commands.score", "score an image as one scan (figures of merit and the chosen subframe)"),
    "sil": Command("hil.commands.sil", "fly one software-in-the-loop landing (the main job)"),
    "sim": Command("hil.commands.sim", "run the simulator (vehicle, camera and ground stand-in)"),
    "terrain": Command("hil.commands.terrain", "build a surface, its shading and hazard map, and pictures of them"),
}


def command_of(argv: Sequence[str]) -> str | None:
    """The command `argv` names, as argparse reads it: its first word that is no option (None: none).

    `avgs`'s own options take no value, so the first such word is the command
    (a name that is none is argparse's to refuse).
    """
    after_dashes = False
    for word in argv:
        if after_dashes or word == "-" or not word.startswith("-"):
            return word
        after_dashes = word == "--"
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The `avgs` parser with `command` registered by its module (importing it) and the others listed only.

    `command=None` lists them all (what `avgs --help` shows); a name that is
    no command does too (argparse then refuses it).
    """
    parser = OneLineParser(
        prog="avgs",
        description="Adaptive Video Guidance System: flight software, simulator and harness.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, cmd in sorted(COMMANDS.items()):
        if name == command:
            importlib.import_module(cmd.module).register(sub)
        else:
            sub.add_parser(name, help=cmd.help, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(command_of(words))
    args = parser.parse_args(words)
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


def entry() -> NoReturn:
    """The `avgs` program (console script and `python -m hil`): `main`, then a quick exit.

    Once the command has returned, the exit handlers run (`atexit`, which also runs
    `weakref.finalize` cleanups) and the standard streams and logging are flushed; then the
    process ends without Python's module teardown, which costs a tenth to a quarter of a second
    once numpy, OpenCV and Matplotlib are loaded and does nothing a finished command needs.
    If a thread that Python would wait for is still running, the exit is the normal one.
    """
    code = main()
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(code)
    atexit._run_exitfuncs()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a reader that went away, or a stream closed by the command
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()
