"""The simulator's MAVLink vehicle endpoint and router: the one simulator module that imports pymavlink.

`VehicleLink` speaks for the simulated lander as an autopilot would: system 1
with the autopilot (component 1), the gimbal device (154) and the camera (100)
as their own components, each with its HEARTBEAT. It publishes the vehicle
state with vehicle time in every message, turns the flight software's commands
into typed values, routes every packet between the flight-software link and a
ground-station link, and records everything it sees in a telemetry log. The
framing, transports and signing are the flight software's wire layer
(`avgs_fsw.link.mavlink`), so both ends share one implementation;
`docs/icd-mavlink.md` is the contract.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.rotation import quat_to_euler
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.mavlink import (
    BIAS_VELOCITY_TYPE_MASK,
    CYCLE_MARKER_NAME,
    SCORES_ARRAY_NAME,
    LinkError,
    MavEndpoint,
    Sender,
    TlogWriter,
    Transport,
    time_boot_ms,
    wait_readable,
)
from avgs_fsw.link.messages import (
    MAX_SCORES,
    BiasVelocity,
    CycleMarker,
    FswMessage,
    GimbalPitchYaw,
    Heartbeat,
    LandingTarget,
    LinkStats,
    Scores,
    Severity,
    StatusText,
    StatusTextAssembler,
    gimbal_q_from_camera_q,
    split_status_text,
)
from avgs_fsw.params import param
from sim_bridge.errors import SimError

log = logging.getLogger(__name__)

DEFAULT_GCS_URL = "udpout:127.0.0.1:14550"

TLOG_LINK_VEHICLE = 0
TLOG_LINK_FSW = 1
TLOG_LINK_GCS = 2
"""Link numbers in the two low bits of each telemetry-log timestamp."""

_UINT16_MAX = 65535
_INT16_MAX = 32767


@dataclass(frozen=True, slots=True)
class VehicleLinkParams:
    """Identities, rates and the map reference of the simulated vehicle on MAVLink."""

    system_id: int = param(1, min=1, max=255, doc="MAVLink system id of the lander")
    autopilot_component_id: int = param(1, min=1, max=255, doc="component id of the autopilot (MAV_COMP_ID_AUTOPILOT1)")
    gimbal_component_id: int = param(154, min=0, max=255, doc="component id of the gimbal device (MAV_COMP_ID_GIMBAL); 0: no gimbal")
    camera_component_id: int = param(100, min=0, max=255, doc="component id of the camera (MAV_COMP_ID_CAMERA); 0: no camera component")
    state_rate_hz: float = param(50.0, unit="Hz", min=0.1, max=1000.0, doc="state messages per second of vehicle time")
    telemetry_rate_hz: float = param(4.0, unit="Hz", min=0.1, max=100.0, doc="GLOBAL_POSITION_INT, SYS_STATUS, BATTERY_STATUS per second of vehicle time")
    heartbeat_period_s: float = param(1.0, unit="s", min=0.1, max=10.0, doc="HEARTBEAT period (vehicle time, and wall time while vehicle time stands still)")
    origin_lat_deg: float = param(22.27, unit="deg", min=-90.0, max=90.0, doc="latitude of the local NED origin, for ground-station maps only")
    origin_lon_deg: float = param(-47.95, unit="deg", min=-180.0, max=180.0, doc="longitude of the local NED origin, for ground-station maps only")
    origin_alt_m: float = param(0.0, unit="m", doc="altitude of the surface datum reported as GLOBAL_POSITION_INT alt")
    planet_radius_m: float = param(3_389_500.0, unit="m", min=1.0e5, doc="sphere radius for NED offsets to latitude and longitude (Mars mean radius)")
    radar_min_m: float = param(0.1, unit="m", min=0.0, max=655.0, doc="DISTANCE_SENSOR min_distance")
    radar_max_m: float = param(650.0, unit="m", min=1.0, max=655.0, doc="DISTANCE_SENSOR max_distance (the message's centimetre field ends at 655 m; ALTITUDE carries any height)")
    camera_resolution_px: tuple[int, int] = param((300, 300), unit="px", min=1, max=65535, doc="CAMERA_INFORMATION resolution (h, v)")


@dataclass(frozen=True, slots=True)
class FswCommands:
    """The newest of each command the flight software has sent."""

    bias_velocity: BiasVelocity | None = None
    landing_target: LandingTarget | None = None
    gimbal: GimbalPitchYaw | None = None
    scores: Scores | None = None
    cycle_marker: CycleMarker | None = None


class VehicleLink:
    """The vehicle side of the MAVLink link, and the router to a ground station.

    `publish_state` puts the vehicle's state on the wire when it is due
    (`state_rate_hz` of vehicle time, or `force`); `pump` routes and reads
    what has arrived and returns the flight software's messages;
    `wait_for_cycle_marker` keeps routing until the flight software has
    answered a cycle (lockstep). The telemetry log time is `unix_epoch_us`
    plus vehicle time, so a lockstep run's log has the flight's own time axis.
    """

    def __init__(
        self,
        fsw_url: str,
        gcs_url: str | None = DEFAULT_GCS_URL,
        *,
        params: VehicleLinkParams | None = None,
        tlog_path: str | os.PathLike[str] | None = None,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        unix_epoch_us: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.params = p = params or VehicleLinkParams()
        self._clock = clock
        self._epoch_us = int(wall_clock() * 1e6) if unix_epoch_us is None else int(unix_epoch_us)
        self._closed = False
        self._gcs: MavEndpoint | None = None
        self._tlog: TlogWriter | None = None
        self._fsw = MavEndpoint(fsw_url, signing_key=signing_key, allow_unsigned=allow_unsigned)
        try:
            if gcs_url:
                self._gcs = MavEndpoint(gcs_url)
            if tlog_path is not None:
                self._tlog = TlogWriter(tlog_path)
        except LinkError:
            self.close()
            raise

        def sender(component_id: int) -> Sender:
            return Sender(p.system_id, component_id, self._broadcast, signing_key=signing_key, wall_clock=wall_clock)

        self._autopilot = sender(p.autopilot_component_id)
        self._gimbal = sender(p.gimbal_component_id) if p.gimbal_component_id else None
        self._camera = sender(p.camera_component_id) if p.camera_component_id else None
        self._mav = self._autopilot.mav

        self._t_us = 0
        self._next_state_us = 0
        self._next_telemetry_us = 0
        self._last_hb_t_us: int | None = None
        self._last_hb_clock = -math.inf
        self._state: VehicleState | None = None
        self._propellant_fraction: float | None = None
        self._inbox: list[FswMessage] = []
        self._texts = StatusTextAssembler()
        self._commands = FswCommands()
        self._best_marker: CycleMarker | None = None
        self._fsw_heartbeat: Heartbeat | None = None
        self._fsw_heartbeat_clock: float | None = None
        self._text_id = 0
        self._rx_invalid = 0
        self._forwarded = 0
        self._cycle_timeouts = 0

    # -- clock and routing -----------------------------------------------------

    @property
    def vehicle_time_us(self) -> int:
        """The vehicle time of the newest published state."""
        return self._t_us

    def _tlog_write(self, packet: bytes, link: int) -> None:
        if self._tlog is not None:
            self._tlog.write(packet, self._epoch_us + self._t_us, link)

    def _broadcast(self, packet: bytes) -> None:
        """A packet of one of the vehicle's own components: to both links and the log."""
        self._fsw.write(packet)
        if self._gcs is not None:
            self._gcs.write(packet)
        self._tlog_write(packet, TLOG_LINK_VEHICLE)

    def _send_heartbeats(self) -> None:
        landed = self._state.landed if self._state is not None else True
        armed = 0 if landed else mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_STANDBY if landed else mavlink2.MAV_STATE_ACTIVE
        self._autopilot.send(
            self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ROCKET,
                mavlink2.MAV_AUTOPILOT_GENERIC,
                mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | armed,
                0,
                status,
            )
        )
        for comp, mav_type in ((self._gimbal, mavlink2.MAV_TYPE_GIMBAL), (self._camera, mavlink2.MAV_TYPE_CAMERA)):
            if comp is not None:
                comp.send(comp.mav.heartbeat_encode(mav_type, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, status))
        self._last_hb_t_us = self._t_us
        self._last_hb_clock = self._clock()

    def _maybe_heartbeat(self, *, vehicle_time: bool) -> None:
        period_s = self.params.heartbeat_period_s
        due = self._clock() - self._last_hb_clock >= period_s
        if vehicle_time and (self._last_hb_t_us is None or self._t_us - self._last_hb_t_us >= period_s * 1e6):
            due = True
        if due:
            self._send_heartbeats()

    # -- publishing ------------------------------------------------------------

    def publish_state(
        self,
        state: VehicleState,
        *,
        rates_frd_radps: tuple[float, float, float] = (0.0, 0.0, 0.0),
        propellant_fraction: float | None = None,
        force: bool = False,
    ) -> bool:
        """Advance the vehicle clock to `state.t_us` and send the state set if it is due.

        The set (ATTITUDE_QUATERNION, ALTITUDE, DISTANCE_SENSOR,
        GIMBAL_DEVICE_ATTITUDE_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME, then
        LOCAL_POSITION_NED last) goes out on slots of 1/state_rate_hz of vehicle
        time, or now when `force` (a lockstep cycle boundary). True if sent.
        """
        if state.t_us < self._t_us:
            raise SimError(f"vehicle time went backwards: {state.t_us} us after {self._t_us} us")
        self._t_us = state.t_us
        self._state = state
        if propellant_fraction is not None:
            self._propellant_fraction = min(max(float(propellant_fraction), 0.0), 1.0)
        self._maybe_heartbeat(vehicle_time=True)
        sent = False
        if force or state.t_us >= self._next_state_us:
            self._send_state(state, rates_frd_radps)
            period_us = 1e6 / self.params.state_rate_hz
            self._next_state_us = int((math.floor(state.t_us / period_us) + 1) * period_us)
            sent = True
        if state.t_us >= self._next_telemetry_us:
            self._send_telemetry(state)
            period_us = 1e6 / self.params.telemetry_rate_hz
            self._next_telemetry_us = int((math.floor(state.t_us / period_us) + 1) * period_us)
        return sent

    def _send_state(self, s: VehicleState, rates: tuple[float, float, float]) -> None:
        p = self.params
        mav = self._mav
        ms = time_boot_ms(s.t_us)
        send = self._autopilot.send
        w, x, y, z = s.att_q_wxyz
        send(mav.attitude_quaternion_encode(ms, w, x, y, z, rates[0], rates[1], rates[2]))
        height_m = -s.pos_ned_m[2]
        agl = s.alt_agl_m
        send(
            mav.altitude_encode(
                max(0, s.t_us),
                height_m,
                p.origin_alt_m + height_m,
                height_m,
                height_m,
                agl if agl is not None else -1001.0,
                agl if agl is not None else -1.0,
            )
        )
        if agl is not None:
            min_cm, max_cm = round(p.radar_min_m * 100), round(p.radar_max_m * 100)
            cur_cm = round(agl * 100)
            cur_cm = max_cm + 1 if cur_cm > max_cm else max(cur_cm, 0)
            send(
                mav.distance_sensor_encode(
                    ms, min_cm, max_cm, cur_cm,
                    mavlink2.MAV_DISTANCE_SENSOR_RADAR, 0,
                    mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 255,
                )
            )
        if s.gimbal_q_wxyz is not None and self._gimbal is not None:
            gq = gimbal_q_from_camera_q(s.gimbal_q_wxyz)
            _, _, gimbal_yaw = quat_to_euler(gq)
            _, _, body_yaw = quat_to_euler(s.att_q_wxyz)
            delta_yaw = math.remainder(gimbal_yaw - body_yaw, 2 * math.pi)
            nan = float("nan")
            self._gimbal.send(
                self._gimbal.mav.gimbal_device_attitude_status_encode(
                    0, 0, ms,
                    mavlink2.GIMBAL_DEVICE_FLAGS_ROLL_LOCK
                    | mavlink2.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                    | mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME,
                    gq, nan, nan, nan, 0, delta_yaw, nan, 0,
                )
            )
        landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND if s.landed else mavlink2.MAV_LANDED_STATE_IN_AIR
        send(mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed_state))
        send(mav.system_time_encode(self._epoch_us + max(0, s.t_us), ms))
        send(mav.local_position_ned_encode(ms, *s.pos_ned_m, *s.vel_ned_mps))

    def _send_telemetry(self, s: VehicleState) -> None:
        p = self.params
        mav = self._mav
        n, e, d = s.pos_ned_m
        lat0 = math.radians(p.origin_lat_deg)
        lat = p.origin_lat_deg + math.degrees(n / p.planet_radius_m)
        lon = p.origin_lon_deg + math.degrees(e / (p.planet_radius_m * max(math.cos(lat0), 1e-6)))
        lon = (lon + 180.0) % 360.0 - 180.0

        def cm_s(v: float) -> int:
            return max(-_INT16_MAX, min(_INT16_MAX, round(v * 100)))

        _, _, yaw = quat_to_euler(s.att_q_wxyz)
        hdg = round(math.degrees(yaw) * 100) % 36000
        self._autopilot.send(
            mav.global_position_int_encode(
                time_boot_ms(s.t_us),
                round(lat * 1e7),
                round(lon * 1e7),
                round((p.origin_alt_m - d) * 1000),
                round(-d * 1000),
                cm_s(s.vel_ned_mps[0]), cm_s(s.vel_ned_mps[1]), cm_s(s.vel_ned_mps[2]),
                hdg,
            )
        )
        remaining = -1 if self._propellant_fraction is None else round(self._propellant_fraction * 100)
        self._autopilot.send(mav.sys_status_encode(0, 0, 0, 0, _UINT16_MAX, -1, remaining, 0, 0, 0, 0, 0, 0))
        self._autopilot.send(
            mav.battery_status_encode(
                0,
                mavlink2.MAV_BATTERY_FUNCTION_PROPULSION,
                mavlink2.MAV_BATTERY_TYPE_UNKNOWN,
                _INT16_MAX,
                [_UINT16_MAX] * 10,
                -1, -1, -1,
                remaining,
                0,
                mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
            )
        )

    def send_status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        """A STATUSTEXT from the autopilot (simulator events), to both links; long texts in chunks."""
        chunks = split_status_text(text)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
        for seq, chunk in enumerate(chunks):
            self._autopilot.send(self._mav.statustext_encode(int(severity), chunk.encode("ascii"), text_id, seq))

    # -- receiving -------------------------------------------------------------

    def pump(self, timeout_s: float = 0.0) -> list[FswMessage]:
        """Route and read what has arrived; the flight software's messages since the last call.

        Waits up to `timeout_s` when nothing is waiting. Messages that arrived
        during `wait_for_cycle_marker` are returned here too. On a stream link
        (serial, TCP) this is also what drains output the line could not take
        yet, so call it regularly.
        """
        self._receive(0.0 if self._inbox else timeout_s)
        out, self._inbox = self._inbox, []
        return out

    def wait_for_cycle_marker(
        self,
        cycle: int | None,
        timeout_s: float,
        *,
        t_us: int | None = None,
        on_idle: Callable[[], None] | None = None,
        poll_s: float = 0.05,
    ) -> bool:
        """Keep routing until the flight software has answered `cycle` (and/or the boundary `t_us`).

        A marker answers when its cycle is at least `cycle` and its time at
        least `t_us` (whole milliseconds). False after `timeout_s` (counted as a
        cycle timeout). `on_idle` runs between waits of at most `poll_s`, for
        work the caller must keep doing meanwhile.
        """
        want_ms = None if t_us is None else time_boot_ms(t_us)
        deadline = self._clock() + timeout_s

        def answered() -> bool:
            m = self._best_marker
            if m is None:
                return False
            if cycle is not None and m.cycle < cycle:
                return False
            return not (want_ms is not None and m.t_us // 1000 < want_ms)

        while not answered():
            remaining = deadline - self._clock()
            if remaining <= 0:
                self._cycle_timeouts += 1
                return False
            self._receive(min(remaining, poll_s))
            if on_idle is not None:
                on_idle()
        return True

    def _receive(self, timeout_s: float) -> None:
        endpoints = [self._fsw] if self._gcs is None else [self._fsw, self._gcs]
        for e in endpoints:
            if e.transport.wants_write():
                e.transport.flush()
        got = self._read_all()
        if not got and timeout_s > 0:
            deadline = self._clock() + timeout_s
            while not got:
                remaining = deadline - self._clock()
                if remaining <= 0:
                    break
                if wait_readable(endpoints, remaining):
                    got = self._read_all()
        self._maybe_heartbeat(vehicle_time=False)

    def _read_all(self) -> bool:
        got = False
        for msg in self._fsw.receive():
            got = True
            packet = bytes(msg.get_msgbuf())
            self._tlog_write(packet, TLOG_LINK_FSW)
            if self._gcs is not None:
                self._gcs.write(packet)
                self._forwarded += 1
            self._handle_request(msg)
            typed = self._decode(msg)
            if typed is not None:
                self._inbox.append(typed)
        if self._gcs is not None:
            for msg in self._gcs.receive():
                got = True
                packet = bytes(msg.get_msgbuf())
                self._tlog_write(packet, TLOG_LINK_GCS)
                self._fsw.write(packet)
                self._forwarded += 1
                self._handle_request(msg)
        return got

    def _for_us(self, msg: Any) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.params.system_id)

    def _decode(self, msg: Any) -> FswMessage | None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            hb = Heartbeat(src[0], src[1], msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status)
            self._fsw_heartbeat = hb
            self._fsw_heartbeat_clock = self._clock()
            return hb
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            used_v = not msg.type_mask & (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE)
            if (not self._for_us(msg) or msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED or not used_v
                    or (msg.type_mask | BIAS_VELOCITY_TYPE_MASK) != BIAS_VELOCITY_TYPE_MASK
                    or not math.isfinite(msg.vx) or not math.isfinite(msg.vy)):
                self._rx_invalid += 1
                return None
            bias = BiasVelocity(msg.time_boot_ms * 1000, (float(msg.vx), float(msg.vy)))
            self._commands = _replace(self._commands, bias_velocity=bias)
            return bias
        if kind == "LANDING_TARGET":
            xyz = (float(msg.x), float(msg.y), float(msg.z))
            if not msg.position_valid or msg.frame != mavlink2.MAV_FRAME_LOCAL_NED or not all(map(math.isfinite, xyz)):
                self._rx_invalid += 1
                return None
            target = LandingTarget(int(msg.time_usec), xyz, int(msg.target_num))
            self._commands = _replace(self._commands, landing_target=target)
            return target
        if kind == "GIMBAL_MANAGER_SET_PITCHYAW":
            if not self._for_us(msg) or not (math.isfinite(msg.pitch) and math.isfinite(msg.yaw)):
                self._rx_invalid += 1
                return None
            earth = bool(msg.flags & (mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME | mavlink2.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
            if msg.flags & mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME:
                earth = False
            cmd = GimbalPitchYaw(
                float(msg.pitch), float(msg.yaw), earth,
                float(msg.pitch_rate) if math.isfinite(msg.pitch_rate) else None,
                float(msg.yaw_rate) if math.isfinite(msg.yaw_rate) else None,
            )
            self._commands = _replace(self._commands, gimbal=cmd)
            return cmd
        if kind == "STATUSTEXT":
            text = self._texts.add(src, msg.id, msg.chunk_seq, _text(msg.text))
            return StatusText(text, Severity(min(max(msg.severity, 0), 7))) if text is not None else None
        if kind == "DEBUG_FLOAT_ARRAY" and _text(msg.name) == SCORES_ARRAY_NAME:
            scores = _decode_scores(msg)
            if scores is None:
                self._rx_invalid += 1
                return None
            self._commands = _replace(self._commands, scores=scores)
            return scores
        if kind == "NAMED_VALUE_INT" and _text(msg.name) == CYCLE_MARKER_NAME:
            marker = CycleMarker(int(msg.value), msg.time_boot_ms * 1000)
            self._commands = _replace(self._commands, cycle_marker=marker)
            best = self._best_marker
            if best is None or (marker.cycle, marker.t_us) >= (best.cycle, best.t_us):
                self._best_marker = marker
            return marker
        return None

    def _handle_request(self, msg: Any) -> None:
        """Answer what a ground station or the flight software asks of the vehicle's components."""
        kind = msg.get_type()
        if kind == "TIMESYNC" and msg.tc1 == 0:
            self._autopilot.send(self._mav.timesync_encode(max(1, self._t_us * 1000), msg.ts1))
            return
        if kind != "COMMAND_LONG" or msg.target_system != self.params.system_id:
            return
        ours = {self.params.autopilot_component_id, self.params.gimbal_component_id, self.params.camera_component_id} - {0}
        if msg.target_component not in ours:
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        wants_camera_info = (
            msg.command == mavlink2.MAV_CMD_REQUEST_CAMERA_INFORMATION
            or (msg.command == mavlink2.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == mavlink2.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        )
        if wants_camera_info and self._camera is not None and msg.target_component == self.params.camera_component_id:
            cam = self._camera
            cam.send(cam.mav.command_ack_encode(msg.command, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, src[0], src[1]))
            w, h = self.params.camera_resolution_px
            nan = float("nan")
            cam.send(
                cam.mav.camera_information_encode(
                    time_boot_ms(self._t_us), list(b"AVGS".ljust(32, b"\0")), list(b"image dissector (sim)".ljust(32, b"\0")),
                    0, nan, nan, nan, w, h, 0, 0, 0, b"", self.params.gimbal_component_id, 0,
                )
            )
            return
        comp = {self.params.gimbal_component_id: self._gimbal, self.params.camera_component_id: self._camera}.get(
            msg.target_component, self._autopilot
        ) or self._autopilot
        comp.send(comp.mav.command_ack_encode(msg.command, mavlink2.MAV_RESULT_UNSUPPORTED, 0, 0, src[0], src[1]))

    # -- views -----------------------------------------------------------------

    @property
    def commands(self) -> FswCommands:
        """The newest command of each kind received so far."""
        return self._commands

    @property
    def last_cycle_marker(self) -> CycleMarker | None:
        """The most advanced cycle marker received so far."""
        return self._best_marker

    @property
    def fsw_heartbeat(self) -> Heartbeat | None:
        """The flight software's newest HEARTBEAT, None before the first."""
        return self._fsw_heartbeat

    def fsw_heartbeat_age_s(self) -> float | None:
        """Seconds (local clock) since the flight software's last HEARTBEAT."""
        if self._fsw_heartbeat_clock is None:
            return None
        return self._clock() - self._fsw_heartbeat_clock

    @property
    def stats(self) -> LinkStats:
        """Counters of the flight-software link (the ground-station link in `extra`)."""
        extra = {"cycle_timeouts": self._cycle_timeouts, "tlog_records": self._tlog.count if self._tlog else 0}
        if self._gcs is not None:
            extra.update(gcs_rx_packets=self._gcs.rx_packets, gcs_rx_bad=self._gcs.rx_bad,
                         gcs_tx_packets=self._gcs.tx_packets, gcs_tx_dropped=self._gcs.tx_dropped)
        return LinkStats(
            rx_packets=self._fsw.rx_packets,
            rx_bad=self._fsw.rx_bad,
            rx_invalid=self._rx_invalid,
            tx_packets=self._fsw.tx_packets,
            tx_dropped=self._fsw.tx_dropped,
            forwarded=self._forwarded,
            extra=extra,
        )

    @property
    def fsw_transport(self) -> Transport:
        return self._fsw.transport

    @property
    def gcs_transport(self) -> Transport | None:
        return self._gcs.transport if self._gcs is not None else None

    # -- life ------------------------------------------------------------------

    def close(self) -> None:
        """Close both links and the telemetry log."""
        if self._closed:
            return
        self._closed = True
        for endpoint in (self._fsw, self._gcs):
            if endpoint is not None:
                endpoint.transport.flush()
                endpoint.close()
        if self._tlog is not None:
            self._tlog.close()

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _replace(commands: FswCommands, **changes: Any) -> FswCommands:
    return dataclasses.replace(commands, **changes)


def _text(raw: Any) -> str:
    if isinstance(raw, bytes):
        return raw.decode("ascii", errors="replace")
    return str(raw)


def _decode_scores(msg: Any) -> Scores | None:
    data = list(msg.data)
    if len(data) < 4 or not (math.isfinite(data[0]) and math.isfinite(data[1])):
        return None
    rows, cols = int(data[0]), int(data[1])
    if rows < 1 or cols < 1 or rows * cols > MAX_SCORES or rows != data[0] or cols != data[1]:
        return None
    fom = tuple(float(v) for v in data[4:4 + rows * cols])
    choice = None
    if math.isfinite(data[2]) and math.isfinite(data[3]):
        choice = (int(data[2]), int(data[3]))
    try:
        return Scores(int(msg.time_usec), int(msg.array_id), (rows, cols), fom, choice)
    except ValueError:
        return None
