"""`avgs sim`: run the simulator (lander, gimbal, camera, ground) behind MAVLink and Zenoh."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.commands.checks import output_dir, output_file
from hil.errors import UsageError
from hil.keys import add_signing_arguments, signing_keys


def register(sub: Any) -> None:
    from sim_bridge.scenario import shipped_names

    p = sub.add_parser("sim", help="run the simulator (vehicle, camera and ground stand-in)",
                       description=__doc__)
    p.add_argument("--scenario", default="paper-digital", metavar="NAME|FILE",
                   help=f"a shipped scenario ({', '.join(shipped_names())}) or a TOML file")
    p.add_argument("--seed", type=int, default=0, help="run seed (surface, start, noise)")
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="link to the flight software, e.g. udpin:127.0.0.1:14540")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550", metavar="URL",
                   help="ground-station link (routed like an autopilot); 'none' for no ground station")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint for the camera server (default tcp/127.0.0.1:7447)")
    p.add_argument("--vehicle-id", default="lander1", help="vehicle id in the Zenoh keys")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="Zenoh JSON5 config read first (TLS, user/password, access control; docs/security.md)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="wait for the flight software at every cycle (default)")
    pace.add_argument("--realtime", dest="lockstep", action="store_false",
                      help="pace vehicle time with the wall clock (for hardware in the loop)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a scenario value, e.g. sun.elevation_deg=45 (repeatable)")
    p.add_argument("--tlog", type=Path, default=None, help="write the MAVLink telemetry log here")
    p.add_argument("--result", type=Path, default=None, help="write the run record (JSON) here")
    p.add_argument("--scans", type=Path, default=None, help="save every scan served into this directory")
    p.add_argument("--report-pose", action="store_true",
                   help="put the true camera pose in every frame (a camera that knows its pose)")
    p.add_argument("--surface-seed", type=int, default=None,
                   help="build the surface from this seed instead of the run seed (one surface, many starts)")
    add_signing_arguments(p, gcs=True)
    p.add_argument("--gcs-steering", action="store_true",
                   help="accept bias setpoints from the ground-station link too (off: only the flight software "
                        "steers the vehicle)")
    p.add_argument("--gcs-param-set", action="store_true",
                   help="honour the ground station's unsigned PARAM_SET on the vehicle's parameters (off: only a "
                        "signed ground-station link may set them; docs/security.md)")
    p.add_argument("--serve", action="store_true",
                   help="fly one landing per request read from stdin (JSON lines), answering on stdout, "
                        "keeping the process, its camera server and its surfaces between landings "
                        "(docs/campaigns.md)")
    p.set_defaults(func=run)


def _check_endpoint(endpoint: str) -> None:
    proto, sep, address = endpoint.partition("/")
    if not sep or not proto or not address:
        raise UsageError(f"--zenoh-listen {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")


def _check_arguments(args: argparse.Namespace, gcs: str | None) -> None:
    """The links, endpoints, ids and output paths, before the scenario is built or anything opened."""
    from avgs_fsw.camera.zenoh_driver import camera_keys
    from avgs_fsw.errors import AvgsError
    from hil.sil import check_link_url

    for option, url in (("--mavlink", args.mavlink), ("--gcs", gcs)):
        check_link_url(option, url)
    for endpoint in args.zenoh_listen or ():
        _check_endpoint(endpoint)
    try:
        camera_keys(args.vehicle_id)
    except AvgsError as exc:
        raise UsageError(f"--vehicle-id: {exc}") from None
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be non-negative")
    if args.surface_seed is not None and args.surface_seed < 0:
        raise UsageError(f"--surface-seed {args.surface_seed}: must be non-negative")
    output_file("--tlog", args.tlog)
    output_file("--result", args.result)
    output_dir("--scans", args.scans)


def run(args: argparse.Namespace) -> int:
    from avgs_fsw.params import parse_overrides
    from sim_bridge.app import SimOptions, World, run_sim
    from sim_bridge.scenario import load_scenario

    gcs = None if args.gcs.lower() == "none" else args.gcs
    _check_arguments(args, gcs)
    key, gcs_key = signing_keys(args)  # a bad key file is refused before anything opens
    overrides = parse_overrides(args.overrides)
    scenario = load_scenario(args.scenario, overrides)
    zenoh_config = ""
    if args.zenoh_config is not None:
        if not args.zenoh_config.is_file():
            raise UsageError(f"--zenoh-config {args.zenoh_config}: no such file")
        zenoh_config = str(args.zenoh_config)
    if args.serve:
        from sim_bridge.app import serve_sim

        serve_opts = SimOptions(mavlink_url=args.mavlink, gcs_url=gcs,
                                zenoh_listen=tuple(args.zenoh_listen or ["tcp/127.0.0.1:7447"]),
                                vehicle_id=args.vehicle_id, lockstep=True, zenoh_config=zenoh_config,
                                linger_s=0.2 if gcs is not None else 0.0, signing_key=key,
                                gcs_signing_key=gcs_key, gcs_steering=args.gcs_steering,
                      gcs_param_set=args.gcs_param_set)
        return serve_sim(args.scenario, list(args.overrides), serve_opts, report_pose=args.report_pose)
    world = World(scenario, args.seed, report_pose=args.report_pose, surface_seed=args.surface_seed)
    opts = SimOptions(mavlink_url=args.mavlink, gcs_url=gcs,
                      zenoh_listen=tuple(args.zenoh_listen or ["tcp/127.0.0.1:7447"]),
                      vehicle_id=args.vehicle_id, lockstep=args.lockstep, tlog_path=args.tlog,
                      zenoh_config=zenoh_config, linger_s=0.2 if gcs is not None else 0.0,
                      result_path=args.result, scans_dir=args.scans, signing_key=key,
                      gcs_signing_key=gcs_key, gcs_steering=args.gcs_steering,
                      gcs_param_set=args.gcs_param_set)

    def progress(p: dict[str, Any]) -> None:
        print(json.dumps({"progress": p}), file=sys.stderr, flush=True)

    record = run_sim(world, opts, progress)
    summary = {k: record[k] for k in ("scenario", "seed", "end", "verdict", "reasons", "touchdown",
                                      "propellant_used_kg", "cycles", "missed_cycles", "sim_time_s",
                                      "wall_time_s")}
    print(json.dumps(summary, indent=1))
    return 0 if record["end"] == "touchdown" else 1
