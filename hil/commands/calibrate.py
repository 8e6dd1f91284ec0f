"""`avgs calibrate`: the lab rating's constants for a scenario's camera and kind of surface, as the paper chose them.

c = e = the camera's dark level; b, d = what the mid and high bands read on a
featureless scene at the scenes' median brightness (the camera's noise); a =
the weight whose lowest rating picks the truly safest subframes (hazard map)
in nadir scans from 800 to 250 m, on a surface seed the campaigns do not fly.
Prints the table and the [guidance.lab] table to put in the scenario
(docs/algorithms.md section 3, docs/validation.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.commands.checks import output_file
from hil.errors import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser("calibrate", help="calibrate the lab rating's constants for a scenario (as the paper did)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, help="scenario name or TOML file")
    p.add_argument("--surface-seed", type=int, default=2,
                   help="surface to calibrate on (default 2: the campaigns fly 1)")
    p.add_argument("--points", type=int, default=60, help="random scan centres (default 60)")
    p.add_argument("--altitude", type=float, action="append", default=None, metavar="M",
                   help="scan altitude, repeatable (default: 800, 600, 400, 250 m)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, as for `avgs sil` (e.g. camera.electronic_noise_fs=0.01)")
    p.add_argument("--json", type=Path, default=None, help="also write the measurements to this JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from avgs_fsw.params import parse_overrides
    from hil.calibrate import ALTITUDES_M, calibrate_lab, format_table
    from sim_bridge.scenario import ScenarioError, load_scenario

    if args.points < 1:
        raise UsageError(f"--points {args.points}: need at least 1")
    if args.surface_seed < 0:
        raise UsageError(f"--surface-seed {args.surface_seed}: need 0 or more")
    if args.altitude and not all(a > 0 for a in args.altitude):
        raise UsageError(f"--altitude {' '.join(f'{a:g}' for a in args.altitude)}: need positive altitudes")
    output_file("--json", args.json)
    try:
        scenario = load_scenario(args.scenario, parse_overrides(args.set))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    bar = None if args.no_progress else tqdm(total=args.points, unit="point", file=sys.stderr,
                                             desc=f"calibrating on {scenario.name}, surface seed {args.surface_seed}")

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done - bar.n)

    try:
        cal = calibrate_lab(scenario, surface_seed=args.surface_seed, points=args.points,
                            altitudes_m=tuple(args.altitude) if args.altitude else ALTITUDES_M, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    vl, vm, vh = cal.featureless_channels
    print(f"median scene level {cal.median_level_fs:.3f} FS; dark level {cal.c:.4f} FS -> c = e = {cal.c:.4f}")
    print(f"featureless scene at that level: |VL| {vl:.4f}, |VM| {vm:.5f}, |VH| {vh:.5f} "
          f"-> b = {cal.b:.5f}, d = {cal.d:.5f}")
    print(format_table(cal))
    print()
    print(cal.to_toml(), end="")
    if args.json is not None:
        args.json.write_text(json.dumps(cal.to_json(), indent=1) + "\n")
    return 0
