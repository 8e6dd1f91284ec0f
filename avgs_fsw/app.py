"""The flight-software program: configuration, link, camera and executive, wired once.

`run_fsw` is what `avgs fsw` calls. Configuration is one TOML file with the
tables `[guidance]`, `[executive]`, `[link]` and `[oracle]` (every key
optional, checked on load), plus `--set table.key=value` overrides from the
command line.

`serve_fsw` is `avgs fsw --serve`: one process for many landings. It opens the
camera once, then reads requests as JSON lines and answers each with one JSON
line (docs/campaigns.md):

    {"op": "run", "id": ID, "config": {TABLE: {...}}, "events": PATH|null, "max_wall_s": S|null,
     "checkpoint": PATH|null}
        -> {"id": ID, "status": "started"} when its link is open, then
           {"id": ID, "status": "done", "summary": {...}, "observed": {...}}
    {"op": "stop"}   ends the landing in progress (it answers "done")
    {"op": "ping"} -> {"status": "pong"};  {"op": "quit"} or end of input: exit

Each run gets a new MAVLink link, a new executive and a fresh guidance state
with that run's configuration (over the command line's), so a run's result
does not depend on what the process flew before. With `checkpoint` the run
writes its guidance state there each cycle and, if the file is there and
recent, resumes from it (a flight software started again mid-descent).
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import queue
import signal
import threading
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from avgs_fsw.camera.registry import open_checked
from avgs_fsw.core.guidance import Commands, GuidanceParams, GuidanceState, altitude_m
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import AvgsError, ParamError
from avgs_fsw.executive import Executive, ExecutiveParams, open_events
from avgs_fsw.link.mavlink import FswLink, FswLinkParams
from avgs_fsw.oracle import HazardOracle, OracleParams
from avgs_fsw.params import from_mapping, merge_mappings, param, parse_overrides

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FswConfig:
    """Everything the flight software is configured with."""

    guidance: GuidanceParams = param(GuidanceParams(), doc="the guidance step")
    executive: ExecutiveParams = param(ExecutiveParams(), doc="the rate group")
    link: FswLinkParams = param(FswLinkParams(), doc="MAVLink identities and rates")
    oracle: OracleParams = param(OracleParams(), doc="a site designator that knows the hazard map "
                                                     "(campaign upper bound; off unless oracle.mask is set)")


def load_config(path: Path | None = None, overrides: Iterable[str] = ()) -> FswConfig:
    """The configuration from a TOML file (or defaults) with `key=value` overrides, checked."""
    data: dict[str, Any] = {}
    where = "config"
    if path is not None:
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParamError(f"{path}: no such configuration file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ParamError(f"{path}: cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParamError(f"{path}: not valid TOML: {exc}") from None
        where = str(path)
    data = merge_mappings(data, parse_overrides(overrides))
    return from_mapping(FswConfig, data, where=where)


def run_fsw(mavlink_url: str, camera_spec: str, config: FswConfig,
            events_path: Path | None = None, signing_key: bytes | None = None,
            max_wall_s: float | None = None, checkpoint: Path | None = None) -> int:
    """Open the link and the camera, run the executive until landed or stopped, close both.

    With `checkpoint`, the guidance state is saved there after every cycle and, if the file is
    there at start and recent, resumed from (a flight software restarted mid-descent).
    """
    # The camera first: the link's heartbeat tells the vehicle the flight software is ready.
    prefetch_imports(config.guidance)
    camera = open_checked(camera_spec)
    try:
        link = FswLink(mavlink_url, params=config.link, signing_key=signing_key)
    except BaseException:
        camera.close()
        raise
    events = open_events(events_path)
    try:
        designator = HazardOracle.from_file(config.oracle) if config.oracle.mask else None
        execu = Executive(link, camera, config.guidance, config.executive, events, designator=designator,
                          checkpoint=checkpoint)

        def _stop(signum: int, frame: object) -> None:
            log.info("signal %d: stopping", signum)
            execu.stop()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        rc = execu.run(max_wall_s=max_wall_s)
        log.info("flight software stopped: %s", execu.summary())
        link.send_power_off()  # the vehicle's router need not wait for more of ours
        return rc
    finally:
        camera.close()
        link.close()
        if events is not None:
            events.close()


# --------------------------------------------------------------------------- serving many runs


def lazy_imports(params: GuidanceParams | None = None) -> tuple[str, ...]:
    """The modules the guidance step imports on first use with these settings (`None`: any settings).

    scipy.ndimage for the shadow and relief scores and the adaptive scan's peak score, scipy.signal
    for the laboratory rating; the defaults (`guided`) and the paper's digital rule need neither.
    """
    if params is None:
        return ("scipy.ndimage", "scipy.signal")
    ndimage = params.spot_score in ("shadow", "relief") or (params.adaptive_scan
                                                           and params.adaptive_fine_score == "peak")
    signal = "lab" in (params.fom, params.fom_low)
    return (*(("scipy.ndimage",) if ndimage else ()), *(("scipy.signal",) if signal else ()))


def prefetch_imports(params: GuidanceParams | None = None) -> threading.Thread | None:
    """Import what the guidance step will import on first use (`lazy_imports`) on a thread of its own.

    A start is not held up by them (a third of a second and more each), and the first
    cycle that needs them finds them loaded, or waits only for what is left. Settings that
    need none of them import nothing (None is returned): a start of `guided` does not pay
    for scipy's half second of CPU while the simulator starts beside it.
    """
    names = lazy_imports(params)
    if not names:
        return None

    def load() -> None:
        for name in names:
            importlib.import_module(name)

    t = threading.Thread(target=load, name="fsw-prefetch", daemon=True)
    t.start()
    return t


@dataclass
class RunObserver:
    """What a campaign wants to know of one landing, gathered cycle by cycle (the executive's hook).

    `pip_alt_m` is the paper's recording altitude: the predicted impact point
    (with what the bias plan in force still adds) at the first cycle at or
    below it.
    """

    pip_alt_m: float = 100.0
    activation: dict[str, Any] | None = None
    first_decision: dict[str, Any] | None = None
    at_pip_alt: dict[str, Any] | None = None
    site_changes: int = 0
    last_site: tuple[float, float] | None = None

    def __call__(self, cycle: int, t_us: int, vehicle: VehicleState | None, cmds: Commands,
                 state: GuidanceState) -> None:
        alt = altitude_m(vehicle) if vehicle is not None else None
        if self.activation is None and cmds.pip_ne_m is not None:
            self.activation = {"t_s": t_us / 1e6, "alt_m": alt, "pip_ne_m": list(cmds.pip_ne_m),
                               "time_to_go_s": cmds.time_to_go_s}
        if self.first_decision is None and state.site_ne_m is not None:
            self.first_decision = {"t_s": t_us / 1e6, "alt_m": alt, "site_ne_m": list(state.site_ne_m),
                                   "pip_ne_m": list(cmds.pip_ne_m) if cmds.pip_ne_m is not None else None}
        if state.site_ne_m is not None and state.site_ne_m != self.last_site:
            if self.last_site is not None:
                self.site_changes += 1
            self.last_site = state.site_ne_m
        if self.at_pip_alt is None and alt is not None and alt <= self.pip_alt_m and cmds.pip_ne_m is not None:
            pred = cmds.predicted_impact_ne_m or cmds.pip_ne_m
            self.at_pip_alt = {"t_s": t_us / 1e6, "alt_m": alt, "pip_ne_m": list(cmds.pip_ne_m),
                               "predicted_impact_ne_m": list(pred),
                               "site_ne_m": list(state.site_ne_m) if state.site_ne_m is not None else None}

    def result(self) -> dict[str, Any]:
        return {"activation": self.activation, "first_decision": self.first_decision,
                "at_pip_alt": self.at_pip_alt, "site_changes": self.site_changes,
                "final_site_ne_m": list(self.last_site) if self.last_site is not None else None}


class _Control:
    """Requests read from a stream on a thread; `stop` and `quit` act at once on the run in progress."""

    def __init__(self, stream: IO[str]) -> None:
        self.queue: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self.current: Executive | None = None
        self.quitting = False
        self._thread = threading.Thread(target=self._read, args=(stream,), name="fsw-control", daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            line = line.strip()
            if not line:
                continue
            try:
                req = json.loads(line)
                if not isinstance(req, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                req = {"op": "invalid", "error": f"not a JSON object: {exc}"}
            if req.get("op") in ("stop", "quit"):
                execu = self.current
                if execu is not None:
                    execu.stop()
                if req.get("op") == "stop":
                    continue
                self.quitting = True
                break
            self.queue.put(req)
        self.queue.put(None)

    def stop_all(self) -> None:
        self.quitting = True
        if self.current is not None:
            self.current.stop()
        self.queue.put(None)

    def next(self) -> dict[str, Any] | None:
        while True:
            try:
                return self.queue.get(timeout=0.2)
            except queue.Empty:
                if self.quitting:
                    return None


def serve_fsw(mavlink_url: str, camera_spec: str, base: Mapping[str, Any] | None = None,
              requests: IO[str] | None = None, replies: IO[str] | None = None,
              signing_key: bytes | None = None) -> int:
    """Fly one landing per `run` request, keeping the process and its camera between them."""
    import sys

    requests = requests if requests is not None else sys.stdin
    replies = replies if replies is not None else sys.stdout
    base_data = dict(base or {})
    from_mapping(FswConfig, base_data, where="config")  # refuse a bad base before opening anything
    lock = threading.Lock()

    def reply(obj: dict[str, Any]) -> None:
        with lock:
            replies.write(json.dumps(obj, separators=(",", ":"), default=str) + "\n")
            replies.flush()

    prefetch_imports()
    camera = open_checked(camera_spec)
    control = _Control(requests)
    oracles: dict[tuple[str, float, float, str], HazardOracle] = {}

    def _stop(signum: int, frame: object) -> None:
        log.info("signal %d: stopping", signum)
        control.stop_all()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        reply({"status": "serving", "pid": os.getpid()})
        while True:
            req = control.next()
            if req is None:
                break
            op = req.get("op")
            if op == "ping":
                reply({"id": req.get("id"), "status": "pong"})
            elif op == "run":
                reply(_serve_one(req, mavlink_url, camera, base_data, signing_key, control, oracles, reply))
            else:
                reply({"id": req.get("id"), "status": "error",
                       "error": req.get("error") or f"unknown op {op!r} (known: run, stop, ping, quit)"})
    finally:
        camera.close()
    return 0


def _serve_one(req: Mapping[str, Any], mavlink_url: str, camera: Any, base: dict[str, Any],
               signing_key: bytes | None, control: _Control,
               oracles: dict[tuple[str, float, float, str], HazardOracle], reply: Any) -> dict[str, Any]:
    rid = req.get("id")
    try:
        extra = req.get("config") or {}
        if not isinstance(extra, Mapping):
            raise ParamError("config: must be an object of tables")
        config = from_mapping(FswConfig, merge_mappings(base, extra), where=f"run {rid}")
        designator: HazardOracle | None = None
        if config.oracle.mask:
            key = (config.oracle.mask, config.oracle.margin_m, config.oracle.reach_fraction, config.oracle.role)
            if key not in oracles:
                oracles.clear()
                oracles[key] = HazardOracle.from_file(config.oracle)
            designator = oracles[key]
            designator.reset()
        link = FswLink(mavlink_url, params=config.link, signing_key=signing_key)
    except (AvgsError, OSError) as exc:
        return {"id": rid, "status": "error", "error": str(exc)}
    events = None
    try:
        events = open_events(Path(req["events"])) if req.get("events") else None
        observer = RunObserver()
        checkpoint = Path(req["checkpoint"]) if req.get("checkpoint") else None
        execu = Executive(link, camera, config.guidance, config.executive, events,
                          designator=designator, on_cycle=observer, checkpoint=checkpoint)
        control.current = execu
        if control.quitting:
            execu.stop()
        reply({"id": rid, "status": "started"})
        max_wall = req.get("max_wall_s")
        execu.run(max_wall_s=float(max_wall) if max_wall is not None else None)
        return {"id": rid, "status": "done", "landed": execu.landed, "summary": execu.summary(),
                "observed": observer.result()}
    except (AvgsError, OSError) as exc:
        return {"id": rid, "status": "error", "error": str(exc)}
    finally:
        control.current = None
        link.close()
        if events is not None:
            events.close()
