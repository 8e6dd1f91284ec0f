"""`avgs fuzz`: hostile traffic against the two wires, and what it changed.

`avgs fuzz landing` flies a lockstep landing while the simulator's vehicle
port and ground-station link get random and framed MAVLink datagrams and a
rogue camera sits on the Zenoh mesh, beside the same landing undisturbed.
`avgs fuzz link` sends many datagrams straight at both link endpoints
(the flight software's and the vehicle's decoders) and counts what each
refused. Both print JSON; docs/security.md has the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.errors import UsageError
from hil.keys import add_signing_arguments


def register(sub: Any) -> None:
    p = sub.add_parser("fuzz", help="send hostile traffic at the links and report what it changed",
                       description=__doc__)
    which = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    land = which.add_parser("landing", help="a lockstep landing under hostile traffic, against the same landing "
                                            "undisturbed")
    land.add_argument("--scenario", default="paper-digital", metavar="NAME|FILE")
    land.add_argument("--seed", type=int, default=0, help="run seed of the landing (default 0)")
    land.add_argument("--mode", default="guided")
    land.add_argument("--fuzz-seed", type=int, default=0, help="seed of the hostile traffic (default 0)")
    land.add_argument("--framed", type=int, default=10_000, help="framed MAVLink packets per endpoint")
    land.add_argument("--random-bytes", type=int, default=100_000, help="random bytes per endpoint")
    land.add_argument("--rate", type=float, default=5000.0, help="datagrams per second per endpoint")
    land.add_argument("--rogue-queries", type=int, default=20, help="scan queries the rogue camera sends")
    land.add_argument("--no-reference", action="store_true", help="do not fly the undisturbed landing")
    land.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                      help="override a scenario value (repeatable)")
    land.add_argument("--out", type=Path, default=Path("runs/fuzz"), help="where both run directories go")
    add_signing_arguments(land, gcs=False)
    link = which.add_parser("link", help="datagrams straight at both link endpoints, no landing")
    link.add_argument("--datagrams", type=int, default=1_000_000, help="datagrams per endpoint (default 10^6)")
    link.add_argument("--framed-fraction", type=float, default=0.5, help="share of framed MAVLink packets")
    link.add_argument("--fuzz-seed", type=int, default=0)
    link.add_argument("--signed", action="store_true", help="both endpoints keyed (a random key)")
    p.set_defaults(func=run)


def _check_landing(args: argparse.Namespace) -> None:
    """The landing's seed, mode, scenario, key and directory, before anything is created or flown."""
    from hil.commands.checks import output_dir
    from hil.keys import signing_keys
    from hil.sil import MODES
    from sim_bridge.scenario import ScenarioError, load_scenario

    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be non-negative")
    if args.mode not in MODES:
        raise UsageError(f"--mode {args.mode!r}: unknown (known: {', '.join(MODES)})")
    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    signing_keys(args)
    output_dir("--out", args.out)


def run(args: argparse.Namespace) -> int:
    if args.target == "landing":
        from hil.fuzz import FuzzPlan, fuzz_landing

        for name in ("framed", "random_bytes", "rogue_queries"):
            if getattr(args, name) < 0:
                raise UsageError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be non-negative")
        if args.rate <= 0:
            raise UsageError(f"--rate {args.rate}: must be positive")
        _check_landing(args)
        plan = FuzzPlan(framed=args.framed, random_bytes=args.random_bytes, rate_per_s=args.rate,
                        rogue_queries=args.rogue_queries, seed=args.fuzz_seed)
        result = fuzz_landing(args.out, scenario=args.scenario, seed=args.seed, mode=args.mode, plan=plan,
                              signing_key_file=args.signing_key_file, reference=not args.no_reference,
                              overrides=tuple(args.overrides))
        print(json.dumps(result, indent=1, default=str))
        if "identical" in result:
            print(f"touchdown {'identical to' if result['identical'] else 'DIFFERENT from'} the undisturbed "
                  f"landing", file=sys.stderr)
        return 0
    from hil.fuzz import fuzz_links

    if args.datagrams < 1:
        raise UsageError(f"--datagrams {args.datagrams}: must be at least 1")
    if not 0.0 <= args.framed_fraction <= 1.0:
        raise UsageError(f"--framed-fraction {args.framed_fraction}: must be within 0..1")
    result = fuzz_links(args.datagrams, framed_fraction=args.framed_fraction, seed=args.fuzz_seed,
                        signed=args.signed, progress=True)
    print(json.dumps(result, indent=1, default=str))
    return 0
