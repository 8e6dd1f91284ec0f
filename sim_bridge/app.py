"""The simulator program: the world of a scenario behind a MAVLink vehicle and a Zenoh camera.

`World` holds what a run simulates: the surface and its radiance, the lander,
the gimbal and the camera, each with its own seeded random stream. `run_sim`
puts it behind the links and flies it:

- lockstep: at each cycle boundary the state goes out and the simulator waits
  (routing MAVLink, serving camera queries in its own thread) until the flight
  software's end-of-cycle marker, or a timeout counted as a missed cycle;
  then it applies the newest commands and integrates to the next boundary.
  Deterministic, and as fast as the two programs can go.
- realtime: the same integration paced by the wall clock; commands are
  applied when they arrive and camera queries are answered from a worker
  thread under a lock.

The run record (`--result`) is JSON: the start drawn, the touchdown report,
propellant, cycles, missed cycles, timings and the true trajectory.

`serve_sim` is `avgs sim --serve`: one process for many landings. The camera
server stays up and surfaces stay in memory between runs; each run gets a
new world (its own seeded streams) and a new MAVLink vehicle link on the same
address, so a run's result does not depend on what the process flew before.
Requests are JSON lines on stdin, answers JSON lines on stdout
(docs/campaigns.md):

    {"op": "run", "id": ID, "seed": N, "surface_seed": M|null, "scenario": NAME|FILE|null,
     "overrides": [...]|null, "tlog": PATH|null, "result": PATH|null, "scans": DIR|null,
     "trajectory": true}
        -> {"id": ID, "status": "ready", "setup_s": S} once the link is open (start the
           flight software's run now), then {"id": ID, "status": "done", "record": {...}}
    {"op": "ping"} -> {"status": "pong"};  {"op": "quit"} or end of input: exit
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from avgs_fsw.camera.recording import ScanRecorder
from avgs_fsw.core.rotation import quat_conjugate, quat_to_euler, rotate
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.steering import VEHICLE_BIAS_HOLD_S
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.messages import BiasVelocity, Severity
from sim_bridge.camera.gimbal import GimbalCommand, GimbalState, camera_attitude, step_gimbal
from sim_bridge.camera.params import GimbalParams
from sim_bridge.camera.radiance_map import RadianceMap
from sim_bridge.camera.render import take_scan
from sim_bridge.camera.sensor import normal_table
from sim_bridge.camera_server import CameraServer, CameraServerOptions, info_from_camera_params
from sim_bridge.errors import SimError
from sim_bridge.lander import (
    InitialConditions,
    Lander,
    LanderState,
    TouchdownReport,
    flat_ground,
    initial_state,
    judge_touchdown,
    navigate,
    state_on_contour,
    to_vehicle_state,
)
from sim_bridge.link.mavlink_vehicle import FswCommands, VehicleLink, VehicleLinkParams
from sim_bridge.scenario import Scenario, Start, draw_start
from sim_bridge.surface.cache import cached_radiance, cached_surface
from sim_bridge.surface.model import Surface

log = logging.getLogger(__name__)

_US = 1_000_000

#: Separate random streams of a run, so that adding draws to one never changes another.
STREAMS = ("start", "wind", "navigation", "camera")


def streams(seed: int) -> dict[str, np.random.Generator]:
    """One generator per stream, all from the run seed."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, children, strict=True)}


def exposure_rng(seed: int, t_exposure_us: int) -> np.random.Generator:
    """The camera's noise for the exposure at `t_exposure_us` of the run with `seed`.

    It depends on the run seed and the exposure time only, never on how many
    queries came before: a foreign query cannot use up or shift the noise of
    the flight software's own scans (docs/security.md, lockstep integrity).
    """
    camera = STREAMS.index("camera")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(camera, max(0, int(t_exposure_us)))))


def unguided_offset_ne_m(scenario: Scenario, start: Start) -> tuple[float, float]:
    """Where the unguided lander touches down relative to its start point (flat ground, no wind).

    It depends on the lander, the start's altitude, speed and angles and the time limit only (not on
    where the start is aimed): a process keeps the last few, so the modes of one seed fly it once.
    """
    return _unguided_offset(scenario.lander, dataclasses.replace(start, aim_ne_m=(0.0, 0.0)),
                            float(scenario.run.max_sim_s))


@functools.lru_cache(maxsize=64)
def _unguided_offset(lander: Any, start: Start, max_sim_s: float) -> tuple[float, float]:
    params = dataclasses.replace(lander, wind=dataclasses.replace(
        lander.wind, steady_ne_mps=(0.0, 0.0), gust_sigma_mps=0.0, gust_sigma_vertical_mps=0.0))
    state = _start_state(params, start, (0.0, 0.0), 0.0)
    end = Lander(params, flat_ground(0.0), None, state=state).fly(None, cycle_s=1.0, max_time_s=max_sim_s)
    if end.touchdown is None:
        raise SimError("the nominal descent did not reach the ground: check [initial] and [lander]")
    return (end.touchdown.pos_ned_m[0], end.touchdown.pos_ned_m[1])


def _start_state(params: Any, start: Start, ne: tuple[float, float], ground_m: float) -> LanderState:
    if start.on_contour:
        return state_on_contour(start.alt_m, ne, start.heading_deg, start.flight_path_angle_deg,
                                params=params, ground_height_m=ground_m)
    cond = InitialConditions(alt_m=start.alt_m, speed_mps=start.speed_mps,
                             flight_path_angle_deg=start.flight_path_angle_deg,
                             heading_deg=start.heading_deg, north_m=ne[0], east_m=ne[1])
    return initial_state(params, cond, ground_height_m=ground_m)


@dataclass
class TrajectoryRecorder:
    """True state samples at a fixed rate of vehicle time."""

    rate_hz: float
    rows: list[tuple[float, ...]] = field(default_factory=list)
    _next_t_s: float = 0.0

    COLUMNS = ("t_s", "north_m", "east_m", "alt_m", "vn_mps", "ve_mps", "vd_mps",
               "bias_n_mps", "bias_e_mps", "propellant_kg", "thrust_n")

    def add(self, s: LanderState, ground_m: float, force: bool = False) -> None:
        if not force and s.t_s + 1e-9 < self._next_t_s:
            return
        self._next_t_s = s.t_s + 1.0 / self.rate_hz
        self.rows.append((s.t_s, s.pos_ned_m[0], s.pos_ned_m[1], -s.pos_ned_m[2] - ground_m,
                          *s.vel_ned_mps, *s.bias_applied_ne_mps, s.propellant_kg, s.thrust_n))


def build_scene(scenario: Scenario, surface_seed: int) -> RadianceMap:
    """The surface of `scenario` for `surface_seed` and its radiance under the scenario's sun, ready to render."""
    surface = cached_surface(scenario.surface_preset, scenario.surface_params, surface_seed)
    radiance = cached_radiance(surface, scenario.surface_preset, scenario.surface_params, surface_seed,
                               scenario.sun.sun())
    return RadianceMap.build(surface, radiance)


def _nearest_angles(boresight_body: npt.ArrayLike, now: GimbalState, params: GimbalParams) -> GimbalCommand:
    """Gimbal angles that put the boresight along a body-frame direction, nearest the gimbal's angles now.

    A pitch/yaw gimbal reaches a direction two ways, (pitch, yaw) and
    (-pitch, yaw + 180 deg); near the nadir the two differ by a half turn of yaw.
    The one within the limits that the gimbal reaches soonest (the larger of the
    two axis moves, yaw taken the way the limits allow) is commanded.
    """
    b = np.asarray(boresight_body, dtype=np.float64)
    pitch = math.atan2(math.hypot(b[0], b[1]), b[2])
    yaw = math.atan2(b[1], b[0])
    lo_p, hi_p = math.radians(params.pitch_min_deg), math.radians(params.pitch_max_deg)
    lo_y, hi_y = math.radians(params.yaw_min_deg), math.radians(params.yaw_max_deg)
    best: tuple[float, float, float] | None = None
    for p, y0 in ((pitch, yaw), (-pitch, yaw + math.pi)):
        for y in (y0 - 2 * math.pi, y0, y0 + 2 * math.pi):
            if not (lo_p - 1e-9 <= p <= hi_p + 1e-9 and lo_y - 1e-9 <= y <= hi_y + 1e-9):
                continue
            cost = max(abs(p - now.pitch_rad), abs(y - now.yaw_rad))
            if best is None or cost < best[0]:
                best = (cost, p, y)
    if best is None:  # out of reach either way: the first solution, clipped by the gimbal
        return GimbalCommand(pitch, yaw)
    return GimbalCommand(best[1], best[2])


class World:
    """A scenario's world for one seed: surface, lander, gimbal and camera.

    The surface is built from `surface_seed` (default: the scenario's `surface.seed`, else the
    run seed); `scene` passes one already built for it (what `serve_sim` keeps between runs).
    """

    def __init__(self, scenario: Scenario, seed: int, *, report_pose: bool = False,
                 surface_seed: int | None = None, scene: RadianceMap | None = None) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        if surface_seed is None:  # the scenario's own surface seed, else the run seed
            surface_seed = scenario.surface_seed if scenario.surface_seed is not None else self.seed
        self.surface_seed = int(surface_seed)
        self.rng = streams(self.seed)
        t0 = time.perf_counter()
        if scene is None:
            scene = build_scene(scenario, self.surface_seed)
        normal_table()  # the camera noise's table, built here rather than in the first scan
        self.surface: Surface = scene.surface
        self.scene = scene
        self.setup_s = time.perf_counter() - t0
        self.start = draw_start(scenario.initial, self.surface.center_ne_m, self.rng["start"])
        off = unguided_offset_ne_m(scenario, self.start)
        ne = (self.start.aim_ne_m[0] - off[0], self.start.aim_ne_m[1] - off[1])
        # The ground the lander flies over is the one the camera shows: beyond the grid, mirrored or not.
        self.mirror = scenario.camera.outside == "mirror"
        self.height_at = self.surface.mirrored_height_at if self.mirror else self.surface.height_at
        state = _start_state(scenario.lander, self.start, ne, self.height_at(*ne))
        self.lander = Lander(scenario.lander, self.height_at, self.rng["wind"], state=state)
        self.gimbal = GimbalState()
        self.gimbal_cmd: GimbalCommand | None = None
        self.gimbal_target: tuple[float, float, bool] | None = None  # earth-frame pointing held
        self.frame_counter = 0
        self.report_pose = report_pose
        self.lock = threading.Lock()
        self.trajectory = TrajectoryRecorder(scenario.run.record_rate_hz)
        self._record()

    @property
    def t_us(self) -> int:
        return int(self.lander.state.t_us)

    def _record(self, force: bool = False) -> None:
        s = self.lander.state
        self.trajectory.add(s, self.height_at(s.pos_ned_m[0], s.pos_ned_m[1]), force)

    def camera_q(self, body_q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        return camera_attitude(body_q, self.gimbal, self.scenario.gimbal)

    def vehicle_state(self) -> VehicleState:
        """What navigation reports now (with the scenario's noise), camera attitude included."""
        sol = navigate(self.lander.state, self.scenario.lander, self.height_at,
                       self.scenario.navigation, self.rng["navigation"])
        vs = to_vehicle_state(sol)
        return dataclasses.replace(vs, gimbal_q_wxyz=self.camera_q(vs.att_q_wxyz))

    def point_gimbal(self, pitch_rad: float, yaw_rad: float, yaw_in_earth_frame: bool = True) -> None:
        """Hold the boresight at an earth-frame pitch (down negative, MAVLink) and a yaw.

        The gimbal manager stabilises: the pointing is held in the earth frame (yaw
        from north; from the nose when not `yaw_in_earth_frame`, the vehicle-frame yaw
        of the gimbal protocol), and the gimbal angles that give it are worked out
        again from the body attitude at every integration step, so the camera keeps
        looking where it was told while the lander tilts under it.
        """
        self.gimbal_target = (pitch_rad, yaw_rad, yaw_in_earth_frame)
        self._stabilise_gimbal()

    def _stabilise_gimbal(self) -> None:
        if self.gimbal_target is None:
            return
        pitch_rad, yaw_rad, earth = self.gimbal_target
        if not earth:
            yaw_rad += quat_to_euler(self.lander.state.q_wxyz)[2]
        boresight_ned = np.array([math.cos(pitch_rad) * math.cos(yaw_rad),
                                  math.cos(pitch_rad) * math.sin(yaw_rad), -math.sin(pitch_rad)])
        b = rotate(quat_conjugate(self.lander.state.q_wxyz), boresight_ned)
        self.gimbal_cmd = _nearest_angles(b, self.gimbal, self.scenario.gimbal)

    def advance_to(self, t_s: float, bias_ne_mps: tuple[float, float] | None, step_s: float) -> None:
        """Integrate to `t_s` in steps of at most `step_s`, recording the trajectory.

        Once landed, vehicle time still runs on (the lander stands still), so the
        flight software's cycles go on and it sees the touchdown.
        """
        if self.lander.landed:
            if t_s * _US > self.lander.state.t_us:
                with self.lock:
                    self.lander.state = dataclasses.replace(self.lander.state, t_us=int(round(t_s * _US)))
            return
        while self.lander.state.t_s < t_s - 1e-9 and not self.lander.landed:
            t_next = min(self.lander.state.t_s + step_s, t_s)
            dt = t_next - self.lander.state.t_s
            with self.lock:
                self._stabilise_gimbal()
                self.lander.advance_to(t_next, bias_ne_mps)
                self.gimbal = step_gimbal(self.gimbal, dt, self.gimbal_cmd, self.scenario.gimbal)
            self._record()
        self._record(force=self.lander.landed)

    def render(self, request: ScanRequest) -> Scan:
        """The scan exposed now for `request` (the Zenoh server's render callback)."""
        with self.lock:
            s = self.lander.state
            q = self.camera_q(s.q_wxyz)
            self.frame_counter += 1
            t_us = int(s.t_us)
            scan = take_scan(request, s.pos_ned_m, q, self.scene, self.scenario.camera,
                             exposure_rng(self.seed, t_us), frame_counter=self.frame_counter, t_exposure_us=t_us)
        if not self.report_pose:
            # A real dissector does not know its pose: the flight software takes it from navigation.
            scan = dataclasses.replace(scan, camera_pos_ned_m=None, camera_q_wxyz=None)
        return scan

    def judge(self) -> TouchdownReport:
        return judge_touchdown(self.lander.state, self.surface, self.scenario.touchdown,
                               hazard_params=self.scenario.hazard, mirror=self.mirror)


@dataclass(frozen=True, slots=True)
class SimOptions:
    """How `run_sim` connects and paces the world."""

    mavlink_url: str
    gcs_url: str | None
    zenoh_listen: tuple[str, ...]
    vehicle_id: str = "lander1"
    zenoh_config: str = ""
    """A Zenoh JSON5 config file the camera server reads first (empty: none)."""
    lockstep: bool = True
    tlog_path: Path | None = None
    result_path: Path | None = None
    scans_dir: Path | None = None
    step_s: float = 0.05
    linger_s: float = 0.2
    """After the last cycle: keep routing at most this long (wall) so the last messages reach the ground
    station; over as soon as the flight software has powered off (its HEARTBEAT)."""
    landed_cycles: int = 1
    """Cycles run on the ground after touchdown, so the flight software sees it."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key of the flight-software link (None: unsigned)."""
    gcs_signing_key: bytes | None = None
    """Signing key of the ground-station link (None: unsigned)."""
    gcs_steering: bool = False
    """Take bias setpoints from the ground-station link too (off: only the flight software steers)."""
    gcs_param_set: bool = False
    """Honour PARAM_SET from an unsigned ground-station link (off: only a signing ground station sets parameters)."""


def open_vehicle_link(opts: SimOptions, tlog_path: Path | None, scenario: Scenario | None = None) -> VehicleLink:
    """The vehicle's MAVLink link for one run, with the options' keys and policies (and the scenario's phases)."""
    # lockstep: the flight software gets the state set at the boundaries only (the ground station every slot)
    params = dataclasses.replace(VehicleLinkParams(), gcs_steering=opts.gcs_steering, gcs_param_set=opts.gcs_param_set,
                                 fsw_state_at_boundary=opts.lockstep)
    if scenario is not None:  # the phases the autopilot announces: the contour's final phase, the bias timeout
        params = dataclasses.replace(params, terminal_alt_m=scenario.lander.contour.const_velocity_alt_m,
                                     guided_timeout_s=scenario.run.bias_timeout_s)
    return VehicleLink(opts.mavlink_url, opts.gcs_url, params=params, tlog_path=tlog_path,
                       signing_key=opts.signing_key, gcs_signing_key=opts.gcs_signing_key)


@dataclass
class SimStats:
    cycles: int = 0
    missed_cycles: int = 0
    steering_cycles: int = 0
    wall_time_s: float = 0.0


class _Stop:
    def __init__(self) -> None:
        self.flag = False

    def __call__(self, signum: int, frame: object) -> None:
        self.flag = True


def run_sim(world: World, opts: SimOptions, progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Fly the world behind MAVLink and Zenoh until touchdown (or the time limit); the run record."""
    sc = world.scenario
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    wall0 = time.perf_counter()
    info = info_from_camera_params(sc.camera)
    # scans recorded after each reply, on the recorder's thread
    recorder = ScanRecorder(world.render, opts.scans_dir, info) if opts.scans_dir is not None else None
    render: Callable[[ScanRequest], Scan] = world.render if recorder is None else recorder
    server = CameraServer(render, info, CameraServerOptions(vehicle=opts.vehicle_id, config=opts.zenoh_config,
                                                            listen=opts.zenoh_listen))
    try:
        link = open_vehicle_link(opts, opts.tlog_path, sc)
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    try:
        server.start(threaded=not opts.lockstep)
        record = fly(world, link, server, opts, stop, progress, wall0)
    finally:
        server.close()
        if recorder is not None:
            recorder.close()  # every scan served is written before the run ends
        link.close()
    if opts.result_path is not None:
        _write_json(opts.result_path, record)
    return record


def _write_json(path: Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)


def fly(world: World, link: VehicleLink, server: CameraServer, opts: SimOptions, stop: _Stop,
        progress: Callable[[dict[str, Any]], None] | None = None, wall0: float | None = None) -> dict[str, Any]:
    """One landing over links already open: wait for the flight software, fly to touchdown; the run record.

    `stop.flag` ends the run early; `wall0` is the wall clock the run's wall
    time counts from (default: now).
    """
    sc = world.scenario
    stats = SimStats()
    wall0 = time.perf_counter() if wall0 is None else wall0
    served0, bad0 = server.frames_served, server.bad_requests
    renders0, queued0 = len(server.render_ms), len(server.queue_wait_ms)
    handshake_ms: list[float] = []
    camera0 = server.counts()
    reason = "touchdown"
    # Wait for the flight software to be there (its heartbeat), serving the camera meanwhile.
    deadline = time.monotonic() + sc.run.connect_timeout_s
    first = world.vehicle_state()
    link.publish_state(first, force=True, propellant_fraction=_fuel(world),
                       throttle_fraction=_throttle(world))
    while link.fsw_heartbeat is None and not stop.flag:
        link.pump(0.02)
        server.poll(0.0)
        link.publish_state(dataclasses.replace(first, t_us=world.t_us), force=False)
        if time.monotonic() > deadline:
            raise SimError(f"no heartbeat from the flight software within {sc.run.connect_timeout_s:g} s")
    cycle_us = int(round(sc.run.cycle_s * _US))
    k = world.t_us // cycle_us
    wall_start = time.monotonic()
    t_sim0 = world.lander.state.t_s
    landed_cycles = 0
    outages = _OutageLog(link, world)
    held: BiasVelocity | None = None  # lockstep: the bias in force from the boundary its answer came at
    while not stop.flag:
        t_us = k * cycle_us
        if t_us > world.t_us:
            _integrate(world, link, server, t_us / _US, opts, sc, stop, wall_start, t_sim0, held)
            if stop.flag:
                break
        if world.lander.landed:
            # one more cycle on the ground, so the flight software sees the touchdown
            landed_cycles += 1
            if landed_cycles > opts.landed_cycles:
                break
        link.publish_state(world.vehicle_state(), force=True, propellant_fraction=_fuel(world),
                           throttle_fraction=_throttle(world))
        ok = True
        if opts.lockstep:
            link.forget_gimbal_command()  # the pointing this cycle's answer asks for, if it asks
            t_wait = time.perf_counter()
            ok = link.wait_for_cycle_marker(k, sc.run.lockstep_timeout_s, t_us=t_us,
                                            on_idle=lambda: server.poll(0.0), wake_fds=(server.wake_fileno(),),
                                            resend=link.resend_state, resend_s=sc.run.lockstep_resend_s)
            handshake_ms.append((time.perf_counter() - t_wait) * 1e3)
            server.poll(0.0)
            if not ok:
                stats.missed_cycles += 1
                log.warning("cycle %d: no answer from the flight software in %.1f s",
                            k, sc.run.lockstep_timeout_s)
        stats.cycles += 1
        outages.check()
        _apply_commands(world, link.answer_commands if opts.lockstep and ok else link.commands)
        # In lockstep the commands of a cycle apply from its boundary to the next, and only its own: a copy
        # of an earlier one that arrives late (sent again over a lossy link) is not taken up; a bias lost on
        # the way leaves the one in force (the vehicle's bias hold, until the bias timeout).
        cmd = link.answer_commands.bias_velocity if ok else None
        if cmd is not None and cmd.t_us == t_us:
            held = cmd
        if progress is not None:
            s = world.lander.state
            progress({"t_s": s.t_s, "alt_m": world.lander.alt_agl_m, "cycle": int(k),
                      "propellant_kg": world.lander.propellant_used_kg})
        if world.lander.state.t_s - t_sim0 > sc.run.max_sim_s:
            reason = "time limit"
            break
        k += 1
    if stop.flag:
        reason = "stopped"
    # The landing is over: the vehicle says it is powering off, so the flight software need not wait to
    # answer a cycle again; the last messages are routed to the ground station until the flight software
    # has powered off too (or for `linger_s`).
    link.power_off()
    end = time.monotonic() + opts.linger_s
    while time.monotonic() < end and not stop.flag and not link.fsw_powered_off:
        link.pump(0.05)
        server.poll(0.0)
    report = world.judge() if world.lander.landed else None
    if report is not None:
        link.send_status_text(f"touchdown {report.verdict}: ({report.north_m:.1f}, {report.east_m:.1f}) m")
        link.pump(0.0)
    stats.wall_time_s = time.perf_counter() - wall0
    record = _record(world, report, stats, reason, server, link)
    record["fsw_powered_off"] = link.fsw_powered_off
    record["frames_served"] = server.frames_served - served0
    record["bad_requests"] = server.bad_requests - bad0
    record["integrity"] = _integrity(link, server, camera0)
    record["link_quality"] = {**link.link_quality(), "outages": outages.closed()}
    # what the benchmarks read (docs/performance.md): each cycle's wait for its answer (the scan served
    # meanwhile), each render, and the messages each way
    ls = link.stats
    record["timing"] = {"handshake_ms": [round(v, 3) for v in handshake_ms],
                        "render_ms": [round(v, 3) for v in list(server.render_ms)[renders0:]],
                        "query_wait_ms": [round(v, 3) for v in list(server.queue_wait_ms)[queued0:]],
                        "messages_to_fsw": ls.tx_packets, "messages_from_fsw": ls.rx_packets}
    return record


class _OutageLog:
    """Says when the flight software goes silent for longer than `SILENT_S` (wall) and when it is back.

    On stderr (a warning) and to the ground station (STATUSTEXT), with the
    vehicle time and height; the outages go into the run record.
    """

    SILENT_S = 2.0

    def __init__(self, link: VehicleLink, world: World) -> None:
        self.link = link
        self.world = world
        self.outages: list[dict[str, float | None]] = []
        self._open: dict[str, float | None] | None = None

    def check(self) -> None:
        silent = self.link.fsw_silent_s()
        t_s, alt_m = self.world.lander.state.t_s, self.world.lander.alt_agl_m
        if self._open is None and silent is not None and silent > self.SILENT_S:
            self._open = {"from_t_s": t_s, "alt_m": alt_m, "to_t_s": None, "silent_s": silent}
            log.warning("no packet from the flight software for %.1f s (vehicle time %.1f s, %.0f m): "
                        "the vehicle flies on its last bias, then without", silent, t_s, alt_m)
            self.link.send_status_text(f"flight software silent {silent:.0f} s at {alt_m:.0f} m",
                                       Severity.WARNING)
        elif self._open is not None and silent is not None and silent < self.SILENT_S:
            o = self._open
            o["to_t_s"] = t_s
            o["silent_s"] = None
            self.outages.append(o)
            self._open = None
            log.warning("flight software heard again at vehicle time %.1f s (%.0f m), after %.1f s of vehicle "
                        "time without it", t_s, alt_m, t_s - float(o["from_t_s"] or 0.0))
            self.link.send_status_text(f"flight software back at {alt_m:.0f} m", Severity.NOTICE)

    def closed(self) -> list[dict[str, float | None]]:
        """Every outage, the one still open included (its `to_t_s` None)."""
        return [*self.outages, *([self._open] if self._open is not None else [])]


def _integrity(link: VehicleLink, server: CameraServer, camera0: dict[str, int]) -> dict[str, Any]:
    """What foreign or refused traffic the simulator saw in this run (summary.json's `integrity`)."""
    camera = {k: v - camera0.get(k, 0) for k, v in server.counts().items()}
    return {"vehicle_link": link.integrity(), "camera": camera}


def _integrate(world: World, link: VehicleLink, server: CameraServer, t_end_s: float, opts: SimOptions,
               sc: Scenario, stop: _Stop, wall_start: float, t_sim0: float, held: BiasVelocity | None = None) -> None:
    """Integrate to `t_end_s`, publishing the state at its rate (and pacing to the wall in real time)."""
    period = 1.0 / sc.run.state_rate_hz
    while world.lander.state.t_s < t_end_s - 1e-9 and not stop.flag:
        t_next = min((math.floor(world.lander.state.t_s / period + 1e-9) + 1) * period, t_end_s)
        cmd = held if opts.lockstep else link.commands.bias_velocity
        world.advance_to(t_next, _bias(world, cmd, sc), opts.step_s)
        if not opts.lockstep:
            lag = (world.lander.state.t_s - t_sim0) - (time.monotonic() - wall_start)
            if lag > 0:
                link.pump(lag)
            _apply_commands(world, link.commands)
        if world.lander.state.t_s < t_end_s - 1e-9:
            link.publish_state(world.vehicle_state(), propellant_fraction=_fuel(world),
                               throttle_fraction=_throttle(world))
        link.pump(0.0)
        server.poll(0.0)


def _bias(world: World, cmd: BiasVelocity | None, sc: Scenario) -> tuple[float, float] | None:
    """The bias in force under the last command (the vehicle's bias hold; docs/reliability.md).

    A command with a decay is held as sent for `VEHICLE_BIAS_HOLD_S` (1.25 s,
    part of the interface: the flight software models it), then flown on along
    its decay (the plan goes on if the flight software falls silent), and
    dropped after `bias_flyout_max_s`; one without is held for
    `bias_timeout_s`, then dropped.
    """
    if cmd is None:
        return None
    age_s = (world.t_us - cmd.t_us) / _US
    run = sc.run
    if cmd.decays:
        if age_s > run.bias_flyout_max_s:
            return None
        return cmd.vel_ne_mps if age_s <= VEHICLE_BIAS_HOLD_S else cmd.flown_out(age_s)
    if age_s > run.bias_timeout_s:
        return None
    return cmd.vel_ne_mps


def _apply_commands(world: World, commands: FswCommands) -> None:
    g = commands.gimbal
    if g is not None:
        world.point_gimbal(g.pitch_rad, g.yaw_rad, g.yaw_in_earth_frame)


def _throttle(world: World) -> float:
    """Thrust over the engines' full thrust (VFR_HUD's throttle)."""
    full_n = 3.0 * world.scenario.lander.engine_max_thrust_n
    return world.lander.state.thrust_n / full_n if full_n > 0 else 0.0


def _fuel(world: World) -> float:
    p = world.scenario.lander.propellant_kg
    return world.lander.state.propellant_kg / p if p > 0 else 0.0


def _record(world: World, report: TouchdownReport | None, stats: SimStats, reason: str,
            server: CameraServer, link: VehicleLink) -> dict[str, Any]:
    s = world.lander.state
    sc = world.scenario
    return {
        "scenario": sc.name,
        "seed": world.seed,
        "surface_seed": world.surface_seed,
        "end": reason,
        "start": world.start.to_mapping(),
        "start_state": {"t_s": world.trajectory.rows[0][0] if world.trajectory.rows else 0.0,
                        "north_m": world.trajectory.rows[0][1], "east_m": world.trajectory.rows[0][2],
                        "alt_m": world.trajectory.rows[0][3]},
        "verdict": report.verdict if report is not None else "unsafe",
        "reasons": list(report.reasons) if report is not None else [f"no touchdown ({reason})"],
        "touchdown": report.summary() if report is not None else None,
        "propellant_used_kg": world.lander.propellant_used_kg,
        "cycles": stats.cycles,
        "missed_cycles": stats.missed_cycles,
        "sim_time_s": s.touchdown.t_s if s.touchdown is not None else s.t_s,
        "wall_time_s": stats.wall_time_s,
        "setup_s": world.setup_s,
        "frames_served": server.frames_served,
        "bad_requests": server.bad_requests,
        "surface": {"preset": sc.surface_preset, "seed": world.surface_seed, "shape": list(world.surface.shape),
                    "spacing_m": world.surface.spacing_m, "origin_ne_m": list(world.surface.origin_ne_m)},
        "trajectory": {"columns": list(TrajectoryRecorder.COLUMNS),
                       "rows": [list(r) for r in world.trajectory.rows]},
    }


# --------------------------------------------------------------------------- serving many runs


def _refuse_render(request: ScanRequest) -> Scan:
    raise SimError("no run in progress")


class _SceneCache:
    """The scenes of the last few (scenario, surface seed, sun) kept in memory between runs."""

    def __init__(self, size: int = 2) -> None:
        self.size = size
        self._entries: dict[str, RadianceMap] = {}

    def get(self, scenario: Scenario, surface_seed: int) -> RadianceMap:
        from avgs_fsw.params import to_mapping

        key = json.dumps({"preset": scenario.surface_preset, "params": to_mapping(scenario.surface_params),
                          "seed": int(surface_seed), "sun": to_mapping(scenario.sun)}, sort_keys=True, default=str)
        scene = self._entries.pop(key, None)
        if scene is None:
            scene = build_scene(scenario, surface_seed)
        self._entries[key] = scene
        while len(self._entries) > self.size:
            self._entries.pop(next(iter(self._entries)))
        return scene


def serve_sim(scenario_source: str, overrides: list[str], opts: SimOptions, *, report_pose: bool = False,
              requests: Any = None, replies: Any = None) -> int:
    """Fly one landing per `run` request (JSON lines in, JSON lines out), keeping the process between them."""
    import sys

    from avgs_fsw.errors import AvgsError
    from avgs_fsw.params import parse_overrides
    from sim_bridge.scenario import load_scenario

    requests = requests if requests is not None else sys.stdin
    replies = replies if replies is not None else sys.stdout

    def reply(obj: dict[str, Any]) -> None:
        replies.write(json.dumps(obj, separators=(",", ":"), default=str) + "\n")
        replies.flush()

    scenarios: dict[str, Scenario] = {}

    def scenario_for(source: str, ov: list[str]) -> Scenario:
        key = json.dumps([source, ov])
        if key not in scenarios:
            scenarios[key] = load_scenario(source, parse_overrides(ov))
        return scenarios[key]

    default = scenario_for(scenario_source, list(overrides))
    info = info_from_camera_params(default.camera)
    scenes = _SceneCache()
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    server = CameraServer(_refuse_render, info, CameraServerOptions(vehicle=opts.vehicle_id, config=opts.zenoh_config,
                                                                    listen=opts.zenoh_listen))
    server.start(threaded=False)
    try:
        reply({"status": "serving", "pid": os.getpid()})
        for line in requests:
            if stop.flag:
                break
            line = line.strip()
            if not line:
                continue
            try:
                req = json.loads(line)
                if not isinstance(req, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                reply({"status": "error", "error": f"not a JSON object: {exc}"})
                continue
            op = req.get("op")
            if op == "quit":
                break
            if op == "ping":
                reply({"id": req.get("id"), "status": "pong"})
                continue
            if op != "run":
                reply({"id": req.get("id"), "status": "error", "error": f"unknown op {op!r} (known: run, ping, quit)"})
                continue
            try:
                reply(_serve_one(req, scenario_for, scenes, server, info, opts, stop, report_pose,
                                 (scenario_source, list(overrides)), reply))
            except (AvgsError, OSError, ValueError, KeyError, TypeError) as exc:
                reply({"id": req.get("id"), "status": "error", "error": f"{type(exc).__name__}: {exc}"})
    finally:
        server.close()
    return 0


def _serve_one(req: dict[str, Any], scenario_for: Callable[[str, list[str]], Scenario], scenes: _SceneCache,
               server: CameraServer, info: Any, opts: SimOptions, stop: _Stop, report_pose: bool,
               defaults: tuple[str, list[str]], reply: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """One run of `serve_sim`: the world, a fresh vehicle link, the landing; the answer to send."""
    rid = req.get("id")
    wall0 = time.perf_counter()
    source = req.get("scenario") or defaults[0]
    ov = req.get("overrides")
    scenario = scenario_for(str(source), list(defaults[1] if ov is None else ov))
    if info_from_camera_params(scenario.camera) != info:
        return {"id": rid, "status": "error",
                "error": "this run's camera differs from the one served: start a new simulator for it"}
    seed = int(req["seed"])
    if seed < 0:
        return {"id": rid, "status": "error", "error": f"seed {seed}: must be non-negative"}
    surface_seed = req.get("surface_seed")
    surface_seed = seed if surface_seed is None else int(surface_seed)
    scene = scenes.get(scenario, surface_seed)
    world = World(scenario, seed, report_pose=report_pose, surface_seed=surface_seed, scene=scene)
    # queries left over from an earlier run are answered with an error, never rendered
    server.render = _refuse_render
    server.poll(0.0)
    recorder = (ScanRecorder(world.render, Path(req["scans"]), info_from_camera_params(scenario.camera))
                if req.get("scans") else None)
    render: Callable[[ScanRequest], Scan] = world.render if recorder is None else recorder
    tlog = Path(req["tlog"]) if req.get("tlog") else None
    run_opts = dataclasses.replace(opts, tlog_path=tlog, result_path=None, scans_dir=None)
    try:
        link = open_vehicle_link(opts, tlog, scenario)
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    try:
        server.render = render
        reply({"id": rid, "status": "ready", "setup_s": time.perf_counter() - wall0})
        record = fly(world, link, server, run_opts, stop, None, wall0)
    finally:
        server.render = _refuse_render
        if recorder is not None:
            recorder.close()  # every scan of the run written before it is answered "done"
        link.close()
    record["setup_s"] = world.setup_s
    if req.get("result"):
        _write_json(Path(req["result"]), record)
    if not req.get("trajectory", True):
        record.pop("trajectory", None)
    return {"id": rid, "status": "done", "record": record}
