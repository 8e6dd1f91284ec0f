"""`avgs sil`: one software-in-the-loop landing, flight software and simulator as two processes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from hil.faults import FAULT_KEYS, parse_fault_spec
from hil.keys import add_signing_arguments, signing_keys
from hil.sil import MODES, Progress, SilOptions, default_run_dir, run_sil


def register(sub: Any) -> None:
    p = sub.add_parser("sil", help="fly one software-in-the-loop landing (the main job)",
                       description=__doc__ + " With no arguments: a guided lockstep landing on paper-digital.")
    p.add_argument("--scenario", default="paper-digital", metavar="NAME|FILE",
                   help="a shipped scenario or a TOML file (default paper-digital)")
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--mode", default="guided", choices=sorted(MODES), help="guidance mode (default guided)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="the simulator waits for the flight software every cycle (default)")
    pace.add_argument("--realtime", dest="lockstep", action="store_false", help="paced by the wall clock")
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/<time>-<scenario>-...)")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550", metavar="URL",
                   help="where the simulator routes MAVLink for a ground station ('none': nowhere)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a scenario value (repeatable); guidance.KEY also overrides the mode's setting")
    add_signing_arguments(p, gcs=True)
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="Zenoh JSON5 config both programs read first (TLS, user/password; docs/security.md)")
    p.add_argument("--camera", default=None, metavar="DRIVER[:options]",
                   help="the flight software's camera driver (see avgs drivers), e.g. "
                        "replay:path=RUN/scans to fly a recorded landing again (with its --seed); default: the "
                        "scenario's [camera] driver, else the simulated camera over Zenoh")
    p.add_argument("--gcs-param-set", action="store_true",
                   help="let the ground station set parameters over an unsigned link (off: a signed "
                        "ground-station link only; docs/security.md)")
    p.add_argument("--fault", default=None, metavar="KEY=VALUE,...",
                   help="inject faults on the real wires (docs/reliability.md), e.g. loss=0.3 or "
                        "kill_fsw_alt_m=400,restart_after_s=1; keys: " + ", ".join(FAULT_KEYS))
    p.add_argument("--no-plots", action="store_true", help="skip the pictures")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    signing_keys(args)  # a bad key is one line before anything is said or started
    parse_fault_spec(args.fault)  # and so is a bad fault spec
    out = args.out or default_run_dir(args.scenario, args.seed, args.mode)
    opts = SilOptions(scenario=args.scenario, seed=args.seed, mode=args.mode, lockstep=args.lockstep,
                      out=out, gcs_url=None if args.gcs.lower() == "none" else args.gcs,
                      overrides=tuple(args.overrides), timeout_s=args.timeout, plots=not args.no_plots,
                      signing_key_file=args.signing_key_file, gcs_signing_key_file=args.gcs_signing_key_file,
                      zenoh_config=args.zenoh_config, camera=args.camera, fault=args.fault,
                      gcs_param_set=args.gcs_param_set)
    summary = fly(opts)
    return 3 if summary.get("verdict") == "aborted" else 0


def fly(opts: SilOptions) -> dict[str, Any]:
    """Fly `opts` with a progress line and print the summary (what `avgs sil` and `avgs replay` do); the summary."""
    bar = Progress()
    camera = f" with camera {opts.camera}" if opts.camera else ""

    def started(info: dict[str, Any]) -> None:  # said once everything was checked and both programs run
        bar.update(f"{opts.mode} landing on {opts.scenario}, seed {opts.seed}{camera}: started "
                   f"(run directory {info['run_dir']})", True)

    summary = run_sil(opts, progress=bar.update, on_start=started)
    td = summary.get("touchdown") or {}
    if summary.get("verdict") == "aborted":
        bar.update(f"aborted: {'; '.join(summary.get('reasons') or [])} (what was recorded is in {opts.out})", True)
    else:
        fuel = summary.get("propellant_used_kg")
        bar.update(f"touchdown {summary['verdict']} at ({td.get('x_m', float('nan')):.1f}, "
                   f"{td.get('y_m', float('nan')):.1f}) m, "
                   f"{fuel if fuel is None else round(fuel, 1)} kg propellant, "
                   f"{summary['cycles']} cycles in {summary['wall_time_s']:.1f} s", True)
    faults = summary.get("faults")
    if faults:
        relay = faults.get("relay") or {}
        bar.update(f"faults {faults['spec']}: {len(faults.get('events', []))} process fault(s), "
                   f"up {relay.get('up', {})}, down {relay.get('down', {})}", True)
    print(json.dumps({k: summary[k] for k in ("scenario", "seed", "mode", "verdict", "reasons", "touchdown",
                                              "propellant_used_kg", "cycles", "missed_cycles", "sim_time_s",
                                              "wall_time_s")}, indent=1))
    integrity = summary.get("integrity") or {}
    if integrity.get("disturbed"):
        bar.update(f"this run was disturbed by foreign traffic: {integrity.get('disturbances')}", True)
    print(f"run directory: {opts.out}")
    return summary
