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

Only the flight software steers: commands count only from its identity
(`fsw_system_id`, `fsw_component_id`) on the flight-software link, with
bounded values, and live by the vehicle's clock (a command is kept with the
vehicle time it arrived at, whatever time it claims). The ground-station link
steers only when `gcs_steering` says so, and the router never passes to the
flight software a ground-station packet that claims the vehicle's or the
flight software's identity. What is refused is counted by reason
(`integrity()`) and published as NAMED_VALUE_INT "SIM_RFSD".
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections import Counter, OrderedDict, deque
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
    MAX_POSITION_M,
    REFUSED_COUNT_NAME,
    SCORES_ARRAY_NAME,
    LinkError,
    MavEndpoint,
    Sender,
    TlogWriter,
    Transport,
    clamp_int32,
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
from avgs_fsw.link.signing import SigningError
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

SIM_REFUSED_COUNT_NAME = "SIM_RFSD"
"""NAMED_VALUE_INT from the autopilot: how many inbound packets the simulator has refused so far."""

MAX_GIMBAL_ANGLE_RAD = 2 * math.pi
_MAX_QUEUED_MARKERS = 64
_MAX_FOREIGN_SENDERS = 64
_VALUE_REASONS = frozenset({"range", "enum"})


@dataclass(frozen=True, slots=True)
class VehicleLinkParams:
    """Identities, rates and the map reference of the simulated vehicle on MAVLink."""

    system_id: int = param(1, min=1, max=255, doc="MAVLink system id of the lander")
    autopilot_component_id: int = param(1, min=1, max=255, doc="component id of the autopilot (MAV_COMP_ID_AUTOPILOT1)")
    gimbal_component_id: int = param(154, min=0, max=255, doc="component id of the gimbal device (MAV_COMP_ID_GIMBAL); 0: no gimbal")
    camera_component_id: int = param(100, min=0, max=255, doc="component id of the camera (MAV_COMP_ID_CAMERA); 0: no camera component")
    state_rate_hz: float = param(50.0, unit="Hz", min=0.1, max=1000.0, doc="state messages per second of vehicle time")
    telemetry_rate_hz: float = param(4.0, unit="Hz", min=0.1, max=100.0, doc="GLOBAL_POSITION_INT, SYS_STATUS, BATTERY_STATUS and SIM_RFSD per second of vehicle time")
    heartbeat_period_s: float = param(1.0, unit="s", min=0.1, max=10.0, doc="HEARTBEAT period (vehicle time, and wall time while vehicle time stands still)")
    origin_lat_deg: float = param(22.27, unit="deg", min=-90.0, max=90.0, doc="latitude of the local NED origin, for ground-station maps only")
    origin_lon_deg: float = param(-47.95, unit="deg", min=-180.0, max=180.0, doc="longitude of the local NED origin, for ground-station maps only")
    origin_alt_m: float = param(0.0, unit="m", doc="altitude of the surface datum reported as GLOBAL_POSITION_INT alt")
    planet_radius_m: float = param(3_389_500.0, unit="m", min=1.0e5, doc="sphere radius for NED offsets to latitude and longitude (Mars mean radius)")
    radar_min_m: float = param(0.1, unit="m", min=0.0, max=655.0, doc="DISTANCE_SENSOR min_distance")
    radar_max_m: float = param(650.0, unit="m", min=1.0, max=655.0, doc="DISTANCE_SENSOR max_distance (the message's centimetre field ends at 655 m; ALTITUDE carries any height)")
    camera_resolution_px: tuple[int, int] = param((300, 300), unit="px", min=1, max=65535, doc="CAMERA_INFORMATION resolution (h, v)")
    fsw_system_id: int = param(1, min=1, max=255, doc="MAVLink system id of the flight software: commands count only from it (the lander's system)")
    fsw_component_id: int = param(196, min=1, max=255, doc="MAVLink component id of the flight software (196: MAV_COMP_ID_OBSTACLE_AVOIDANCE)")
    gcs_steering: bool = param(False, doc="take bias setpoints from the ground-station link too (off: only the flight software steers)")
    max_bias_mps: float = param(200.0, unit="m/s", min=0.0, max=2000.0, doc="a bias velocity faster than this is refused")
    peer_timeout_s: float = param(10.0, unit="s", min=0.5, max=3600.0, doc="a udpin peer silent this long (local clock) gets nothing more until its next HEARTBEAT")
    max_peers: int = param(8, min=1, max=1024, doc="most udpin peers served at once on each link")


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

    Each link may be signed with its own key (`signing_key` for the flight
    software's, `gcs_signing_key` for the ground station's); the vehicle's
    packets and what the router passes on are signed for the link they go out
    on. `integrity()` tells what each link refused and why.
    """

    def __init__(
        self,
        fsw_url: str,
        gcs_url: str | None = DEFAULT_GCS_URL,
        *,
        params: VehicleLinkParams | None = None,
        tlog_path: str | os.PathLike[str] | None = None,
        signing_key: bytes | None = None,
        gcs_signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        unix_epoch_us: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        signing_role: str = "vehicle",
        gcs_signing_role: str = "gcs",
    ) -> None:
        self.params = p = params or VehicleLinkParams()
        self._clock = clock
        self._epoch_us = int(wall_clock() * 1e6) if unix_epoch_us is None else int(unix_epoch_us)
        self._closed = False
        self._gcs: MavEndpoint | None = None
        self._tlog: TlogWriter | None = None
        limits: dict[str, Any] = {"peer_timeout_s": p.peer_timeout_s, "max_peers": p.max_peers,
                                  "clock": clock, "wall_clock": wall_clock}
        self._fsw = MavEndpoint(fsw_url, signing_key=signing_key, allow_unsigned=allow_unsigned,
                                signing_role=signing_role, **limits)
        self._fsw.peer = self._is_fsw
        try:
            if gcs_url:
                self._gcs = MavEndpoint(gcs_url, signing_key=gcs_signing_key, signing_role=gcs_signing_role, **limits)
            if tlog_path is not None:
                self._tlog = TlogWriter(tlog_path)
        except LinkError:
            self.close()
            raise

        def sender(component_id: int) -> Sender:
            return Sender(p.system_id, component_id, self._broadcast, signer=self._fsw.signing)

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
        self._last_marker: CycleMarker | None = None
        self._markers: deque[CycleMarker] = deque(maxlen=_MAX_QUEUED_MARKERS)
        self._answered: CycleMarker | None = None
        self._stale_markers = 0
        self._fsw_heartbeat: Heartbeat | None = None
        self._fsw_heartbeat_clock: float | None = None
        self._fsw_reported_refused: int | None = None
        self._text_id = 0
        self._rx_invalid = 0
        self._forwarded = 0
        self._cycle_timeouts = 0
        self._refused: dict[str, Counter[str]] = {"fsw": Counter(), "gcs": Counter()}
        self._foreign: OrderedDict[tuple[int, int], int] = OrderedDict()
        self._foreign_overflow = 0
        self._gcs_signing_reported = False
        self._gcs_held_back = 0

    # -- identities ------------------------------------------------------------

    def _is_fsw(self, system_id: int, component_id: int) -> bool:
        return (system_id, component_id) == (self.params.fsw_system_id, self.params.fsw_component_id)

    def _claims_ours(self, system_id: int, component_id: int) -> bool:
        """True for the vehicle's own components and the flight software: no one else may speak as them."""
        p = self.params
        if self._is_fsw(system_id, component_id):
            return True
        own = {p.autopilot_component_id, p.gimbal_component_id, p.camera_component_id} - {0}
        return system_id == p.system_id and component_id in own

    def _refuse(self, link: str, reason: str, msg: Any) -> None:
        self._refused[link][reason] += 1
        if link == "fsw" and reason in _VALUE_REASONS:
            self._rx_invalid += 1
        log.debug("%s link: %s from %d/%d refused: %s", link, msg.get_type(), msg.get_srcSystem(),
                  msg.get_srcComponent(), reason)

    def _note_foreign(self, src: tuple[int, int]) -> None:
        if src in self._foreign:
            self._foreign[src] += 1
        elif len(self._foreign) < _MAX_FOREIGN_SENDERS:
            self._foreign[src] = 1
            log.warning("packets from %d/%d on the flight-software link, which is not the flight software: refused",
                        src[0], src[1])
        else:
            self._foreign_overflow += 1

    # -- clock and routing -----------------------------------------------------

    @property
    def vehicle_time_us(self) -> int:
        """The vehicle time of the newest published state."""
        return self._t_us

    def _tlog_write(self, packet: bytes, link: int) -> None:
        if self._tlog is not None:
            self._tlog.write(packet, self._epoch_us + self._t_us, link)

    def _broadcast(self, packet: bytes) -> None:
        """A packet of one of the vehicle's own components: to both links (signed for each) and the log."""
        self._fsw.write(packet)
        if self._gcs is not None:
            self._gcs.forward(packet, authentic=True)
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
        self._autopilot.send(
            mav.named_value_int_encode(time_boot_ms(s.t_us), SIM_REFUSED_COUNT_NAME.encode(),
                                       clamp_int32(self.refused_total()))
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
        yet, so call it regularly. SigningError when the flight software's
        packets fail their signature from the start (the ends do not share the key).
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
        on_idle: Callable[[], object] | None = None,
        poll_s: float = 0.05,
    ) -> bool:
        """Keep routing until the flight software has answered `cycle` at the boundary `t_us`.

        Only a marker of the flight software's identity answers, and only one
        for exactly this cycle and exactly this boundary (whole milliseconds;
        None leaves that side open). Markers for anything else are counted as
        stale and dropped: none of them stands for a later cycle. False after
        `timeout_s` (counted as a cycle timeout). `on_idle` runs between waits
        of at most `poll_s`, for work the caller must keep doing meanwhile.
        """
        want_ms = None if t_us is None else time_boot_ms(t_us)
        deadline = self._clock() + timeout_s

        def matches(m: CycleMarker) -> bool:
            return (cycle is None or m.cycle == cycle) and (want_ms is None or m.t_us // 1000 == want_ms)

        def answered() -> bool:
            while self._markers:
                m = self._markers.popleft()
                if matches(m):
                    self._answered = m
                    return True
                self._stale_markers += 1
                log.info("stale cycle marker %d at %d ms (waiting for %s at %s ms): dropped",
                         m.cycle, m.t_us // 1000, cycle, want_ms)
            return self._answered is not None and matches(self._answered)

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
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if not self._is_fsw(*src):
                self._refuse("fsw", "foreign", msg)
                self._note_foreign(src)
                continue
            packet = bytes(msg.get_msgbuf())
            self._tlog_write(packet, TLOG_LINK_FSW)
            if self._gcs is not None:
                self._gcs.forward(packet, authentic=True)  # the flight software's, as this link checked it
                self._forwarded += 1
            self._handle_request(msg)
            typed = self._decode_safely("fsw", msg)
            if typed is not None:
                self._inbox.append(typed)
        if self._gcs is not None:
            for msg in self._gcs.receive():
                got = True
                if self._claims_ours(msg.get_srcSystem(), msg.get_srcComponent()):
                    self._refuse("gcs", "spoofed", msg)
                    continue
                packet = bytes(msg.get_msgbuf())
                self._tlog_write(packet, TLOG_LINK_GCS)
                authentic = self._gcs.authenticated(msg)
                if authentic or not self._fsw.signed or self._fsw.allow_unsigned:
                    self._fsw.forward(packet, authentic=authentic)
                    self._forwarded += 1
                else:
                    self._gcs_held_back += 1  # unsigned for a signed flight-software link: it would refuse it
                self._handle_request(msg)
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    if not self.params.gcs_steering:
                        self._refuse("gcs", "steering_off", msg)
                        continue
                    typed = self._decode_safely("gcs", msg)
                    if typed is not None:
                        self._inbox.append(typed)
        self._fsw.check_signing("the flight software")
        if self._gcs is not None and not self._gcs_signing_reported:
            try:
                self._gcs.check_signing("the ground station")
            except SigningError as exc:
                self._gcs_signing_reported = True
                log.error("%s", exc)
        return got

    def _for_us(self, msg: Any) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.params.system_id)

    def _decode_safely(self, link: str, msg: Any) -> FswMessage | None:
        try:
            return self._decode(link, msg)
        except Exception as exc:  # noqa: BLE001 - one message must never stop the simulator
            self._refuse(link, "decode_error", msg)
            log.warning("%s from %d/%d could not be decoded: %s", msg.get_type(), msg.get_srcSystem(),
                        msg.get_srcComponent(), exc)
            return None

    def _decode(self, link: str, msg: Any) -> FswMessage | None:
        """A message of the flight software (or, for bias setpoints with `gcs_steering`, of a ground station)."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            hb = Heartbeat(src[0], src[1], msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status)
            self._fsw_heartbeat = hb
            self._fsw_heartbeat_clock = self._clock()
            return hb
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._decode_bias(link, msg)
        if kind == "LANDING_TARGET":
            xyz = (float(msg.x), float(msg.y), float(msg.z))
            if not msg.position_valid or msg.frame != mavlink2.MAV_FRAME_LOCAL_NED:
                self._refuse(link, "enum", msg)
                return None
            if not all(map(math.isfinite, xyz)) or max(abs(c) for c in xyz) > MAX_POSITION_M:
                self._refuse(link, "range", msg)
                return None
            _log_claimed_time(kind, int(msg.time_usec), self._t_us)
            target = LandingTarget(self._t_us, xyz, int(msg.target_num))
            self._commands = _replace(self._commands, landing_target=target)
            return target
        if kind == "GIMBAL_MANAGER_SET_PITCHYAW":
            if not self._for_us(msg):
                self._refuse(link, "enum", msg)
                return None
            pitch, yaw = float(msg.pitch), float(msg.yaw)
            if not (math.isfinite(pitch) and math.isfinite(yaw)) or max(abs(pitch), abs(yaw)) > MAX_GIMBAL_ANGLE_RAD:
                self._refuse(link, "range", msg)
                return None
            earth = bool(msg.flags & (mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME | mavlink2.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
            if msg.flags & mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME:
                earth = False
            cmd = GimbalPitchYaw(
                pitch, yaw, earth,
                float(msg.pitch_rate) if math.isfinite(msg.pitch_rate) else None,
                float(msg.yaw_rate) if math.isfinite(msg.yaw_rate) else None,
            )
            self._commands = _replace(self._commands, gimbal=cmd)
            return cmd
        if kind == "STATUSTEXT":
            text = self._texts.add(src, msg.id, msg.chunk_seq, _text(msg.text))
            return StatusText(text, Severity(min(max(int(msg.severity), 0), 7))) if text is not None else None
        if kind == "DEBUG_FLOAT_ARRAY" and _text(msg.name) == SCORES_ARRAY_NAME:
            scores = _decode_scores(msg, self._t_us)
            if scores is None:
                self._refuse(link, "range", msg)
                return None
            self._commands = _replace(self._commands, scores=scores)
            return scores
        if kind == "NAMED_VALUE_INT" and _text(msg.name) == CYCLE_MARKER_NAME:
            marker = CycleMarker(int(msg.value), int(msg.time_boot_ms) * 1000)
            self._commands = _replace(self._commands, cycle_marker=marker)
            self._last_marker = marker
            self._markers.append(marker)
            return marker
        if kind == "NAMED_VALUE_INT" and _text(msg.name) == REFUSED_COUNT_NAME:
            self._fsw_reported_refused = int(msg.value)
        return None

    def _decode_bias(self, link: str, msg: Any) -> BiasVelocity | None:
        """A bias velocity, kept with the vehicle time it arrived at (the time it claims is only logged)."""
        used_v = not msg.type_mask & (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE)
        if (not self._for_us(msg) or msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED or not used_v
                or (msg.type_mask | BIAS_VELOCITY_TYPE_MASK) != BIAS_VELOCITY_TYPE_MASK):
            self._refuse(link, "enum", msg)
            return None
        vx, vy = float(msg.vx), float(msg.vy)
        if not (math.isfinite(vx) and math.isfinite(vy)) or math.hypot(vx, vy) > self.params.max_bias_mps:
            self._refuse(link, "range", msg)
            return None
        _log_claimed_time("SET_POSITION_TARGET_LOCAL_NED", int(msg.time_boot_ms) * 1000, self._t_us)
        bias = BiasVelocity(self._t_us, (vx, vy))
        self._commands = _replace(self._commands, bias_velocity=bias)
        return bias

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
        """The newest cycle marker of the flight software (whatever cycle it is for)."""
        return self._last_marker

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
        extra = {"cycle_timeouts": self._cycle_timeouts, "tlog_records": self._tlog.count if self._tlog else 0,
                 "stale_markers": self._stale_markers, "refused_total": self.refused_total()}
        if self._gcs is not None:
            extra.update(gcs_rx_packets=self._gcs.rx_packets, gcs_rx_bad=self._gcs.rx_bad,
                         gcs_tx_packets=self._gcs.tx_packets, gcs_tx_dropped=self._gcs.tx_dropped,
                         gcs_held_back=self._gcs_held_back)
        return LinkStats(
            rx_packets=self._fsw.rx_packets,
            rx_bad=self._fsw.rx_bad,
            rx_invalid=self._rx_invalid,
            tx_packets=self._fsw.tx_packets,
            tx_dropped=self._fsw.tx_dropped,
            forwarded=self._forwarded,
            extra=extra,
        )

    def _link_refused(self, link: str) -> dict[str, int]:
        endpoint = self._fsw if link == "fsw" else self._gcs
        total: Counter[str] = Counter(endpoint.refused) if endpoint is not None else Counter()
        total.update(self._refused[link])
        return {k: v for k, v in sorted(total.items()) if v}

    def refused_total(self) -> int:
        """Inbound packets refused so far on both links."""
        return sum(self._link_refused("fsw").values()) + sum(self._link_refused("gcs").values())

    def integrity(self) -> dict[str, Any]:
        """What each link refused and why, who sent foreign packets, stale markers, signing per link."""

        def one(link: str, endpoint: MavEndpoint) -> dict[str, Any]:
            refused = self._link_refused(link)
            return {"signing": endpoint.signed, "refused": refused, "refused_total": sum(refused.values()),
                    "peers_refused": int(endpoint.transport.peers_refused)}

        out: dict[str, Any] = {"fsw_link": one("fsw", self._fsw)}
        if self._gcs is not None:
            out["gcs_link"] = one("gcs", self._gcs)
            out["gcs_steering"] = self.params.gcs_steering
        out.update(
            refused_total=self.refused_total(),
            foreign_peers=len(self._foreign) + self._foreign_overflow,
            foreign_senders=[f"{s}/{c}" for s, c in list(self._foreign)[:16]],
            stale_markers=self._stale_markers,
            fsw_reported_refused=self._fsw_reported_refused,
        )
        return out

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


def _log_claimed_time(kind: str, claimed_us: int, received_us: int) -> None:
    if abs(claimed_us - received_us) > 1_000_000:
        log.debug("%s claims vehicle time %d us, arrived at %d us: kept with the arrival time",
                  kind, claimed_us, received_us)


def _decode_scores(msg: Any, t_us: int) -> Scores | None:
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
        return Scores(t_us, int(msg.array_id), (rows, cols), fom, choice)
    except ValueError:
        return None
