"""The executive: the flight software's 1 Hz rate group around the pure guidance step.

It owns time. A cycle starts when vehicle time (the position message's time)
crosses the next cycle boundary. Each cycle:

1. take the scan answering the request placed last cycle (the camera exposes
   it now, at the boundary);
2. run `guidance.step` with the vehicle state and that scan;
3. send what the step commands (bias, landing target, gimbal), the scores and
   the decisions (STATUSTEXT), then the end-of-cycle marker.

In lockstep the simulator waits at the boundary for that marker, so the scan
is exposed at the boundary time and the run is deterministic; in real time
the same code runs against the wall-paced vehicle. A cycle that starts late
by one period or more is an overrun: reported, counted, never caught up by
replaying old cycles. If no vehicle message arrives for `link_timeout_s` of
wall time the executive says so and steps the guidance with no state (it
falls back: no steering on stale data). If the position stops while other
vehicle messages carry the clock on, the cycle at the boundary still runs, on
the old state, and the guidance falls back for the same reason. Frames the
camera driver refuses are counted and reported as `scan_rejected` events.

Two optional hooks: a `designator` (avgs_fsw.oracle) that designates the site
from outside the camera, passed to the step as `designated_site_ne_m`; and
`on_cycle`, called after every cycle with its state and commands (what a
campaign records: the PIP at 100 m, the first decision, the site changes).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import IO, Any, Protocol

from avgs_fsw.camera.driver import CameraDriver, ScanRequestError
from avgs_fsw.core.guidance import (
    Commands,
    Event,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    camera_pose,
    initial_state,
    place_for_exposure,
    step,
)
from avgs_fsw.core.navfilter import PositionFilter
from avgs_fsw.core.scan import SCAN_FORMAT_VERSION, Scan, ScanRequest
from avgs_fsw.core.snapshot import SnapshotError, from_plain, to_plain
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.mavlink import FswLink
from avgs_fsw.link.messages import (
    BiasVelocity,
    CycleMarker,
    GimbalPitchYaw,
    LandingTarget,
    Scores,
    Severity,
)
from avgs_fsw.link.modes import avgs_mode
from avgs_fsw.link.param_table import guidance_param_table
from avgs_fsw.params import param

log = logging.getLogger(__name__)

_US = 1_000_000


@dataclass(frozen=True, slots=True)
class ExecutiveParams:
    """Timing of the rate group and of its supervision."""

    cycle_s: float = param(1.0, unit="s", min=0.05, max=10.0, doc="guidance cycle period (vehicle time)")
    scan_timeout_s: float = param(0.5, unit="s", min=0.001, max=10.0,
                                  doc="how long a cycle waits for the camera (wall time)")
    link_timeout_s: float = param(3.0, unit="s", min=0.1, max=600.0,
                                  doc="no vehicle message for this long (wall time): link lost")
    poll_s: float = param(0.005, unit="s", min=0.0, max=1.0, doc="longest wait for link traffic")
    exit_when_landed: bool = param(True, doc="stop after the cycle that sees touchdown")
    stale_grace_s: float = param(0.5, unit="s", min=0.0, max=10.0,
                                 doc="vehicle time past a boundary without a position for it: wait this "
                                     "long (wall time) for the position before the cycle runs on the old "
                                     "state (the rest of the state set may arrive first, and a vehicle that "
                                     "awaits the answer sends the set again)")
    set_grace_s: float = param(0.3, unit="s", min=0.0, max=10.0,
                               doc="a position for a boundary whose state set came incomplete (a part lost on the "
                                   "way): wait this long (wall time) for the set again before the cycle runs on "
                                   "the parts there are")
    max_reanswers: int = param(20, min=0, max=1000,
                               doc="most times a cycle's answer is sent again for a vehicle that re-sends its "
                                   "boundary state (the answer was lost)")
    vehicle_timeout_s: float = param(0.0, unit="s", min=0.0, max=1.0e6,
                                     doc="no vehicle message for this long (wall time): give up and exit with "
                                         "status 4 (0: keep waiting, as a hardware bench may want)")
    resume_max_age_s: float = param(30.0, unit="s", min=0.0, max=3600.0,
                                    doc="a checkpoint at most this much vehicle time older than the first "
                                        "vehicle state is resumed from (a restart mid-descent); older ones "
                                        "are ignored")


VEHICLE_GONE = 4
"""Exit status of the flight software that gave up waiting for its vehicle (`vehicle_timeout_s`)."""
CHECKPOINT_VERSION = 2


class SiteDesignator(Protocol):
    """Something that designates the landing site from outside the camera (see avgs_fsw.oracle)."""

    def designate(self, pip_ne_m: tuple[float, float] | None, time_to_go_s: float | None,
                  contour: Any, limits: Any) -> tuple[float, float] | None: ...


CycleHook = Callable[[int, int, VehicleState | None, Commands, GuidanceState], None]
"""Called after each cycle's step: (cycle, t_us, vehicle state, commands, guidance state)."""


@dataclass
class CycleRecord:
    """What one cycle did, for the events log and the statistics."""

    cycle: int
    t_us: int
    mode: str
    overrun_cycles: int
    scan_frame: int | None
    step_ms: float
    latency_ms: float | None
    """Scan received to last command sent (wall), when a scan came in this cycle."""
    state_age_ms: float | None = None
    """The cycle's boundary minus the time of the oldest part of the state it used (None: no state)."""
    link_lost: int = 0
    """Vehicle packets lost on the link so far (sequence gaps)."""


@dataclass
class ExecutiveStats:
    cycles: int = 0
    overruns: int = 0
    missed_cycles: int = 0
    scans: int = 0
    scans_missing: int = 0
    link_losses: int = 0
    frames_refused: int = 0
    stale_cycles: int = 0
    incomplete_sets: int = 0
    """Cycles run on a state set with a part older than the position (the rest never came within set_grace_s)."""
    reanswers: int = 0
    """Answers sent again to a vehicle that re-sent the boundary state."""
    latencies_ms: list[float] = field(default_factory=list)


class Executive:
    """Runs guidance on vehicle time over a link and a camera driver."""

    def __init__(self, link: FswLink, camera: CameraDriver, guidance: GuidanceParams,
                 params: ExecutiveParams | None = None, events: IO[str] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic,
                 designator: SiteDesignator | None = None, on_cycle: CycleHook | None = None,
                 checkpoint: Path | None = None) -> None:
        self.link = link
        self.checkpoint = checkpoint
        self._resume = _read_checkpoint(checkpoint) if checkpoint is not None else None
        self._vehicle_gone = False
        self.designator = designator
        # a designator that judges footprints instead (avgs_fsw.oracle in its judge role) tells the step so
        self._judge = getattr(designator, "footprint_judge", None)
        self.on_cycle = on_cycle
        self._last_pip: tuple[float, float] | None = None
        self._last_t_go_s: float | None = None
        self.camera = camera
        self.guidance = guidance
        self.params = params or ExecutiveParams()
        self.events = events
        self.stats = ExecutiveStats()
        self.state: GuidanceState = initial_state()
        self._clock = wall_clock
        self._cycle_us = int(round(self.params.cycle_s * _US))
        self._next_us: int | None = None
        self._outstanding: ScanRequest | None = None
        self._last_rx_s = wall_clock()
        self._rx_seen = 0
        self._link_lost = False
        self._link_was_lost = False
        self._stop = False
        self._refused_seen = _refused_frames(camera)
        self._rejections0 = _rejections(camera)
        self._stale_seen_s: float | None = None
        if guidance.nav_filter_tau_s > 0.0:
            link.position_filter = PositionFilter(guidance.nav_filter_tau_s)
            link.want_every_state = True  # the filter needs every fix, not only the boundaries'
        self._incomplete_since: tuple[int, float] | None = None
        self._repeats_seen = link.position_repeats
        self._gimbal_heard = False
        self._fixed_camera: tuple[GuidanceParams, GuidanceParams] | None = None
        self._answer: tuple[int, int, Commands] | None = None
        self._reanswered = 0
        # The guidance parameters are served over MAVLink; accepted sets apply from the next cycle.
        self._param_table = guidance_param_table(guidance)
        link.serve_params(self._param_table)

    # -- the loop ---------------------------------------------------------------

    def stop(self) -> None:
        """Ask the loop to return after the current iteration."""
        self._stop = True

    @property
    def landed(self) -> bool:
        return self.state.mode is Mode.LANDED

    def run(self, max_wall_s: float | None = None) -> int:
        """Run until stopped, landed (if so configured) or `max_wall_s` elapses; 0 on a clean exit."""
        start = self._clock()
        self._write({"kind": "start", "cycle_s": self.params.cycle_s,
                     "guidance": {"fom": self.guidance.fom, "rule": self.guidance.rule,
                                  "steer": self.guidance.steer,
                                  "hysteresis_margin": self.guidance.hysteresis_margin}})
        while not self._stop:
            self.spin_once()
            if self.landed and self.params.exit_when_landed:
                self._linger()
                break
            if self._vehicle_gone:
                break
            if max_wall_s is not None and self._clock() - start > max_wall_s:
                log.warning("stopping: %.1f s of wall time elapsed", max_wall_s)
                break
        self._write({"kind": "stop", **self.summary()})
        return VEHICLE_GONE if self._vehicle_gone else 0

    def _linger(self, quiet_s: float = 0.3) -> None:
        """After the landed cycle: answer it again while the vehicle re-sends it (its answer was lost), then go.

        The wait ends early when the vehicle says it is powering off (its HEARTBEAT's MAV_STATE_POWEROFF,
        sent once it has its last answer): nothing will be sent again.
        """
        end = self._clock() + quiet_s
        while self._clock() < end and not self._stop and not self.link.vehicle_powered_off:
            self.link.poll(0.05)
            if self.link.position_repeats != self._repeats_seen:
                self._repeats_seen = self.link.position_repeats
                state = self.link.latest_state()
                if state is not None:
                    self._answer_again(state.t_us)
                end = self._clock() + quiet_s

    def spin_once(self) -> None:
        """Read the link once and run a cycle if vehicle time has crossed a boundary."""
        # a lost link is waited for without spinning: longer polls, still woken by the first datagram
        self.link.poll(max(self.params.poll_s, 0.1) if self._link_lost else self.params.poll_s)
        rx = self.link.stats.rx_packets
        now_s = self._clock()
        if rx != self._rx_seen:
            self._rx_seen = rx
            self._last_rx_s = now_s
            if self._link_lost:
                self._link_lost = False
                self._say(Event(self.link.vehicle_time_us or 0, "link", "vehicle link back"))
        silent_s = now_s - self._last_rx_s
        timeout = self.params.vehicle_timeout_s
        if timeout > 0 and silent_s > timeout:
            log.error("no vehicle for %.1f s (vehicle_timeout_s): giving up", silent_s)
            self._say(Event(self.link.vehicle_time_us or 0, "link", f"no vehicle for {silent_s:.1f} s: giving up"),
                      severity=Severity.ERROR)
            self._vehicle_gone = True
            return
        state = self.link.latest_state()
        if state is None:
            if not self._link_lost and silent_s > self.params.link_timeout_s:
                self._lose_link(silent_s)  # never heard, or gone before a whole state came
            return
        if self._resume is not None:
            self._resume_from(state)
        t_us = state.t_us
        clock_us = self.link.vehicle_time_us
        clock_us = t_us if clock_us is None else max(clock_us, t_us)
        if self._next_us is not None and clock_us < self._next_us - 2 * self._cycle_us:
            # the link follows a vehicle clock that went back (a reboot): so do the boundaries. The
            # vehicle's clock, not the position's time: a position that stopped is stale, not a reboot.
            self._say(Event(t_us, "link", f"vehicle clock went back to {clock_us / _US:.3f} s: cycles follow it"),
                      severity=Severity.WARNING)
            self._next_us = None
        if self._next_us is None:
            self._next_us = -(-t_us // self._cycle_us) * self._cycle_us
        if self.link.position_repeats != self._repeats_seen:
            self._repeats_seen = self.link.position_repeats
            self._answer_again(t_us)
        if t_us >= self._next_us and not self.link.state_complete():
            # a part of the boundary's set was lost: a vehicle awaiting the answer sends the set again
            if self._incomplete_since is None or self._incomplete_since[0] != t_us:
                self._incomplete_since = (t_us, now_s)
            if now_s - self._incomplete_since[1] < self.params.set_grace_s:
                return
            self.stats.incomplete_sets += 1
        if t_us >= self._next_us:
            self._incomplete_since = None
            behind = (t_us - self._next_us) // self._cycle_us
            boundary = self._next_us + behind * self._cycle_us
            self._cycle(boundary, int(behind))
            self._next_us = boundary + self._cycle_us
            self._stale_seen_s = None
        elif (stale := self._stale_boundary(t_us, now_s)) is not None:
            # The position stopped while the vehicle's clock runs on: the cycle still runs, on the old
            # state, so that the guidance falls back (no steering on stale data) and says so.
            self.stats.stale_cycles += 1
            self._cycle(stale, int((stale - self._next_us) // self._cycle_us))
            self._next_us = stale + self._cycle_us
        elif not self._link_lost and now_s - self._last_rx_s > self.params.link_timeout_s:
            self._lose_link(now_s - self._last_rx_s)

    def _answer_again(self, t_us: int) -> None:
        """The last cycle's commands and marker again, if the vehicle re-sent that cycle's boundary state."""
        answer = self._answer
        if answer is None or answer[1] != t_us or self._reanswered >= self.params.max_reanswers:
            return
        self._reanswered += 1
        self.stats.reanswers += 1
        k, t_answer, cmds = answer
        self._send(k, t_answer, cmds, scores=False)
        self.link.send_cycle_marker(CycleMarker(cycle=k, t_us=t_answer))

    def _stale_boundary(self, state_t_us: int, now_s: float) -> int | None:
        """The newest boundary the vehicle's clock has passed, if the state there is older than the timeout.

        Only once no position for it came within `stale_grace_s` (wall) of seeing the clock pass it.
        """
        vt = self.link.vehicle_time_us
        if vt is None or self._next_us is None:
            return None
        boundary = vt // self._cycle_us * self._cycle_us
        if boundary < self._next_us or boundary - state_t_us <= self.guidance.state_timeout_s * _US:
            self._stale_seen_s = None
            return None
        if self._stale_seen_s is None:
            self._stale_seen_s = now_s
        if now_s - self._stale_seen_s < self.params.stale_grace_s:
            return None
        self._stale_seen_s = None
        return int(boundary)

    # -- one cycle --------------------------------------------------------------

    def _cycle_params(self, t_us: int, vehicle: VehicleState | None) -> GuidanceParams:
        """The guidance settings for this cycle: `point_gimbal` only once the vehicle has reported a gimbal.

        A vehicle whose state never carried a gimbal attitude has a body-fixed camera, as far as the
        flight software can tell: pointing commands would go nowhere and the scans would be mapped for a
        pointing the camera never took. Until a gimbal is heard its scans are placed electronically
        (`point_gimbal` off), and that is said once. Once heard, a gimbal stays pointed.
        """
        g = self.guidance
        if vehicle is not None and vehicle.gimbal_q_wxyz is not None:
            self._gimbal_heard = True
        if not g.point_gimbal or self._gimbal_heard or vehicle is None:
            return g
        if self._fixed_camera is None or self._fixed_camera[0] is not g:
            if self._fixed_camera is None:
                self._say(Event(t_us, "gimbal", "no gimbal attitude from the vehicle: the camera is flown as "
                                                "body-fixed, scans placed electronically", {}),
                          severity=Severity.WARNING)
            self._fixed_camera = (g, dc_replace(g, point_gimbal=False))
        return self._fixed_camera[1]

    def _cycle(self, t_us: int, overrun_cycles: int) -> None:
        k = t_us // self._cycle_us
        if overrun_cycles:
            self.stats.overruns += 1
            self.stats.missed_cycles += overrun_cycles
            self._say(Event(t_us, "overrun", f"cycle {k} started {overrun_cycles} period(s) late",
                            {"missed": overrun_cycles}), severity=Severity.WARNING)
        self._take_param_changes(t_us, int(k))
        scan: Scan | None = None
        t_scan: float | None = None
        if self._outstanding is None and self.state.outstanding is not None and self._link_was_lost:
            self._outstanding = self.state.outstanding  # back from a lost link: the request still wanted
        self._link_was_lost = False
        latest = self.link.latest_state()
        guidance = self._cycle_params(t_us, latest)
        if self._outstanding is not None:
            # Place the scan again for the pose the camera has at this instant (its exposure).
            self.state, request, placed = place_for_exposure(self.state, latest, t_us, guidance)
            for ev in placed:
                self._say(ev)
            self._outstanding = request
        if self._outstanding is not None:
            try:
                scan = self.camera.scan(self._outstanding, self.params.scan_timeout_s)
            except ScanRequestError as exc:  # the device can never serve it (e.g. several rasters on a camera
                scan = None                  # that reads one): a missing scan, said, and guidance falls back
                self._say(Event(t_us, "scan_rejected", f"camera cannot take request "
                                                       f"{self._outstanding.request_id}: {exc}",
                                {"request_id": self._outstanding.request_id, "by": "driver"}),
                          severity=Severity.WARNING)
            t_scan = time.perf_counter()
            if scan is None:
                self.stats.scans_missing += 1
            else:
                self.stats.scans += 1
            self._note_refusals(t_us, self._outstanding)
        t0 = time.perf_counter()
        vehicle = self.link.latest_state()
        oldest_us = self.link.state_oldest_t_us()
        if vehicle is not None and oldest_us is not None and oldest_us < vehicle.t_us:
            vehicle = dc_replace(vehicle, oldest_part_t_us=oldest_us)  # a part kept from an earlier set: as old
        if scan is not None and vehicle is not None:
            scan = pose_at_exposure(scan, vehicle, guidance)
        designated = None
        if self.designator is not None:
            designated = self.designator.designate(self._last_pip, self._last_t_go_s, guidance.contour,
                                                   guidance.steering)
        self.state, cmds, events = step(self.state, GuidanceInputs(t_us, vehicle, scan, designated, self._judge),
                                        guidance)
        self.link.set_guidance_mode(avgs_mode(self.state.mode))
        if cmds.pip_ne_m is not None:
            self._last_pip, self._last_t_go_s = cmds.pip_ne_m, cmds.time_to_go_s
        step_ms = (time.perf_counter() - t0) * 1e3
        self._outstanding = cmds.scan_request
        # what the vehicle re-sent while this cycle ran asked for this answer, not for it again
        self.link.poll(0.0)
        self._repeats_seen = self.link.position_repeats
        self._send(k, t_us, cmds)
        latency_ms = (time.perf_counter() - t_scan) * 1e3 if (t_scan is not None and scan) else None
        if latency_ms is not None:
            self.stats.latencies_ms.append(latency_ms)
        for ev in events:
            self._say(ev)
        self.link.send_refusals()
        self.link.send_link_quality()
        self.link.send_cycle_marker(CycleMarker(cycle=int(k), t_us=int(t_us)))
        self._answer, self._reanswered = (int(k), int(t_us), cmds), 0
        self.stats.cycles += 1
        state_age_ms = (t_us - oldest_us) / 1e3 if vehicle is not None and oldest_us is not None else None
        rec = CycleRecord(int(k), int(t_us), self.state.mode.name.lower(), overrun_cycles,
                          int(scan.frame_counter) if scan is not None else None, step_ms, latency_ms,
                          state_age_ms, int(self.link.link_quality()["lost"]))
        self._write({"kind": "cycle", **asdict(rec), "commands": _commands_json(cmds)})
        self._save_checkpoint(int(k), int(t_us))
        if self.on_cycle is not None:
            self.on_cycle(int(k), int(t_us), vehicle, cmds, self.state)

    def _take_param_changes(self, t_us: int, k: int) -> None:
        """Use the parameters ground stations set since the last cycle (a new frozen object), and say so."""
        changes = self._param_table.take_changes()
        if not changes:
            return
        self.guidance = self._param_table.params
        for c in changes:
            unit = f" {c.unit}" if c.unit not in ("", "1") else ""
            self._say(Event(t_us, "param", f"parameter {c.name} = {c.new}{unit} (was {c.old}{unit}) from cycle {k}",
                            {"name": c.name, "key": c.key, "old": c.old, "new": c.new}))

    def _send(self, k: int, t_us: int, cmds: Commands, *, scores: bool = True) -> None:
        if cmds.bias_vel_ne_mps is not None:
            self.link.send_bias_velocity(BiasVelocity(t_us=t_us, vel_ne_mps=cmds.bias_vel_ne_mps,
                                                      decay_ne_mps2=cmds.bias_decay_ne_mps2 or (0.0, 0.0)))
        if cmds.landing_target_ne_m is not None:
            z = cmds.ground_z_ned_m if cmds.ground_z_ned_m is not None else 0.0
            n, e = cmds.landing_target_ne_m
            self.link.send_landing_target(LandingTarget(t_us=t_us, pos_ned_m=(n, e, z)))
        if cmds.gimbal_pitch_yaw_deg is not None:
            pitch, yaw = cmds.gimbal_pitch_yaw_deg
            self.link.send_gimbal_pitch_yaw(GimbalPitchYaw(math.radians(pitch), math.radians(yaw)))
        if cmds.foms is not None and scores:
            flat = tuple(float(v) for row in cmds.foms for v in row)
            grid = (len(cmds.foms), len(cmds.foms[0]) if cmds.foms else 0)
            self.link.send_scores(Scores(t_us=t_us, cycle=int(k), grid=grid, fom=flat,
                                         choice=cmds.chosen_index))

    def _note_refusals(self, t_us: int, request: ScanRequest) -> None:
        """Count and report the frames the camera driver refused (bad version, size, ...) for `request`."""
        refused = _refused_frames(self.camera)
        new, self._refused_seen = refused - self._refused_seen, refused
        if new <= 0:
            return
        self.stats.frames_refused += new
        why = getattr(getattr(self.camera, "counters", None), "last_rejection", None) or "no reason given"
        self._say(Event(t_us, "scan_rejected", f"camera refused {new} frame(s) for request "
                                               f"{request.request_id}: {why}",
                        {"request_id": request.request_id, "frames": new, "by": "camera"}))

    def _resume_from(self, state: VehicleState) -> None:
        """At the first vehicle state: take up the checkpointed guidance if it is recent enough, else start anew."""
        saved, self._resume = self._resume, None
        assert saved is not None
        t_saved, guidance_state = saved
        age_s = (state.t_us - t_saved) / _US
        if not 0.0 <= age_s <= self.params.resume_max_age_s or guidance_state.mode is Mode.LANDED:
            self._say(Event(state.t_us, "resume", f"checkpoint {age_s:+.1f} s old not resumed: guidance starts anew"))
            return
        self.state = guidance_state
        self._outstanding = guidance_state.outstanding
        self._say(Event(state.t_us, "resume", f"resumed {guidance_state.mode.name} from the checkpoint "
                                              f"{age_s:.1f} s old (site {guidance_state.site_ne_m})",
                        {"age_s": age_s, "mode": guidance_state.mode.value}), severity=Severity.NOTICE)

    def _save_checkpoint(self, k: int, t_us: int) -> None:
        """The guidance state after cycle k, so a flight software started again resumes it (atomic rename)."""
        if self.checkpoint is None:
            return
        data = {"version": CHECKPOINT_VERSION, "cycle": k, "t_us": t_us, "state": to_plain(self.state)}
        tmp = self.checkpoint.with_name(f".{self.checkpoint.name}.tmp")
        try:
            tmp.write_text(json.dumps(data, separators=(",", ":")))
            os.replace(tmp, self.checkpoint)
        except OSError as exc:
            log.warning("checkpoint %s not written: %s", self.checkpoint, exc)

    def _lose_link(self, silent_s: float) -> None:
        self._link_lost = True
        self._link_was_lost = True
        self.stats.link_losses += 1
        log.warning("vehicle link lost: silent for %.1f s%s", silent_s,
                    f" (giving up after {self.params.vehicle_timeout_s:g} s)" if self.params.vehicle_timeout_s
                    else " (waiting for it)")
        t_us = self.link.vehicle_time_us or 0
        self._say(Event(t_us, "link", f"vehicle link lost: silent for {silent_s:.1f} s"),
                  severity=Severity.WARNING)
        # Step with no vehicle state: the guidance falls back and commands no steering on old data.
        self.state, cmds, events = step(self.state, GuidanceInputs(t_us, None, None), self.guidance)
        self.link.set_guidance_mode(avgs_mode(self.state.mode))
        # no scan is taken while the link is gone; the guidance's own request (if any) is taken up again at
        # the first cycle with the vehicle back, so that cycle can decide instead of timing the request out
        self._outstanding = None
        self._send(t_us // self._cycle_us, t_us, cmds)
        for ev in events:
            self._say(ev, severity=Severity.WARNING)

    # -- reporting --------------------------------------------------------------

    def _say(self, ev: Event, severity: Severity = Severity.INFO) -> None:
        if ev.kind in ("fallback", "scan_rejected", "link", "overrun"):
            severity = Severity.WARNING
        if ev.kind != "request":
            self.link.send_status_text(f"AVGS {ev.text}", severity)
        log.info("%s: %s", ev.kind, ev.text)
        self._write({"kind": "event", "t_us": ev.t_us, "event": ev.kind, "text": ev.text,
                     "data": _jsonable(dict(ev.data))})

    def _write(self, obj: dict[str, Any]) -> None:
        if self.events is None:
            return
        self.events.write(json.dumps(obj, separators=(",", ":")) + "\n")
        self.events.flush()

    def summary(self) -> dict[str, Any]:
        s = self.state
        return {
            "cycles": self.stats.cycles, "overruns": self.stats.overruns,
            "missed_cycles": self.stats.missed_cycles, "scans": self.stats.scans,
            "scans_missing": self.stats.scans_missing, "link_losses": self.stats.link_losses,
            "frames_refused": self.stats.frames_refused, "stale_cycles": self.stats.stale_cycles,
            "incomplete_sets": self.stats.incomplete_sets, "reanswers": self.stats.reanswers,
            "link_quality": self.link.link_quality(),
            "mode": s.mode.name.lower(), "decisions": s.decisions, "scans_rejected": s.scans_rejected,
            "fallbacks": s.fallbacks,
            "integrity": self.integrity(),
        }

    def integrity(self) -> dict[str, Any]:
        """What the flight software refused in this run: the vehicle link's refusals and the camera's."""
        now = _rejections(self.camera)
        camera = {k: n - self._rejections0.get(k, 0) for k, n in now.items() if n - self._rejections0.get(k, 0)}
        return {"link": self.link.integrity(), "camera_refused": camera}


def pose_at_exposure(scan: Scan, vehicle: VehicleState, guidance: GuidanceParams,
                     max_gap_s: float = 0.5) -> Scan:
    """The scan with the camera pose at its exposure, from navigation, if the camera did not give one.

    The navigation state nearest the exposure is moved on (or back) along its
    velocity to the exposure time; a state further than `max_gap_s` from it is
    not used (the guidance then falls back on the pose it placed the scan with).
    """
    if scan.camera_pos_ned_m is not None and scan.camera_q_wxyz is not None:
        return scan
    dt = (scan.t_exposure_us - vehicle.t_us) / _US
    if abs(dt) > max_gap_s:
        return scan
    pose = camera_pose(vehicle, guidance)
    p, v = pose.pos_ned_m, vehicle.vel_ned_mps
    return dc_replace(scan, camera_pos_ned_m=(p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt),
                      camera_q_wxyz=pose.q_wxyz)


def _refused_frames(camera: Any) -> int:
    """How many frames a driver has refused so far (its DriverCounters), 0 if it does not count."""
    return int(getattr(getattr(camera, "counters", None), "rejected_frames", 0) or 0)


def _read_checkpoint(path: Path) -> tuple[int, GuidanceState] | None:
    """(vehicle time, guidance state) of a checkpoint file, None if there is none or it cannot be used."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("checkpoint %s unreadable, not resumed: %s", path, exc)
        return None
    try:
        if not isinstance(data, dict) or data.get("version") != CHECKPOINT_VERSION:
            raise SnapshotError(f"version {data.get('version') if isinstance(data, dict) else None!r}, "
                                f"this flight software reads {CHECKPOINT_VERSION}")
        return int(data["t_us"]), from_plain(GuidanceState, data["state"])
    except (SnapshotError, KeyError, TypeError, ValueError) as exc:
        log.warning("checkpoint %s not resumed: %s", path, exc)
        return None


def _rejections(camera: Any) -> dict[str, int]:
    """A driver's refused frames by reason so far (its DriverCounters), empty if it does not count."""
    counts = getattr(getattr(camera, "counters", None), "rejections", None) or {}
    return {str(k): int(v) for k, v in dict(counts).items()}


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    if hasattr(v, "item"):
        return _jsonable(v.item())
    return str(v)


def _commands_json(c: Commands) -> dict[str, Any]:
    out = {k: _jsonable(getattr(c, k)) for k in (
        "bias_vel_ne_mps", "landing_target_ne_m", "gimbal_pitch_yaw_deg", "foms", "chosen_index",
        "pip_ne_m", "predicted_impact_ne_m", "time_to_go_s", "bias_decay_ne_mps2")}
    if c.scan_request is not None:
        r = c.scan_request
        out["scan_request"] = {"id": r.request_id, "center_tan": list(r.center_tan),
                               "half_width_tan": r.half_width_tan}
        if r.format_version > SCAN_FORMAT_VERSION:  # adaptive scanning: the zoom and the fine rasters too
            out["scan_request"]["zoom"] = r.zoom
            out["scan_request"]["extra_rasters"] = [
                {"center_tan": list(x.center_tan), "half_width_tan": x.half_width_tan, "grid": list(x.grid),
                 "samples": list(x.samples), "zoom": x.zoom} for x in r.extra_rasters]
    return out


def open_events(path: Path | None) -> IO[str] | None:
    """The events log (JSON lines), appended to, or None."""
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    return open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed by the caller

