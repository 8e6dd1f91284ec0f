"""Software in the loop: the flight software and the simulator as two processes, one landing.

`run_sil` resolves the scenario, writes the flight software's configuration
for the mode, starts `avgs sim` and `avgs fsw` as separate processes on free
loopback ports (MAVLink over UDP, camera scans over Zenoh), supervises them,
shows progress, and leaves a run directory:

    scenario.json  the resolved scenario, seed and mode
    fsw.toml       the flight software's configuration
    sim.json       the simulator's run record (start, touchdown, trajectory)
    events.jsonl   the flight software's cycles and decisions
    flight.tlog    the MAVLink telemetry log
    scans/         every scan served, as .npz
    sim.log, fsw.log
    summary.json   the result (written last, also when a program failed)
    *.png          pictures (see hil.plots)

If either program dies, both are stopped and the summary says which and why;
what was recorded stays.
"""

from __future__ import annotations

import json
import logging
import socket
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgs_fsw.app import load_config
from avgs_fsw.params import merge_mappings
from hil.errors import HilError, UsageError
from hil.procs import Child, Supervisor, free_port, python_command
from sim_bridge.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

#: Flight-software settings per mode, on top of the scenario's [guidance] table.
MODES: dict[str, dict[str, Any]] = {
    "unguided": {"steer": False},
    "guided-digital": {"fom": "digital", "rule": "row-column", "hysteresis_margin": 0.0},
    "guided-lab": {"fom": "lab", "rule": "min", "hysteresis_margin": 0.0},
    # this project's best (docs/validation.md says what each setting is worth, measured on the same runs)
    "guided": {
        "fom": "gradient",             # fine-texture contrast over the mean level (avgs_fsw.core.texture)
        "rule": "min",                 # the lowest subframe: with a figure of merit that ranks well, the best
        "scan_placement": "centre",    # the next scan centred on the site: it can move any way, one subframe
        "site_step_max": 1.5,          # at most to a neighbouring subframe; a scan moved off the site keeps it
        "hysteresis_margin": 0.1,      # another site must be 10 % smoother to take over
        "reachability": True,          # only subframes the vehicle can still reach
        "low_alt_m": 300.0,            # two scales: below 300 m, where rocks are resolved, ...
        "fom_low": "digital",          # ... the digital figure of merit finds them better
        "rule_low": "min",
        "spot_alt_m": 200.0,           # below 200 m: the smoothest reachable footprint-sized window of the scan
        "point_gimbal": True,          # the gimbal points each scan (no total-field-of-view clamps)
        "site_bound": "first-scan",    # sites inside the first scan's ground, as the paper's lab runs
        "survey_window_fraction": 0.125,  # the first site: the smoothest window an eighth of the scan wide ...
        "survey_distinct_ratio": 0.76,    # ... when one is distinctly smoother than the median window,
        "survey_max_level": 1.3,          # ... and not much brighter (a slope facing the low sun)
    },
}


class RunFailed(HilError):
    """A program of the run stopped with an error; the message has the tail of its log."""


@dataclass(frozen=True, slots=True)
class SilOptions:
    scenario: str = "paper-digital"
    seed: int = 0
    mode: str = "guided"
    lockstep: bool = True
    out: Path | None = None
    gcs_url: str | None = "udpout:127.0.0.1:14550"
    overrides: tuple[str, ...] = ()
    timeout_s: float = 600.0
    plots: bool = True
    save_scans: bool = True
    signing_key_file: Path | None = None
    """The vehicle link's signing key for both programs (None: AVGS_SIGNING_KEY if set, else unsigned)."""
    gcs_signing_key_file: Path | None = None
    zenoh_config: Path | None = None
    """A Zenoh JSON5 config both programs read first (TLS, user/password, access control)."""
    camera_connect: tuple[str, ...] = ()
    """More Zenoh endpoints the flight software's camera connects to (a shared mesh; hil.fuzz puts a rogue there)."""


def scenario_guidance(scenario: Scenario) -> dict[str, Any]:
    """The scenario's [guidance] table, over the sun's place, which the flight software knows (the ephemeris)."""
    return {"sun_elevation_deg": scenario.sun.elevation_deg, "sun_azimuth_deg": scenario.sun.azimuth_deg,
            **scenario.guidance}


def guidance_for_mode(scenario: Scenario, mode: str, explicit: Iterable[str] = ()) -> dict[str, Any]:
    """The [guidance] table the flight software gets for `mode`.

    The mode's settings lie over the scenario's, and the keys in `explicit`
    (those given on the command line, `--set guidance.KEY=VALUE`) over both.
    """
    if mode not in MODES:
        raise UsageError(f"--mode {mode!r}: unknown (known: {', '.join(MODES)})")
    table = scenario_guidance(scenario)
    out = merge_mappings(table, MODES[mode])
    out.update({k: table[k] for k in explicit if k in table})
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise UsageError(f"cannot write {v!r} to TOML")


def to_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """A small TOML writer for nested tables of scalars and lists."""
    lines: list[str] = []

    def emit(prefix: str, table: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
        subs = {k: v for k, v in table.items() if isinstance(v, Mapping)}
        if scalars or not subs:
            lines.append(f"[{prefix}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
            lines.append("")
        for k, v in subs.items():
            emit(f"{prefix}.{k}", v)

    for name, table in tables.items():
        emit(name, table)
    return "\n".join(lines)


def default_run_dir(scenario: str, seed: int, mode: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{Path(scenario).stem}-s{seed}-{mode}"


class Progress:
    """One status line on a terminal (altitude, cycle, decision), plain lines otherwise."""

    def __init__(self, stream: Any = sys.stderr) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last = 0.0

    def update(self, text: str, final: bool = False) -> None:
        now = time.monotonic()
        if not final and not self.tty and now - self._last < 2.0:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r\x1b[K" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _tail_progress(path: Path, offset: int) -> tuple[dict[str, Any] | None, int]:
    """The newest progress record the simulator logged after `offset`."""
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        return None, offset
    last = None
    end = data.rfind(b"\n")
    if end < 0:
        return None, offset
    for line in data[:end].splitlines():
        if line.startswith(b'{"progress"'):
            try:
                last = json.loads(line)["progress"]
            except (ValueError, KeyError):
                pass
    return last, offset + end + 1


def _last_decision(path: Path) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 8192))
            lines = f.read().splitlines()
    except FileNotFoundError:
        return ""
    for line in reversed(lines):
        if b'"event":"decision"' in line or b'"event":"state"' in line:
            try:
                return str(json.loads(line)["text"])
            except (ValueError, KeyError):
                return ""
    return ""


def run_sil(opts: SilOptions, progress: Callable[[str, bool], None] | None = None,
            on_start: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Fly one landing with both programs; the summary (also written to the run directory).

    `on_start`, if given, is called once both programs are started, with the
    run's ports and directory (`mavlink_port`, `zenoh_endpoint`, `run_dir`).
    """
    from sim_bridge.scenario import ScenarioError

    if opts.seed < 0:
        raise UsageError(f"--seed {opts.seed}: must be non-negative")
    from avgs_fsw.link.signing import load_signing_key
    from hil.keys import GCS_SIGNING_KEY_ENV, SIGNING_KEY_ENV

    # a bad key or config file is refused here, in one line, before anything starts
    signed = load_signing_key(opts.signing_key_file, env=SIGNING_KEY_ENV) is not None
    gcs_signed = load_signing_key(opts.gcs_signing_key_file, env=GCS_SIGNING_KEY_ENV) is not None
    key_args = ["--signing-key-file", str(opts.signing_key_file)] if opts.signing_key_file else []
    gcs_key_args = ["--gcs-signing-key-file", str(opts.gcs_signing_key_file)] if opts.gcs_signing_key_file else []
    zenoh_args: list[str] = []
    camera_config = ""
    if opts.zenoh_config is not None:
        if not opts.zenoh_config.is_file():
            raise UsageError(f"--zenoh-config {opts.zenoh_config}: no such file")
        zenoh_args = ["--zenoh-config", str(opts.zenoh_config)]
        camera_config = f",config={opts.zenoh_config}"
    from avgs_fsw.params import parse_overrides

    try:
        overrides = parse_overrides(opts.overrides)
        scenario = load_scenario(opts.scenario, overrides)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    guidance = guidance_for_mode(scenario, opts.mode, overrides.get("guidance", {}))
    out = opts.out or default_run_dir(opts.scenario, opts.seed, opts.mode)
    out.mkdir(parents=True, exist_ok=True)
    fsw_toml = out / "fsw.toml"
    fsw_toml.write_text(to_toml({"guidance": guidance,
                                 "executive": {"cycle_s": scenario.run.cycle_s,
                                               # lockstep: a slow frame on a loaded machine costs only
                                               # waiting, never a different landing
                                               **({"scan_timeout_s": 10.0} if opts.lockstep else {})}}))
    load_config(fsw_toml)  # refuse a bad [guidance] table before starting anything
    (out / "scenario.json").write_text(json.dumps(
        {"scenario": scenario.to_mapping(), "seed": opts.seed, "mode": opts.mode,
         "lockstep": opts.lockstep, "overrides": list(opts.overrides)}, indent=1, default=str))
    for stale in ("summary.json", "sim.json", "events.jsonl", "flight.tlog"):
        (out / stale).unlink(missing_ok=True)

    mav_port = free_port()
    zenoh_port = free_port(kind=socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    sim_argv = python_command([
        "sim", "--scenario", opts.scenario, "--seed", str(opts.seed),
        "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--gcs", opts.gcs_url or "none",
        "--zenoh-listen", endpoint, "--tlog", str(out / "flight.tlog"), "--result", str(out / "sim.json"),
        "--lockstep" if opts.lockstep else "--realtime",
        *(["--scans", str(out / "scans")] if opts.save_scans else []),
        *[a for o in opts.overrides for a in ("--set", o)], *key_args, *gcs_key_args, *zenoh_args,
    ])
    fsw_argv = python_command([
        "fsw", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
        "--camera", f"zenoh:endpoint={','.join((endpoint, *opts.camera_connect))},"
                    f"open_timeout_s={opts.timeout_s:g}{camera_config}",
        "--config", str(fsw_toml), "--events", str(out / "events.jsonl"), *key_args,
    ])
    wall0 = time.perf_counter()
    failure: str | None = None
    sim_rc: int | None = None
    fsw_rc: int | None = None
    with Supervisor() as sup:
        sim = sup.start("simulator", sim_argv, out / "sim.log")
        fsw = sup.start("flight software", fsw_argv, out / "fsw.log")
        if on_start is not None:
            on_start({"mavlink_port": mav_port, "zenoh_endpoint": endpoint, "run_dir": str(out)})
        offset = 0
        deadline = time.monotonic() + opts.timeout_s
        while True:
            done = sup.wait_any(0.1)
            if progress is not None:
                p, offset = _tail_progress(out / "sim.log", offset)
                if p is not None:
                    progress(f"t {p['t_s']:5.1f} s  alt {p['alt_m']:7.1f} m  cycle {p['cycle']:3d}  "
                             f"{_last_decision(out / 'events.jsonl')[:60]}", False)
            if done is not None:
                break
            if time.monotonic() > deadline:
                failure = f"the run took longer than {opts.timeout_s:g} s of wall time"
                break
        if failure is None:
            sim_rc = sim.poll()
            fsw_rc = fsw.poll()
            if sim_rc is not None and sim_rc != 0 and not (out / "sim.json").exists():
                failure = _died(sim, sim_rc)
            elif fsw_rc is not None and fsw_rc != 0:
                failure = _died(fsw, fsw_rc)
            elif sim_rc is not None:
                # the simulator is done: give the flight software a moment to see touchdown
                try:
                    fsw_rc = fsw.popen.wait(timeout=10.0)
                except Exception:  # noqa: BLE001 - it is stopped below either way
                    fsw_rc = None
                if fsw_rc not in (None, 0):
                    failure = _died(fsw, fsw_rc)
            else:
                sim_rc = sim.popen.wait(timeout=30.0)
    wall = time.perf_counter() - wall0
    summary = _summary(out, opts, wall, failure)
    summary["integrity"] = integrity_block(out, signed, gcs_signed)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if opts.plots:  # also for a failed run: the pictures show what was recorded
        try:
            from hil.plots import make_run_plots

            summary["pictures"] = [p.name for p in make_run_plots(out)]
            (out / "summary.json").write_text(json.dumps(summary, indent=1))
        except Exception as exc:  # noqa: BLE001 - pictures must never lose a run
            log.warning("pictures failed: %s", exc)
    if failure is not None:
        raise RunFailed(f"{failure} (run directory {out})")
    return summary


#: Counters of an integrity record that are foreign traffic when not zero (besides every `refused` table).
FOREIGN_COUNTERS = ("foreign_peers", "peers_refused", "stale_markers", "bad_requests", "dropped_queries")


def _refusals(tree: Any, path: str, out: dict[str, int]) -> None:
    """Every non-zero refusal in an integrity record, flattened to `where.reason` keys."""
    if not isinstance(tree, Mapping):
        return
    for key, value in tree.items():
        where = f"{path}.{key}" if path else str(key)
        if key == "refused" and isinstance(value, Mapping):
            for reason, n in value.items():
                if isinstance(n, int) and n > 0:
                    out[f"{path}.{reason}" if path else str(reason)] = n
        elif key in FOREIGN_COUNTERS and isinstance(value, int) and value > 0:
            out[where] = value
        elif isinstance(value, Mapping):
            _refusals(value, where, out)


def integrity_block(out: Path, signed: bool, gcs_signed: bool) -> dict[str, Any]:
    """summary.json's `integrity`: signing on or off, what each side refused, and whether the run was disturbed.

    A run is disturbed when anything foreign reached it: refused MAVLink packets
    on either side, frames the camera driver refused, bad or surplus camera
    queries. Its landing may then differ from the undisturbed one.
    """
    try:
        sim = json.loads((out / "sim.json").read_text())
    except (FileNotFoundError, ValueError):
        sim = {}
    stop = next((e for e in reversed(_read_events(out / "events.jsonl")) if e.get("kind") == "stop"), {})
    sim_side = sim.get("integrity") or {}
    fsw_side = stop.get("integrity") or {}
    disturbances: dict[str, int] = {}
    _refusals(sim_side, "vehicle", disturbances)
    _refusals({"link": fsw_side.get("link") or {}}, "flight_software", disturbances)
    for reason, n in (fsw_side.get("camera_refused") or {}).items():
        if n:
            disturbances[f"flight_software.camera.{reason}"] = int(n)
    # scan queries the camera served beyond those the flight software made (each cycle's one, answered or not)
    queries = (sim_side.get("camera") or {}).get("queries")
    own = (stop.get("scans") or 0) + (stop.get("scans_missing") or 0)
    foreign_queries = max(0, int(queries) - int(own)) if queries is not None and stop else 0
    if foreign_queries:
        disturbances["vehicle.camera.foreign_queries"] = foreign_queries
    return {"signing": signed, "gcs_signing": gcs_signed, "vehicle": sim_side, "flight_software": fsw_side,
            "foreign_queries": foreign_queries, "disturbed": bool(disturbances), "disturbances": disturbances}


def _died(child: Child, rc: int) -> str:
    tail = child.tail(8).strip().splitlines()
    last = tail[-1] if tail else ""
    return f"the {child.name} stopped with exit status {rc}: {last}"


def _read_events(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    try:
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
    except FileNotFoundError:
        pass
    return out


def _summary(out: Path, opts: SilOptions, wall_s: float, failure: str | None) -> dict[str, Any]:
    try:
        sim = json.loads((out / "sim.json").read_text())
    except (FileNotFoundError, ValueError):
        sim = {}
    events = _read_events(out / "events.jsonl")
    stop = next((e for e in reversed(events) if e.get("kind") == "stop"), {})
    decisions = sum(1 for e in events if e.get("kind") == "event" and e.get("event") == "decision")
    summary: dict[str, Any] = {
        "scenario": sim.get("scenario", Path(opts.scenario).stem),
        "seed": opts.seed,
        "mode": opts.mode,
        "lockstep": opts.lockstep,
        "verdict": sim.get("verdict", "unsafe"),
        "reasons": sim.get("reasons", [failure or "no result"]),
        "touchdown": sim.get("touchdown"),
        "propellant_used_kg": sim.get("propellant_used_kg"),
        "cycles": sim.get("cycles", 0),
        "missed_cycles": sim.get("missed_cycles", 0),
        "fsw_cycles": stop.get("cycles"),
        "decisions": decisions,
        "scans_rejected": stop.get("scans_rejected"),
        "fallbacks": stop.get("fallbacks"),
        "sim_time_s": sim.get("sim_time_s"),
        "wall_time_s": wall_s,
        "start": sim.get("start"),
        "failure": failure,
    }
    return summary
