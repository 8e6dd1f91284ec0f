"""Software in the loop: the flight software and the simulator as two processes, one landing.

`run_sil` checks every argument, resolves the scenario, writes the flight
software's configuration for the mode, starts `avgs sim` and `avgs fsw` as
separate processes on free loopback ports (MAVLink over UDP, camera scans over
Zenoh), supervises them, shows progress, and leaves a run directory:

    scenario.json  the resolved scenario, seed, mode and camera
    fsw.toml       the flight software's configuration
    sim.json       the simulator's run record (start, touchdown, trajectory)
    events.jsonl   the flight software's cycles and decisions
    flight.tlog    the MAVLink telemetry log
    scans/         every scan served (avgs_fsw.camera.recording), replayable
    sim.log, fsw.log
    state.json     running / finished / failed / aborted (written first and last)
    fsw.checkpoint.json  the guidance state after the last cycle (a restarted flight software resumes it)
    faults.json    with --fault: what was asked and what was done (docs/reliability.md)
    summary.json   the result (written last and atomically, also when a program failed or was stopped)
    *.png          pictures (see hil.plots)

The camera is the simulated one over Zenoh unless `camera` (`--camera
DRIVER[:options]`, or the scenario's `[camera] driver`) names another driver:
the flight software then uses that driver, checked against the contract's
start clauses here first, and the simulator still flies the vehicle (its
camera goes unused and nothing is recorded under scans/). `replay:path=RUN/scans`
with the recorded run's seed flies that landing again on its recorded scans.

If either program dies, both are stopped and the summary says which and why;
what was recorded stays. A run that never started (a program that could not
open its links) has no verdict: summary.json says null and the failure.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgs_fsw.errors import AvgsError
from avgs_fsw.params import merge_mappings
from hil.errors import HilError, UsageError
from hil.procs import Child, Supervisor, free_port, python_command
from sim_bridge.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

#: The paper's rules where this project's guidance (the `GuidanceParams` defaults, the `guided` mode)
#: goes further: one figure of merit and rule down to the lock altitude, each next scan anchored on the
#: chosen subframe and placed electronically in the total field of view (no gimbal), no hysteresis, no
#: step limit, no bound, no reachability, no footprint-scale stage and no survey of the first scan.
#: Over them `guided-digital` and `guided-lab` fly the paper's two systems; `unguided` and the
#: campaign's `oracle` observe and designate with them, as they always have.
PAPER_RULES: dict[str, Any] = {
    "fom": "digital",
    "rule": "row-column",
    "scan_placement": "anchor",
    "site_step_max": 0.0,
    "hysteresis_margin": 0.0,
    "reachability": False,
    "low_alt_m": 0.0,
    "fom_low": "same",
    "rule_low": "same",
    "spot_alt_m": 0.0,
    "point_gimbal": False,
    "site_bound": "none",
    "survey_window_fraction": 0.0,
    "survey_distinct_ratio": 0.0,
    "survey_max_level": 0.0,
}

#: Flight-software settings per mode, on top of the scenario's [guidance] table. `guided`, this
#: project's best, is the `GuidanceParams` defaults (docs/validation.md says what each setting is worth,
#: measured on the same runs); the other modes are overrides of them.
MODES: dict[str, dict[str, Any]] = {
    "unguided": {**PAPER_RULES, "steer": False},
    # the paper's two systems: its figures of merit and rules, and no slope refusal (the paper has none)
    "guided-digital": {**PAPER_RULES, "slope_refusal": False},
    "guided-lab": {**PAPER_RULES, "fom": "lab", "rule": "min", "slope_refusal": False},
    "guided": {},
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
    gcs_param_set: bool = False
    """Let the ground station set parameters over an unsigned link, on both programs (off: signed only)."""
    fault: str | None = None
    """Faults to inject (hil.faults: `key=value,...`, e.g. `loss=0.3` or `kill_fsw_alt_m=400,restart_after_s=1`)."""
    camera: str | None = None
    """The flight software's camera, `DRIVER[:options]` (None: the scenario's `[camera] driver`, else the
    simulated camera over Zenoh); a `zenoh` spec adds its options to the run's own endpoint."""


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


def check_link_url(option: str, url: str | None) -> None:
    """UsageError naming `option` unless `url` (None: no link) is a MAVLink link URL."""
    if url is None:
        return
    from avgs_fsw.link.mavlink import parse_link_url

    try:
        parse_link_url(url)
    except AvgsError as exc:
        raise UsageError(f"{option} {url!r}: {exc}") from None


def prepare_run_dir(out: Path, option: str = "--out") -> Path:
    """Create the run directory `out` and make sure files can be written in it; UsageError in one line if not."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"{option} {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-check-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option} {out}: cannot write a run directory there: "
                         f"{exc.strerror or exc}") from None
    return out


@dataclass(frozen=True, slots=True)
class CameraChoice:
    """The flight software's camera for a run: the spec it gets, and whether it is the simulated camera."""

    spec: str | None
    """The driver spec as given (None: the simulated camera over Zenoh, with the run's endpoint)."""
    name: str
    options: dict[str, str]

    @property
    def simulated(self) -> bool:
        return self.name == "zenoh"


def choose_camera(explicit: str | None, scenario: Scenario) -> CameraChoice:
    """The camera of a run from `--camera` (else the scenario's `[camera] driver`), checked as a spec:
    the driver installed, its options valid. Nothing is created or opened."""
    from avgs_fsw.camera.registry import check_spec

    spec = explicit if explicit is not None else (scenario.camera_driver or None)
    if spec is None or not spec.strip():
        return CameraChoice(None, "zenoh", {})
    where = "--camera" if explicit is not None else f"{scenario.source}: camera.driver"
    try:
        name, options = check_spec(spec)
    except AvgsError as exc:
        raise UsageError(f"{where} {spec!r}: {exc}") from None
    if name == "zenoh" and "endpoint" in options:
        raise UsageError(f"{where} {spec!r}: the simulated camera's endpoint is the run's own; "
                         "leave endpoint out (use camera_connect for more)")
    return CameraChoice(spec, name, options)


def check_camera_at_start(choice: CameraChoice) -> None:
    """Open a driver other than the simulated camera here and run the contract's start clauses on it
    (registry.open_checked), so that a driver breaking them is refused before anything starts."""
    if choice.simulated or choice.spec is None:
        return
    from avgs_fsw.camera.registry import open_checked

    try:
        driver = open_checked(choice.spec)
    except AvgsError as exc:
        raise UsageError(f"--camera {choice.spec!r}: {exc}") from None
    driver.close()


def _camera_arg(choice: CameraChoice, endpoint: str, opts: SilOptions, camera_config: str) -> str:
    """The flight software's `--camera` for the run."""
    if not choice.simulated:
        assert choice.spec is not None
        return choice.spec
    extra = "".join(f",{k}={v}" for k, v in choice.options.items()
                    if k not in ("open_timeout_s",) and not (k == "config" and camera_config))
    timeout = choice.options.get("open_timeout_s", f"{opts.timeout_s:g}")
    return (f"zenoh:endpoint={','.join((endpoint, *opts.camera_connect))},"
            f"open_timeout_s={timeout}{camera_config}{extra}")


def default_run_dir(scenario: str, seed: int, mode: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{Path(scenario).stem}-s{seed}-{mode}"


class Progress:
    """One status line on a terminal (altitude, cycle, decision), plain lines otherwise."""

    def __init__(self, stream: Any = None) -> None:
        self.stream = stream if stream is not None else sys.stderr  # the stderr of the call, not of the import
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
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

    # every argument is checked here, in one line each, before anything is created, opened or started
    if opts.seed < 0:
        raise UsageError(f"--seed {opts.seed}: must be non-negative")
    if not opts.timeout_s > 0:
        raise UsageError(f"--timeout {opts.timeout_s:g}: must be positive")
    check_link_url("--gcs", opts.gcs_url)
    from hil.faults import FaultInjector, parse_fault_spec

    faults = parse_fault_spec(opts.fault)
    from avgs_fsw.link.signing import load_signing_key
    from hil.keys import GCS_SIGNING_KEY_ENV, SIGNING_KEY_ENV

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

    sim_overrides = list(opts.overrides)
    if faults.any and opts.lockstep and not any(o.startswith("run.lockstep_timeout_s=") for o in sim_overrides):
        # under faults a lost marker or a dead flight software costs the lockstep wait: about a cycle, as
        # the vehicle would fly on for a cycle in real time
        sim_overrides.append("run.lockstep_timeout_s=1.0")
    try:
        overrides = parse_overrides(sim_overrides)
        scenario = load_scenario(opts.scenario, overrides)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    guidance = guidance_for_mode(scenario, opts.mode, overrides.get("guidance", {}))
    camera = choose_camera(opts.camera, scenario)
    executive = {"cycle_s": scenario.run.cycle_s,
                 # lockstep: a slow frame on a loaded machine costs only waiting, never a different landing
                 **({"scan_timeout_s": 10.0} if opts.lockstep else {})}
    from avgs_fsw.app import FswConfig
    from avgs_fsw.params import from_mapping

    from_mapping(FswConfig, {"guidance": guidance, "executive": executive}, where="fsw.toml")  # a bad [guidance]
    check_camera_at_start(camera)
    out = prepare_run_dir(opts.out or default_run_dir(opts.scenario, opts.seed, opts.mode))
    fsw_toml = out / "fsw.toml"
    fsw_toml.write_text(to_toml({"guidance": guidance, "executive": executive,
                                 **({"link": {"gcs_param_set": True}} if opts.gcs_param_set else {})}))
    from avgs_fsw.app import load_config

    load_config(fsw_toml)
    (out / "scenario.json").write_text(json.dumps(
        {"scenario": scenario.to_mapping(), "seed": opts.seed, "mode": opts.mode,
         "lockstep": opts.lockstep, "overrides": list(opts.overrides), "camera": camera.spec},
        indent=1, default=str))
    for stale in ("summary.json", "sim.json", "events.jsonl", "flight.tlog"):
        (out / stale).unlink(missing_ok=True)
    record_scans = opts.save_scans and camera.simulated  # another driver: the simulated camera serves nothing
    if record_scans and (out / "scans").is_dir():  # an earlier run's recording in this directory
        from avgs_fsw.camera.recording import CAMERA_FILE, list_scans

        for old in [*list_scans(out / "scans"), out / "scans" / CAMERA_FILE]:
            old.unlink(missing_ok=True)

    mav_port = free_port()
    zenoh_port = free_port(kind=socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    vehicle = camera.options.get("vehicle") if camera.simulated else None
    sim_argv = python_command([
        "sim", "--scenario", opts.scenario, "--seed", str(opts.seed),
        "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--gcs", opts.gcs_url or "none",
        "--zenoh-listen", endpoint, "--tlog", str(out / "flight.tlog"), "--result", str(out / "sim.json"),
        "--lockstep" if opts.lockstep else "--realtime",
        *(["--scans", str(out / "scans")] if record_scans else []),
        *(["--vehicle-id", vehicle] if vehicle else []),
        *[a for o in sim_overrides for a in ("--set", o)], *key_args, *gcs_key_args, *zenoh_args,
        *(["--gcs-param-set"] if opts.gcs_param_set else []),
    ])
    injector = FaultInjector(faults, vehicle_port=mav_port, zenoh_endpoint=endpoint) if faults.any else None
    fsw_url = injector.fsw_mavlink_url if injector is not None else f"udpout:127.0.0.1:{mav_port}"
    fsw_endpoint = injector.fsw_camera_endpoint if injector is not None else endpoint
    fsw_argv = python_command([
        "fsw", "--mavlink", fsw_url,
        "--camera", _camera_arg(camera, fsw_endpoint, opts, camera_config),
        "--config", str(fsw_toml), "--events", str(out / "events.jsonl"), *key_args,
        "--checkpoint", str(out / CHECKPOINT_FILE),
    ])
    (out / CHECKPOINT_FILE).unlink(missing_ok=True)
    if injector is not None:
        (out / "faults.json").write_text(json.dumps({"spec": faults.to_text(), "asked": faults.to_json()}, indent=1))
    _write_state(out, "running", pid=os.getpid(), started_unix_s=time.time())
    wall0 = time.perf_counter()
    failure: str | None = None
    sim_rc: int | None = None
    fsw_rc: int | None = None
    aborted = _AbortOnSignals()
    warming = _Warming()
    try:
        with Supervisor() as sup:
            sim = sup.start("simulator", sim_argv, out / "sim.log")
            procs = _FaultedFsw(sup, fsw_argv, out / "fsw.log")
            fsw = procs.start()
            if injector is not None:
                injector.kill_fsw = procs.kill
                injector.restart_fsw = procs.restart
                injector.stop_sim = lambda: _signal_group(sim, signal.SIGSTOP)
                injector.continue_sim = lambda: _signal_group(sim, signal.SIGCONT)
                injector.start()
            if on_start is not None:
                on_start({"mavlink_port": mav_port, "zenoh_endpoint": endpoint, "run_dir": str(out)})
            offset = 0
            deadline = time.monotonic() + opts.timeout_s
            warm_at = time.monotonic() + _WARM_AFTER_S
            while True:
                if opts.plots and time.monotonic() >= warm_at:
                    warming.start()  # the pictures' matplotlib, while the landing flies
                done = sup.wait_any(0.1)
                procs.service()
                if done is not None and procs.expected_exit(done):
                    done = None  # killed by the fault injector: it is restarted (or stays dead)
                if progress is not None:
                    p, offset = _tail_progress(out / "sim.log", offset)
                    if p is not None:
                        progress(f"t {p['t_s']:5.1f} s  alt {p['alt_m']:7.1f} m  cycle {p['cycle']:3d}  "
                                 f"{_last_decision(out / 'events.jsonl')[:60]}", False)
                if aborted.signal is not None:
                    failure = f"aborted by {aborted.signal}"
                    break
                if done is not None:
                    break
                if time.monotonic() > deadline:
                    failure = f"the run took longer than {opts.timeout_s:g} s of wall time"
                    break
            fsw = procs.current
            if fsw is not None and fsw.pid in procs.killed_for_good():
                fsw = None  # killed by the injector and not started again: the vehicle flew on without it
            if failure is None:
                sim_rc = sim.poll()
                fsw_rc = fsw.poll() if fsw is not None else None
                if sim_rc is not None and sim_rc != 0 and not (out / "sim.json").exists():
                    failure = _died(sim, sim_rc)
                elif fsw_rc is not None and fsw_rc != 0:
                    failure = _died(fsw, fsw_rc)
                elif sim_rc is not None and fsw is not None:
                    # the simulator is done: give the flight software a moment to see touchdown
                    try:
                        fsw_rc = fsw.popen.wait(timeout=10.0)
                    except Exception:  # noqa: BLE001 - it is stopped below either way
                        fsw_rc = None
                    if fsw_rc not in (None, 0):
                        failure = _died(fsw, fsw_rc)
                elif sim_rc is None:
                    sim_rc = sim.popen.wait(timeout=30.0)
            if injector is not None:
                injector.stop()
    finally:
        aborted.restore()
    wall = time.perf_counter() - wall0
    summary = _summary(out, opts, wall, failure, camera.spec)
    summary["integrity"] = integrity_block(out, signed, gcs_signed)
    if injector is not None:
        summary["faults"] = {**injector.record(), "restarts": procs.restarts}
        (out / "faults.json").write_text(json.dumps(summary["faults"], indent=1, default=str))
    if aborted.signal is not None:
        summary["verdict"] = "aborted"
        summary["reasons"] = [f"the run was stopped by {aborted.signal} before it ended"]
    _write_json_atomic(out / "summary.json", summary)
    _write_state(out, "aborted" if aborted.signal else ("failed" if failure else "finished"),
                 pid=os.getpid(), wall_time_s=wall)
    if opts.plots:  # also for a failed run: the pictures show what was recorded
        try:
            warming.join()  # matplotlib imported and warm (never draw while it imports)
            from hil.plots import make_run_plots

            summary["pictures"] = [p.name for p in make_run_plots(out)]
            _write_json_atomic(out / "summary.json", summary)
        except Exception as exc:  # noqa: BLE001 - pictures must never lose a run
            log.warning("pictures failed: %s", exc)
    if failure is not None and aborted.signal is None:
        raise RunFailed(f"{failure} (run directory {out})")
    return summary


_WARM_AFTER_S = 0.8
"""Wall seconds after both programs are started (their start-up has the cores) before matplotlib is warmed."""


class _Warming:
    """`hil.plots.warm` on a thread of its own, started once (the pictures' import and fonts, 1-2 s of CPU)."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=_warm_plots, name="plots-warm", daemon=True)
            self._thread.start()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()


def _warm_plots() -> None:
    try:
        from hil.plots import warm

        warm()
    except Exception as exc:  # noqa: BLE001 - a head start only: the pictures import it again if need be
        log.debug("pictures: warming failed (%s)", exc)


CHECKPOINT_FILE = "fsw.checkpoint.json"
"""The flight software's guidance checkpoint in a run directory (a restarted flight software resumes from it)."""


def _write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON so that a reader sees the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


def _write_state(out: Path, state: str, **extra: Any) -> None:
    """`state.json`: whether the run is running, finished, failed or aborted (written first and last)."""
    _write_json_atomic(out / "state.json", {"state": state, **extra})


def _signal_group(child: Child, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(child.pid, sig)


class _AbortOnSignals:
    """SIGINT, SIGTERM and SIGHUP end the run in an orderly way: both programs stopped, a summary that says so."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.signal: str | None = None
        self._previous: dict[int, Any] = {}
        if threading.current_thread() is not threading.main_thread():
            return  # only the main thread may set handlers: the caller's own then apply
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        self.signal = signal.Signals(signum).name

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class _FaultedFsw:
    """The flight-software child of a run, which the fault injector may kill -9 and start again."""

    def __init__(self, sup: Supervisor, argv: list[str], log_path: Path) -> None:
        self.sup = sup
        self.argv = argv
        self.log_path = log_path
        self.current: Child | None = None
        self.restarts = 0
        self._killed: set[int] = set()
        self._dead_current = False
        self._restart_pending = False
        self._lock = threading.Lock()

    def start(self) -> Child:
        child = self.sup.start("flight software", self.argv, self.log_path)
        with self._lock:
            self.current = child
        return child

    def kill(self) -> None:
        with self._lock:
            child = self.current
            if child is None:
                return
            self._killed.add(child.pid)
            self._dead_current = True
        _signal_group(child, signal.SIGKILL)

    def restart(self) -> None:
        """Ask for the flight software to be started again (by `service`, from the supervising thread)."""
        with self._lock:
            self._restart_pending = True

    def service(self) -> None:
        """Start the flight software again if a restart is due.

        In the supervising thread only: a child dies with the thread that started it (PR_SET_PDEATHSIG
        follows the thread, and the injector's timers are threads that end).
        """
        with self._lock:
            if not self._restart_pending:
                return
            self._restart_pending = False
            self._dead_current = False
        self.restarts += 1
        self.start()

    def killed_for_good(self) -> set[int]:
        """The current child's pid if the injector killed it and has not started another."""
        with self._lock:
            return {self.current.pid} if self._dead_current and self.current is not None else set()

    def expected_exit(self, child: Child) -> bool:
        """True (and the child forgotten) if `child` is one the injector killed."""
        with self._lock:
            if child.pid not in self._killed:
                return False
            self._killed.discard(child.pid)
        child.popen.wait()
        self.sup.children.remove(child)
        if child.log_file is not None:
            child.log_file.close()
            child.log_file = None
        return True


#: Counters of an integrity record that are foreign traffic when not zero (besides every `refused` table).
FOREIGN_COUNTERS = ("foreign_peers", "peers_refused", "bad_requests", "dropped_queries")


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
    events = _read_events(out / "events.jsonl")
    stop: dict[str, Any] = next((e for e in reversed(events) if e.get("kind") == "stop"), {})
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
    # the flight software's own: every scan a cycle used, every one it waited for in vain, and for each
    # run of it that was killed (a fault) the one it may have had in flight
    starts = sum(1 for e in events if e.get("kind") == "start")
    own = (sum(1 for e in events if e.get("kind") == "cycle" and e.get("scan_frame") is not None)
           + sum(int(e.get("scans_missing") or 0) for e in events if e.get("kind") == "stop")
           + max(0, starts - 1))
    foreign_queries = max(0, int(queries) - own) if queries is not None and stop else 0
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


def _summary(out: Path, opts: SilOptions, wall_s: float, failure: str | None,
             camera: str | None) -> dict[str, Any]:
    try:
        sim = json.loads((out / "sim.json").read_text())
    except (FileNotFoundError, ValueError):
        sim = {}
    events = _read_events(out / "events.jsonl")
    stop: dict[str, Any] = next((e for e in reversed(events) if e.get("kind") == "stop"), {})
    decisions = sum(1 for e in events if e.get("kind") == "event" and e.get("event") == "decision")
    summary: dict[str, Any] = {
        "scenario": sim.get("scenario", Path(opts.scenario).stem),
        "seed": opts.seed,
        "mode": opts.mode,
        "lockstep": opts.lockstep,
        "camera": camera,
        # no run record: the landing never started or never ended, and has no verdict
        "verdict": sim.get("verdict"),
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
        # MAVLink sequence gaps as each end counted them (docs/reliability.md): the vehicle of the flight
        # software's packets, the flight software of the vehicle's (over all its lives)
        "link_quality": {"vehicle": sim.get("link_quality"),
                         "flight_software": _fsw_link_quality(events)},
    }
    return summary


def _fsw_link_quality(events: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The flight software's link figures summed over its lives (each `stop` record has its own)."""
    stops = [e.get("link_quality") for e in events if e.get("kind") == "stop" and e.get("link_quality")]
    if not stops:
        return None
    out: dict[str, Any] = {k: sum(int(s.get(k) or 0) for s in stops) for k in ("received", "lost", "late", "silences")}
    total = out["received"] + out["lost"]
    out["loss_fraction"] = out["lost"] / total if total > 1 else None
    out["lives"] = len(stops)
    return out


# --------------------------------------------------------------------------- replaying a recorded landing


def replay_options(run_dir: Path, out: Path | None = None, *, plots: bool = False, timeout_s: float = 600.0,
                   gcs_url: str | None = None) -> SilOptions:
    """The landing of `run_dir` (a run directory `avgs sil` left) flown again on its recorded scans:
    the same scenario, overrides, seed and mode, lockstep, camera `replay:path=RUN/scans`."""
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    try:
        meta = json.loads((run_dir / "scenario.json").read_text())
        source = str(meta["scenario"]["source"])
        seed, mode = int(meta["seed"]), str(meta["mode"])
        overrides = tuple(str(o) for o in meta.get("overrides") or ())
    except FileNotFoundError:
        raise UsageError(f"{run_dir}: no scenario.json (not a run directory of avgs sil)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"{run_dir}/scenario.json: unreadable ({exc})") from None
    if not meta.get("lockstep", True):
        raise UsageError(f"{run_dir}: flown in real time; only a lockstep landing replays exactly")
    scans = run_dir / "scans"
    from avgs_fsw.camera.recording import list_scans

    if not scans.is_dir() or not list_scans(scans):
        raise UsageError(f"{run_dir}: no recorded scans under scans/ (flown with another camera, or without "
                         "saving scans)")
    camera_spec = f"replay:path={scans.resolve()}"
    return SilOptions(scenario=source, seed=seed, mode=mode, lockstep=True,
                      out=out if out is not None else run_dir.with_name(run_dir.name + "-replay"),
                      gcs_url=gcs_url, overrides=overrides, timeout_s=timeout_s, plots=plots,
                      camera=camera_spec)


def decisions_of(run_dir: Path) -> list[dict[str, Any]]:
    """The decisions of a run directory's events log: vehicle time, text and data of each."""
    return [{"t_us": e.get("t_us"), "text": e.get("text"), "data": e.get("data")}
            for e in _read_events(run_dir / "events.jsonl")
            if e.get("kind") == "event" and e.get("event") == "decision"]


def _touchdown(run_dir: Path) -> dict[str, Any] | None:
    try:
        td = json.loads((run_dir / "sim.json").read_text()).get("touchdown")
    except (OSError, ValueError, AttributeError):
        return None
    return td if isinstance(td, dict) else None


def compare_runs(original: Path, replayed: Path) -> dict[str, Any]:
    """Whether `replayed` took the decisions of `original`, exactly, and touched down where it did."""
    a, b = decisions_of(original), decisions_of(replayed)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), None)
    if first is None and len(a) != len(b):
        first = min(len(a), len(b))
    td_a, td_b = _touchdown(original), _touchdown(replayed)
    difference = None
    if first is not None:
        difference = {"index": first, "original": a[first] if first < len(a) else None,
                      "replayed": b[first] if first < len(b) else None}
    return {"identical": first is None and td_a is not None and td_a == td_b,
            "decisions": len(a), "replayed_decisions": len(b), "first_difference": difference,
            "touchdown": td_a, "replayed_touchdown": td_b}
