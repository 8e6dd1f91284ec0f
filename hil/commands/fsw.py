"""`avgs fsw`: run the flight software against a vehicle link and a camera driver."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from avgs_fsw.app import load_config, run_fsw
from hil.keys import add_signing_arguments, signing_keys


def register(sub: Any) -> None:
    p = sub.add_parser("fsw", help="run the flight software (AVGS loop at 1 Hz)", description=__doc__)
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
    p.add_argument("--serve", action="store_true",
                   help="fly one landing per request read from stdin (JSON lines), answering on stdout, "
                        "keeping the process and its camera between landings (docs/campaigns.md)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    key, _ = signing_keys(args)
    config = load_config(args.config, args.overrides)
    if args.serve:
        from avgs_fsw.app import serve_fsw
        from avgs_fsw.params import to_mapping

        return serve_fsw(args.mavlink, args.camera, to_mapping(config), signing_key=key)
    return run_fsw(args.mavlink, args.camera, config, args.events, key, args.max_wall_s)
