"""`avgs campaign`: a Monte Carlo campaign of software-in-the-loop landings, paired across modes, resumable.

Run i of the campaign uses seed S+i for the start and all noise; every mode of
run i flies from the same initial conditions. Results go to campaign.sqlite in
the campaign directory, a row per run committed as it finishes; the same
command again resumes (finished runs are not flown again). At the end:
summary.json, a table per mode and the report (report.html).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import sqlite3
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hil.campaign import (
    CAMPAIGN_MODES,
    DEFAULT_MODES,
    CampaignSpec,
    default_workers,
    format_table,
    run_campaign,
)
from hil.errors import UsageError
from hil.keys import add_signing_arguments, signing_keys


def register(sub: Any) -> None:
    p = sub.add_parser("campaign", help="Monte Carlo campaign of SIL landings (paired modes, resumable)",
                       description=__doc__)
    p.add_argument("--scenario", required=True, metavar="NAME|FILE", help="a shipped scenario or a TOML file")
    p.add_argument("--runs", type=int, required=True, help="runs (initial conditions); each flown in every mode")
    p.add_argument("--modes", default=",".join(DEFAULT_MODES),
                   help=f"comma-separated modes (default {','.join(DEFAULT_MODES)}; known: {', '.join(CAMPAIGN_MODES)})")
    p.add_argument("--seed", type=int, default=1, help="run i uses seed S+i (default 1)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help=f"worker pairs (simulator + flight software) in parallel (default: cores, {default_workers()})")
    where.add_argument("--cluster", default=None, metavar="ADDRESS",
                       help="run on this Dask distributed scheduler (e.g. tcp://10.0.0.5:8786) instead")
    p.add_argument("--out", type=Path, default=None,
                   help="campaign directory (default campaigns/<scenario>-s<seed>[-<hash of the settings>])")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a scenario value for every run (repeatable)")
    p.add_argument("--surface-seed", default=None, metavar="N|run",
                   help="seed of the one surface the campaign flies over (default: the campaign seed); "
                        "'run': a new surface for every run (slow)")
    p.add_argument("--guidance", dest="guidance", action="append", default=[], metavar="MODE.KEY=VALUE",
                   help="change a mode's [guidance] setting, e.g. guided.hysteresis_margin=0.2 (repeatable)")
    p.add_argument("--oracle-margin", type=float, default=2.0, metavar="M",
                   help="clearance in metres from unsafe ground the oracle's site must have (default 2)")
    p.add_argument("--keep-logs", action="store_true",
                   help="keep each run's telemetry log, events and records under runs/ (large)")
    p.add_argument("--chunk", type=int, default=None, help="runs per Dask task (with --cluster)")
    p.add_argument("--camera", default=None, metavar="DRIVER[:options]",
                   help="fly every run with this camera driver (see avgs drivers); default: the scenario's "
                        "[camera] driver, else the simulated camera over Zenoh")
    add_signing_arguments(p, gcs=False)
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="inject faults into every run: key=value,... as avgs sil --fault, a value may be low:high "
                        "(drawn per run, the same for every mode of a run), e.g. kill_fsw_alt_m=150:600,"
                        "restart_after_s=1 (docs/reliability.md)")
    p.add_argument("--no-report", action="store_true", help="do not write the HTML report at the end")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _parse_guidance(items: list[str]) -> dict[str, dict[str, Any]]:
    from avgs_fsw.params import parse_overrides

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        mode, dot, rest = key.partition(".")
        if not sep or not dot or not rest:
            raise UsageError(f"--guidance {item!r}: expected MODE.KEY=VALUE")
        if mode not in CAMPAIGN_MODES:
            raise UsageError(f"--guidance {item!r}: unknown mode {mode!r} (known: {', '.join(CAMPAIGN_MODES)})")
        _merge_into(out.setdefault(mode, {}), parse_overrides([f"{rest}={value}"]))
    return out


def _merge_into(base: dict[str, Any], extra: Mapping[str, Any]) -> None:
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _merge_into(base[k], v)
        else:
            base[k] = dict(v) if isinstance(v, Mapping) else v


def default_out(spec: CampaignSpec) -> Path:
    """The same command gives the same directory, so running it again resumes."""
    name = f"{Path(spec.scenario).stem}-s{spec.seed}"
    extra = {k: v for k, v in spec.identity().items() if k not in ("scenario", "seed")}
    plain = {"overrides": [], "surface_seed": spec.seed, "guidance": {}, "oracle_margin_m": 2.0}
    if extra != plain:
        name += "-" + hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:8]
    return Path("campaigns") / name


def _check(spec: CampaignSpec) -> None:
    """The scenario, every mode's configuration and the camera, before anything is created or started."""
    from hil.campaign import _context, load_spec_scenario
    from hil.sil import check_camera_at_start, choose_camera

    _context(spec, Path("."), False)  # loads the scenario and checks each mode's flight-software tables
    camera = choose_camera(spec.camera, load_spec_scenario(spec))
    check_camera_at_start(camera)


def _check_directory(out: Path, spec: CampaignSpec) -> None:
    """The campaign directory can be written and holds this campaign or none."""
    from hil import campaign_db

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    try:
        db = campaign_db.connect(out)
    except (OSError, sqlite3.Error) as exc:
        raise UsageError(f"--out {out}: cannot hold a campaign: {exc}") from None
    try:
        rows = dict(db.execute("SELECT key, value FROM campaign").fetchall())
        asked = spec.fault_plan().text or None
        if rows and json.loads(rows.get("faults", "null")) != asked:
            had = json.loads(rows["faults"]) if "faults" in rows else "no faults"
            raise UsageError(f"--out {out}: holds a campaign flown with {had}; "
                             f"--faults {asked or '(none)'} is another one (use another --out)")
        if rows and ("camera" in rows) != bool(spec.camera):
            had = json.loads(rows["camera"]) if "camera" in rows else "the simulated camera"
            raise UsageError(f"--out {out}: holds a campaign flown with {had}; "
                             f"--camera {spec.camera or '(none)'} is another one (use another --out)")
        campaign_db.check_identity(db, spec.identity())
    finally:
        db.close()


def run(args: argparse.Namespace) -> int:
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    surface_seed: int | str | None = None
    if args.surface_seed is not None:
        if args.surface_seed == "run":
            surface_seed = "run"
        else:
            try:
                surface_seed = int(args.surface_seed)
            except ValueError:
                raise UsageError(f"--surface-seed {args.surface_seed!r}: an integer or 'run'") from None
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    if args.chunk is not None and args.chunk < 1:
        raise UsageError(f"--chunk {args.chunk}: must be at least 1")
    if not args.oracle_margin >= 0:
        raise UsageError(f"--oracle-margin {args.oracle_margin:g}: must be non-negative")
    spec = CampaignSpec(scenario=args.scenario, runs=args.runs, modes=modes, seed=args.seed,
                        overrides=tuple(args.overrides), surface_seed=surface_seed,
                        guidance=_parse_guidance(args.guidance), oracle_margin_m=args.oracle_margin,
                        signing_key_file=str(args.signing_key_file.resolve()) if args.signing_key_file else None,
                        camera=args.camera, faults=args.faults)
    signing_keys(args)  # a bad key file is refused before any worker starts
    _check(spec)
    out = args.out or default_out(spec)
    _check_directory(out, spec)
    with open(out / "command.txt", "a", encoding="utf-8") as f:
        f.write(" ".join(["avgs", *(shlex.quote(a) for a in sys.argv[1:])]) + "\n")
    print(f"campaign {out}: {spec.runs} runs x {len(modes)} modes ({', '.join(modes)}) on {spec.scenario}",
          file=sys.stderr, flush=True)
    result = run_campaign(spec, out, workers=args.workers, cluster=args.cluster, keep_logs=args.keep_logs,
                          progress=not args.no_progress, report=not args.no_report, chunk_size=args.chunk)
    print(format_table(result.summary))
    if result.errors:
        print(f"{result.errors} runs failed or were not flown (the same command flies them again)")
    print(f"campaign directory: {out}" + ("" if args.no_report else f" (report: {out / 'report.html'})"))
    return 0 if not result.errors else 1
