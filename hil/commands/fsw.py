"""`avgs fsw`: run the flight software against a vehicle link and a camera driver.

Every argument is checked before the camera or the link is opened: the link
URL, the camera spec (driver installed, options valid), the configuration,
the signing key, the events file. One line per decision, mode change,
fallback or refusal goes to stderr as the landing goes (`-q`: none; `-v`:
the full log instead).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from hil.errors import UsageError
from hil.keys import add_signing_arguments, signing_keys

#: The executive's events shown on stderr by default (the per-cycle scan requests are not).
SHOWN_EVENTS = frozenset({"decision", "state", "fallback", "site_refused", "slope_refused", "scan_rejected", "link",
                          "overrun"})
EXECUTIVE_LOGGER = "avgs_fsw.executive"


def register(sub: Any) -> None:
    p = sub.add_parser("fsw", help="run the flight software (AVGS loop at 1 Hz)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="vehicle link: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, serial:DEV:BAUD")
    p.add_argument("--camera", required=True, metavar="DRIVER[:options]",
                   help="camera driver and options, e.g. zenoh:endpoint=tcp/127.0.0.1:7447 (see avgs drivers)")
    p.add_argument("--config", type=Path, default=None, help="TOML file with [guidance], [executive], [link]")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one configuration value (repeatable)")
    p.add_argument("--events", type=Path, default=None, help="append events (JSON lines) to this file")
    add_signing_arguments(p, gcs=False)
    p.add_argument("--max-wall-s", type=float, default=None, help="stop after this much wall time")
    p.add_argument("--checkpoint", type=Path, default=None, metavar="FILE",
                   help="save the guidance state here every cycle and resume from it at start if it is recent "
                        "(a restart mid-descent picks up where it was; docs/reliability.md)")
    p.add_argument("--vehicle-timeout-s", type=float, default=None, metavar="S",
                   help="exit with status 4 after this long without the vehicle (default: wait; a SIL run "
                        "should not hang, a hardware bench may want to wait)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no line per decision on stderr (warnings and errors still)")
    p.add_argument("--serve", action="store_true",
                   help="fly one landing per request read from stdin (JSON lines), answering on stdout, "
                        "keeping the process and its camera between landings (docs/campaigns.md)")
    p.set_defaults(func=run)


class _EventLines(logging.Filter):
    """Keeps the executive's warnings and its events worth a line (decisions, mode changes, refusals)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.WARNING:
            return True
        args = record.args
        kind = args[0] if isinstance(args, tuple) and args else None
        return record.msg == "%s: %s" and kind in SHOWN_EVENTS


def show_decisions(verbose: int, quiet: bool) -> None:
    """Send a line per decision (and mode change, fallback, refusal) of the executive to stderr."""
    if quiet or verbose > 0:  # -v: the root logger shows everything already
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("avgs fsw: %(message)s"))
    handler.addFilter(_EventLines())
    logger = logging.getLogger(EXECUTIVE_LOGGER)
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    logger.propagate = False


def _check_arguments(args: argparse.Namespace) -> None:
    from avgs_fsw.camera.registry import check_spec
    from avgs_fsw.errors import AvgsError
    from avgs_fsw.link.mavlink import parse_link_url

    try:
        parse_link_url(args.mavlink)
    except AvgsError as exc:
        raise UsageError(f"--mavlink {args.mavlink!r}: {exc}") from None
    try:
        check_spec(args.camera)
    except AvgsError as exc:
        raise UsageError(f"--camera {args.camera!r}: {exc}") from None
    if args.max_wall_s is not None and not args.max_wall_s > 0:
        raise UsageError(f"--max-wall-s {args.max_wall_s:g}: must be positive")
    if args.vehicle_timeout_s is not None and not 0 < args.vehicle_timeout_s <= 1e6:
        raise UsageError(f"--vehicle-timeout-s {args.vehicle_timeout_s:g}: must be within 0..1e6 s (and above 0)")
    if args.checkpoint is not None and args.checkpoint.is_dir():
        raise UsageError(f"--checkpoint {args.checkpoint}: is a directory")
    events: Path | None = args.events
    if events is not None:
        if events.is_dir():
            raise UsageError(f"--events {events}: is a directory")
        try:
            events.parent.mkdir(parents=True, exist_ok=True)
            with open(events, "a", encoding="utf-8"):
                pass
        except OSError as exc:
            raise UsageError(f"--events {events}: cannot append to it: {exc.strerror or exc}") from None


def run(args: argparse.Namespace) -> int:
    from avgs_fsw.app import load_config, run_fsw

    _check_arguments(args)  # the link URL and the camera spec before the camera is waited for
    key, _ = signing_keys(args)
    overrides = list(args.overrides)
    if args.vehicle_timeout_s is not None:
        overrides.append(f"executive.vehicle_timeout_s={args.vehicle_timeout_s}")
    config = load_config(args.config, overrides)
    show_decisions(getattr(args, "verbose", 0), args.quiet)
    if args.serve:
        from avgs_fsw.app import serve_fsw
        from avgs_fsw.params import to_mapping

        return serve_fsw(args.mavlink, args.camera, to_mapping(config), signing_key=key)
    return run_fsw(args.mavlink, args.camera, config, args.events, key, args.max_wall_s,
                   checkpoint=args.checkpoint)
