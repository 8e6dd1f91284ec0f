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

For ground stations the autopilot names its descent phase as a PX4 flight
mode (`avgs_fsw.link.modes`), reports its subsystems in SYS_STATUS as they
are, streams home, attitude and HUD data to the ground-station link only,
repeats the flight software's texts as its own, and answers commands, PING,
missions (none), FTP (none) and the PARAM protocol over its own settings;
a PARAM_SET counts only from the flight software or an authorised ground
station. Nothing a ground station asks changes what the flight software gets.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable, Iterator, Sequence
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
from avgs_fsw.link.modes import (
    PHASE_ENCODING,
    AvgsMode,
    DescentPhase,
    avgs_mode_active,
    vehicle_heartbeat_mode,
)
from avgs_fsw.link.param_table import SetRefusal
from avgs_fsw.link.services import (
    COMMAND_KINDS,
    Command,
    ParamService,
    TextLimiter,
    addressed,
    answer_ping,
    command_of,
    is_ftp_request,
    is_ping_request,
    refuse_ftp,
    requested_message_id,
    send_ack,
    send_autopilot_version,
)
from avgs_fsw.link.signing import SigningError
from avgs_fsw.params import param
from sim_bridge.errors import SimError
from sim_bridge.link.vehicle_params import vehicle_param_table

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
_IDLE_WAIT_S = 0.25
"""Longest wait for input while a cycle's answer is awaited (any input ends it at once)."""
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
    origin_alt_m: float = param(0.0, unit="m", min=-1.0e5, max=1.0e5, doc="altitude of the surface datum reported as GLOBAL_POSITION_INT alt and HOME_POSITION altitude")
    planet_radius_m: float = param(3_389_500.0, unit="m", min=1.0e5, doc="sphere radius for NED offsets to latitude and longitude (Mars mean radius)")
    radar_min_m: float = param(0.1, unit="m", min=0.0, max=655.0, doc="DISTANCE_SENSOR min_distance")
    radar_max_m: float = param(650.0, unit="m", min=1.0, max=655.0, doc="DISTANCE_SENSOR max_distance (the message's centimetre field ends at 655 m; ALTITUDE carries any height)")
    camera_resolution_px: tuple[int, int] = param((300, 300), unit="px", min=1, max=65535, doc="CAMERA_INFORMATION resolution (h, v)")
    fsw_system_id: int = param(1, min=1, max=255, doc="MAVLink system id of the flight software: commands count only from it (the lander's system)")
    fsw_component_id: int = param(196, min=1, max=255, doc="MAVLink component id of the flight software (196: MAV_COMP_ID_OBSTACLE_AVOIDANCE)")
    gcs_steering: bool = param(False, doc="take bias setpoints from the ground-station link too (off: only the flight software steers)")
    max_bias_mps: float = param(200.0, unit="m/s", min=0.0, max=2000.0, doc="a bias velocity faster than this is refused")
    max_bias_decay_mps2: float = param(50.0, unit="m/s^2", min=0.0, max=1000.0, doc="a bias setpoint whose decay (afx, afy) is faster than this is refused")
    peer_timeout_s: float = param(10.0, unit="s", min=0.5, max=3600.0, doc="a udpin peer silent this long (local clock) gets nothing more until its next HEARTBEAT")
    max_peers: int = param(8, min=1, max=1024, doc="most udpin peers served at once on each link")
    gcs_param_set: bool = param(False, doc="honour PARAM_SET from an unsigned ground-station link (off: only a ground station signing with its key changes the vehicle's parameters)")
    relay_fsw_text: bool = param(True, doc="repeat the flight software's STATUSTEXTs to the ground station as the autopilot's own, for ground stations that show only the autopilot's texts (MAVProxy)")
    terminal_alt_m: float = param(15.0, unit="m", min=0.0, max=1000.0, doc="below this height above the ground the phase is TERMINAL (the descent contour's constant-velocity altitude)")
    guided_timeout_s: float = param(2.5, unit="s", min=0.0, max=60.0, doc="a bias setpoint this recent (vehicle time) makes the phase GUIDED (the run's bias timeout)")
    fsw_state_at_boundary: bool = param(False, doc="send the state set to the flight software only when forced (each lockstep cycle boundary, and again while its answer is awaited); the ground station and the log keep every slot. The flight software asks for every slot with MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED (0: the default rate), e.g. for its navigation filter")
    home_period_s: float = param(2.0, unit="s", min=0.1, max=60.0, doc="HOME_POSITION period on the ground-station link (vehicle time)")


VEHICLE_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
"""AUTOPILOT_VERSION capabilities of the vehicle (no FTP, no terrain, no mission storage beyond an empty list)."""

# The ground-station streams, in the order one slot sends them (BATTERY_STATUS before SYS_STATUS: MAVSDK
# reads the battery from SYS_STATUS until a BATTERY_STATUS has come).
STREAM_IDS = (
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)
"""Messages sent only to the ground station, each at its interval (SET_MESSAGE_INTERVAL changes it)."""

STATE_SET_IDS = frozenset({
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
})
"""The state set: the flight software's inputs, at `state_rate_hz`; no ground station changes their rate."""

MIN_STREAM_INTERVAL_US = 1000
MAX_STREAM_INTERVAL_US = 3_600_000_000

# SYS_STATUS subsystems, as the lander has them (docs/icd-mavlink.md): MAVLink has no bit for a radar, so the
# radar altimeter is the range finder bit (LASER_POSITION, as ArduPilot reports a range finder) and the Doppler
# landing radar, which measures the velocity over the ground, is OPTICAL_FLOW.
SENSOR_IMU = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
SENSOR_ALTIMETER = mavlink2.MAV_SYS_STATUS_SENSOR_LASER_POSITION
SENSOR_VELOCITY_RADAR = mavlink2.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
CONTROL_ATTITUDE = (mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink2.MAV_SYS_STATUS_AHRS)
CONTROL_DESCENT = mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
CONTROL_STEERING = mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
ENGINES = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_SENSOR_PROPULSION
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
AVOIDANCE = mavlink2.MAV_SYS_STATUS_OBSTACLE_AVOIDANCE
ALL_HEALTHY = ((1 << 31) - 1) & ~mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
"""Health bits of a lander without errors: 1 (healthy) for every subsystem, present or not (a ground station
must not see a fault in a geofence it does not have), except the RC receiver the lander does not have: MAVSDK
reads an RC link from that bit alone."""
_FSW_SILENT_S = 3.0


@dataclass(frozen=True, slots=True)
class FswCommands:
    """The newest of each command the flight software has sent."""

    bias_velocity: BiasVelocity | None = None
    landing_target: LandingTarget | None = None
    gimbal: GimbalPitchYaw | None = None
    scores: Scores | None = None
    cycle_marker: CycleMarker | None = None


class _RoutedSender:
    """A vehicle component's sender with a sequence of its own on each link.

    A packet for both links is packed once per link (the flight-software
    link's and the ground station's sequence numbers, each link's signature),
    so a gap in the sequence a receiver sees is a packet lost on its link
    (`SequenceGaps`). A packet for the ground station alone is not packed
    when there is no ground station and no log.
    """

    def __init__(self, link: VehicleLink, system_id: int, component_id: int) -> None:
        self._link = link
        self.fsw = Sender(system_id, component_id, link._emit_fsw, signer=link._fsw.signing)
        gcs = link._gcs
        # an unkeyed ground-station link gets the packets as the vehicle link signs them, as before
        signer = gcs.signing if gcs is not None and gcs.signing is not None else link._fsw.signing
        self.gcs = Sender(system_id, component_id, link._emit_gcs, signer=signer)
        self.mav = self.fsw.mav

    def send(self, msg: Any) -> None:
        route = self._link._route
        if route != "gcs":
            self.fsw.send(msg)
        if route == "both" and self._link._gcs is not None:
            self.gcs.send(msg)
        elif route == "gcs" and self._link._wants_gcs_only():
            self.gcs.send(msg)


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

        def sender(component_id: int) -> _RoutedSender:
            return _RoutedSender(self, p.system_id, component_id)

        self._route = "both"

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
        self._markers: deque[tuple[CycleMarker, FswCommands]] = deque(maxlen=_MAX_QUEUED_MARKERS)
        self._answer_commands = FswCommands()
        self._answered: CycleMarker | None = None
        self._stale_markers = 0
        self._resent_sets = 0
        self._fsw_state_at_boundary = p.fsw_state_at_boundary
        self._fsw_rx_clock: float | None = None
        self._boundary_state: tuple[VehicleState, tuple[float, float, float]] | None = None
        self._fsw_heartbeat: Heartbeat | None = None
        self._powered_off = False
        self._fsw_heartbeat_clock: float | None = None
        self._fsw_reported_refused: int | None = None
        self._text_id = 0
        self._fsw_text_id = 0
        self._rx_invalid = 0
        self._forwarded = 0
        self._cycle_timeouts = 0
        self._refused: dict[str, Counter[str]] = {"fsw": Counter(), "gcs": Counter()}
        self._foreign: OrderedDict[tuple[int, int], int] = OrderedDict()
        self._foreign_overflow = 0
        self._gcs_signing_reported = False
        self._gcs_held_back = 0
        self._rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._throttle_fraction: float | None = None
        self._intervals_us: dict[int, int] = {}
        self._next_stream_us: dict[int, int] = {}
        self._served: dict[str, Counter[str]] = {"fsw": Counter(), "gcs": Counter()}
        self._refusal_texts = TextLimiter(1.0, clock)
        self._param_table = vehicle_param_table(p)
        self._param_service = ParamService(self._param_table, self._autopilot, system_id=p.system_id,
                                           component_id=p.autopilot_component_id, clock=clock)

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

    def _emit_fsw(self, packet: bytes) -> None:
        """A packet of one of the vehicle's own components, packed for the flight-software link: sent, logged."""
        self._fsw.write(packet)
        self._tlog_write(packet, TLOG_LINK_VEHICLE)

    def _emit_gcs(self, packet: bytes) -> None:
        """The same for the ground-station link (logged only when it went to the ground station alone)."""
        if self._gcs is not None:
            self._gcs.write(packet)
        if self._route == "gcs":
            self._tlog_write(packet, TLOG_LINK_VEHICLE)

    def _wants_gcs_only(self) -> bool:
        """Whether a packet for the ground station alone has anywhere to go (a ground station or the log)."""
        return self._gcs is not None or self._tlog is not None

    @contextlib.contextmanager
    def _to(self, link: str) -> Iterator[None]:
        """Send the vehicle's packets only on `link` ("fsw", "gcs" or "both") meanwhile."""
        before, self._route = self._route, link
        try:
            yield
        finally:
            self._route = before

    @property
    def phase(self) -> DescentPhase:
        """The descent phase the autopilot announces, from the newest state and the flight software's setpoints."""
        s = self._state
        if s is None:
            return DescentPhase.PREFLIGHT
        if s.landed:
            return DescentPhase.LANDED
        height_m = s.alt_agl_m if s.alt_agl_m is not None else -s.pos_ned_m[2]
        if height_m <= self.params.terminal_alt_m:
            return DescentPhase.TERMINAL
        bias = self._commands.bias_velocity
        if bias is not None and self._t_us - bias.t_us <= self.params.guided_timeout_s * 1e6:
            return DescentPhase.GUIDED
        return DescentPhase.DESCENT

    @property
    def param_table(self) -> Any:
        """The vehicle's parameters as served over the PARAM protocol."""
        return self._param_table

    def _send_heartbeats(self) -> None:
        landed = self._state.landed if self._state is not None else True
        status = mavlink2.MAV_STATE_STANDBY if landed else mavlink2.MAV_STATE_ACTIVE
        base_mode, custom_mode, ap_status = vehicle_heartbeat_mode(self.phase)
        if self._powered_off:
            status = ap_status = mavlink2.MAV_STATE_POWEROFF
        # PX4's mode numbering, so that ground stations name the phase (avgs_fsw.link.modes); it is not PX4
        self._autopilot.send(
            self._mav.heartbeat_encode(mavlink2.MAV_TYPE_ROCKET, mavlink2.MAV_AUTOPILOT_PX4, base_mode, custom_mode,
                                       ap_status)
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
        throttle_fraction: float | None = None,
        force: bool = False,
    ) -> bool:
        """Advance the vehicle clock to `state.t_us` and send the state set if it is due.

        The set (ATTITUDE_QUATERNION, ALTITUDE, DISTANCE_SENSOR,
        GIMBAL_DEVICE_ATTITUDE_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME, then
        LOCAL_POSITION_NED last) goes out on slots of 1/state_rate_hz of vehicle
        time, or now when `force` (a lockstep cycle boundary). True if sent.
        The ground station's streams (`STREAM_IDS`) go out on their own
        intervals; `throttle_fraction` (thrust over the engines' full thrust)
        is VFR_HUD's throttle.
        """
        if state.t_us < self._t_us:
            raise SimError(f"vehicle time went backwards: {state.t_us} us after {self._t_us} us")
        self._t_us = state.t_us
        self._state = state
        self._rates = rates_frd_radps
        if propellant_fraction is not None:
            self._propellant_fraction = min(max(float(propellant_fraction), 0.0), 1.0)
        if throttle_fraction is not None and math.isfinite(throttle_fraction):
            self._throttle_fraction = min(max(float(throttle_fraction), 0.0), 1.0)
        self._maybe_heartbeat(vehicle_time=True)
        sent = False
        if force or state.t_us >= self._next_state_us:
            if force or not self._fsw_state_at_boundary:
                self._send_state(state, rates_frd_radps)
                self._boundary_state = (state, rates_frd_radps) if force else None
            elif self._wants_gcs_only():
                with self._to("gcs"):
                    self._send_state(state, rates_frd_radps)
            period_us = 1e6 / self.params.state_rate_hz
            self._next_state_us = int((math.floor(state.t_us / period_us) + 1) * period_us)
            sent = True
        if state.t_us >= self._next_telemetry_us:
            self._send_refusal_count(state)
            period_us = 1e6 / self.params.telemetry_rate_hz
            self._next_telemetry_us = int((math.floor(state.t_us / period_us) + 1) * period_us)
        if self._gcs is not None:
            self._send_streams(state.t_us)
        return sent

    def resend_state(self) -> bool:
        """The last forced state set again, to the flight software only (its answer is awaited); False if none."""
        if self._boundary_state is None:
            return False
        with self._to("fsw"):
            self._send_state(*self._boundary_state)
        return True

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
        landed_state = PHASE_ENCODING[self.phase].landed_state  # ON_GROUND exactly when landed; LANDING at the end
        send(mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed_state))
        send(mav.system_time_encode(self._epoch_us + max(0, s.t_us), ms))
        send(mav.local_position_ned_encode(ms, *s.pos_ned_m, *s.vel_ned_mps))

    def _send_refusal_count(self, s: VehicleState) -> None:
        """NAMED_VALUE_INT "SIM_RFSD" to both links: how many inbound packets the vehicle has refused."""
        self._autopilot.send(
            self._mav.named_value_int_encode(time_boot_ms(s.t_us), SIM_REFUSED_COUNT_NAME.encode(),
                                             clamp_int32(self.refused_total()))
        )

    # -- the ground station's streams ----------------------------------------------

    def _default_interval_us(self, msg_id: int) -> int:
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return int(round(self.params.home_period_s * 1e6))
        return int(round(1e6 / self.params.telemetry_rate_hz))

    def interval_us(self, msg_id: int) -> int:
        """The interval of a message the vehicle sends (-1: off, 0: not sent)."""
        if msg_id in STREAM_IDS:
            return self._intervals_us.get(msg_id, self._default_interval_us(msg_id))
        if msg_id in STATE_SET_IDS:
            return int(round(1e6 / self.params.state_rate_hz))
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return int(round(self.params.heartbeat_period_s * 1e6))
        return 0

    def _send_streams(self, t_us: int) -> None:
        """Each ground-station stream that is due, to the ground-station link only (vehicle time)."""
        with self._to("gcs"):
            for msg_id in STREAM_IDS:
                interval = self.interval_us(msg_id)
                if interval <= 0 or t_us < self._next_stream_us.get(msg_id, 0):
                    continue
                self._send_message(msg_id)
                self._next_stream_us[msg_id] = (t_us // interval + 1) * interval

    def _send_message(self, msg_id: int) -> bool:
        """Send the current value of a message the autopilot can give (False if it cannot, or not yet)."""
        s = self._state
        mav = self._mav
        send = self._autopilot.send
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            self._send_home()
            return True
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            send_autopilot_version(self._autopilot, VEHICLE_CAPABILITIES)
            return True
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            self._send_heartbeats()
            return True
        if s is None:
            return False
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self._send_global_position(s)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            present, enabled, health = self.sensor_bits()
            remaining = -1 if self._propellant_fraction is None else round(self._propellant_fraction * 100)
            loss = self._fsw.sequence.loss_fraction  # the flight-software link, as the vehicle receives it
            drop_cpct = round(10_000 * loss) if loss is not None else 0
            send(mav.sys_status_encode(present, enabled, health, 0, _UINT16_MAX, -1, remaining, drop_cpct,
                                       min(self.refused_total(), _UINT16_MAX), 0, 0, 0, 0))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
            if self._propellant_fraction is None:
                return False
            send(mav.battery_status_encode(0, mavlink2.MAV_BATTERY_FUNCTION_PROPULSION, mavlink2.MAV_BATTERY_TYPE_UNKNOWN,
                                           _INT16_MAX, [_UINT16_MAX] * 10, -1, -1, -1,
                                           round(self._propellant_fraction * 100), 0,
                                           mavlink2.MAV_BATTERY_CHARGE_STATE_OK))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = quat_to_euler(s.att_q_wxyz)
            send(mav.attitude_encode(time_boot_ms(s.t_us), roll, pitch, yaw, *self._rates))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_VFR_HUD:
            vn, ve, vd = s.vel_ned_mps
            _, _, yaw = quat_to_euler(s.att_q_wxyz)
            throttle = 0 if self._throttle_fraction is None else round(self._throttle_fraction * 100)
            send(mav.vfr_hud_encode(math.sqrt(vn * vn + ve * ve + vd * vd), math.hypot(vn, ve),
                                    round(math.degrees(yaw)) % 360, throttle,
                                    self.params.origin_alt_m - s.pos_ned_m[2], -vd))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            send(mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, PHASE_ENCODING[self.phase].landed_state))
        else:
            return False
        return True

    def _send_global_position(self, s: VehicleState) -> None:
        p = self.params
        n, e, d = s.pos_ned_m
        lat, lon = self._lat_lon(n, e)

        def cm_s(v: float) -> int:
            return max(-_INT16_MAX, min(_INT16_MAX, round(v * 100)))

        _, _, yaw = quat_to_euler(s.att_q_wxyz)
        hdg = round(math.degrees(yaw) * 100) % 36000
        self._autopilot.send(
            self._mav.global_position_int_encode(
                time_boot_ms(s.t_us),
                round(lat * 1e7),
                round(lon * 1e7),
                round((p.origin_alt_m - d) * 1000),
                round(-d * 1000),
                cm_s(s.vel_ned_mps[0]), cm_s(s.vel_ned_mps[1]), cm_s(s.vel_ned_mps[2]),
                hdg,
            )
        )

    def _lat_lon(self, n: float, e: float) -> tuple[float, float]:
        p = self.params
        lat0 = math.radians(p.origin_lat_deg)
        lat = p.origin_lat_deg + math.degrees(n / p.planet_radius_m)
        lon = p.origin_lon_deg + math.degrees(e / (p.planet_radius_m * max(math.cos(lat0), 1e-6)))
        return lat, (lon + 180.0) % 360.0 - 180.0

    def _send_home(self) -> None:
        """HOME_POSITION: the local origin on the surface datum (the reference of GLOBAL_POSITION_INT's relative_alt)."""
        p = self.params
        self._autopilot.send(
            self._mav.home_position_encode(round(p.origin_lat_deg * 1e7), round(p.origin_lon_deg * 1e7),
                                           round(p.origin_alt_m * 1000), 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0),
                                           0.0, 0.0, 0.0, max(0, self._t_us))
        )

    def sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) of the lander's subsystems as they are now.

        Present: the IMU, the radar altimeter and the Doppler velocity radar,
        attitude control, the descent and steering controllers, the engines,
        the pre-flight checks, and the AVGS (obstacle avoidance) once its
        HEARTBEAT has been heard. Enabled: the sensors always; the controllers
        and engines in flight; steering while the AVGS's setpoints are
        followed; the AVGS while its guidance is active. Healthy: everything
        without an error (MAVLink's 1 is healthy, present or not); the
        altimeter has an error while it gives no reading, the engines once the
        propellant is gone in flight, the AVGS in FALLBACK or when its
        HEARTBEAT is older than 3 s.
        """
        s = self._state
        phase = self.phase
        flying = phase not in (DescentPhase.PREFLIGHT, DescentPhase.LANDED)
        present = SENSOR_IMU | SENSOR_ALTIMETER | SENSOR_VELOCITY_RADAR | CONTROL_ATTITUDE | CONTROL_DESCENT \
            | CONTROL_STEERING | ENGINES | PREARM
        enabled = SENSOR_IMU | SENSOR_ALTIMETER | SENSOR_VELOCITY_RADAR | PREARM
        health = ALL_HEALTHY
        if flying:
            enabled |= CONTROL_ATTITUDE | CONTROL_DESCENT | ENGINES
            if self._propellant_fraction is not None and self._propellant_fraction <= 0.0:
                health &= ~ENGINES
        if phase is DescentPhase.GUIDED:
            enabled |= CONTROL_STEERING
        if s is None or s.alt_agl_m is None:
            health &= ~SENSOR_ALTIMETER
        hb = self._fsw_heartbeat
        if hb is not None:
            present |= AVOIDANCE
            if avgs_mode_active(hb.custom_mode):
                enabled |= AVOIDANCE
            age_s = self.fsw_heartbeat_age_s()
            if hb.custom_mode == AvgsMode.FALLBACK or (age_s is not None and age_s > _FSW_SILENT_S):
                health &= ~AVOIDANCE
        return present, enabled, health

    def send_status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        """A STATUSTEXT from the autopilot (simulator events), to both links; long texts in chunks."""
        chunks = split_status_text(text)
        text_id = 0
        if len(chunks) > 1:
            # Ids of their own, never the flight software's last: a ground station that keeps one chunk buffer
            # per system (MAVSDK) would otherwise join a relayed text to the original it follows.
            self._text_id = self._text_id % 0x7FFF + 1
            text_id = 0x8000 | self._text_id
            if text_id == self._fsw_text_id:
                self._text_id = self._text_id % 0x7FFF + 1
                text_id = 0x8000 | self._text_id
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
        wake_fds: Sequence[int] = (),
        resend: Callable[[], object] | None = None,
        resend_s: float = 0.05,
    ) -> bool:
        """Keep routing until the flight software has answered `cycle` at the boundary `t_us`.

        Only a marker of the flight software's identity answers, and only one
        for exactly this cycle and exactly this boundary (whole milliseconds;
        None leaves that side open). Markers for anything else are counted as
        stale and dropped: none of them stands for a later cycle. False after
        `timeout_s` of waiting (counted as a cycle timeout); the time `on_idle`
        takes does not count.

        The wait is woken by what it waits for, never by a poll period: a
        datagram on a link, or a byte on one of `wake_fds` (the camera
        server's, so a scan query is served as it arrives); `on_idle` runs at
        each wake for that work. `resend`, if given, is called each `resend_s`
        without an answer (the boundary's state again, for a link that loses
        datagrams: docs/reliability.md).
        """
        want_ms = None if t_us is None else time_boot_ms(t_us)
        start = self._clock()
        deadline = start + timeout_s
        next_resend = start + resend_s if resend is not None else math.inf

        def matches(m: CycleMarker) -> bool:
            return (cycle is None or m.cycle == cycle) and (want_ms is None or m.t_us // 1000 == want_ms)

        def answered() -> bool:
            while self._markers:
                m, commands = self._markers.popleft()
                if matches(m):
                    self._answered = m
                    self._answer_commands = commands
                    return True
                self._stale_markers += 1
                log.info("stale cycle marker %d at %d ms (waiting for %s at %s ms): dropped",
                         m.cycle, m.t_us // 1000, cycle, want_ms)
            return self._answered is not None and matches(self._answered)

        while not answered():
            now = self._clock()
            remaining = deadline - now
            if remaining <= 0:
                self._cycle_timeouts += 1
                return False
            if now >= next_resend and resend is not None:
                resend()
                self._resent_sets += 1
                next_resend = now + resend_s
            # the cap only keeps the wall-clock heartbeat going while vehicle time stands still
            self._receive(max(0.0, min(remaining, next_resend - now, _IDLE_WAIT_S)), wake_fds)
            if on_idle is not None:
                t_idle = self._clock()
                on_idle()
                # the caller's own work (rendering the cycle's scan) is not the flight software's lateness
                deadline += self._clock() - t_idle
        return True

    def _receive(self, timeout_s: float, wake_fds: Sequence[int] = ()) -> None:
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
                if wait_readable(endpoints, remaining, wake_fds):
                    got = self._read_all()
                    if wake_fds:
                        break  # perhaps the caller's descriptor: let it do its work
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
            self._fsw_rx_clock = self._clock()
            packet = bytes(msg.get_msgbuf())
            self._tlog_write(packet, TLOG_LINK_FSW)
            if self._gcs is not None:
                self._gcs.forward(packet, authentic=True)  # the flight software's, as this link checked it
                self._forwarded += 1
            self._serve_safely(msg, "fsw")
            typed = self._decode_safely("fsw", msg)
            if typed is not None:
                self._inbox.append(typed)
                if isinstance(typed, StatusText) and self._gcs is not None and self.params.relay_fsw_text:
                    with self._to("gcs"):  # the decisions, also as the autopilot's own texts
                        self.send_status_text(typed.text, typed.severity)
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
                self._serve_safely(msg, "gcs")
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
            self._fsw_text_id = int(msg.id)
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
            self._markers.append((marker, self._commands))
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
        ax = ay = 0.0
        if not msg.type_mask & (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE):
            ax, ay = float(msg.afx), float(msg.afy)  # the bias's decay (the acceleration feed-forward)
            if not (math.isfinite(ax) and math.isfinite(ay)) or math.hypot(ax, ay) > self.params.max_bias_decay_mps2:
                self._refuse(link, "range", msg)
                return None
        _log_claimed_time("SET_POSITION_TARGET_LOCAL_NED", int(msg.time_boot_ms) * 1000, self._t_us)
        bias = BiasVelocity(self._t_us, (vx, vy), (ax, ay))
        self._commands = _replace(self._commands, bias_velocity=bias)
        return bias

    def _serve_safely(self, msg: Any, link: str) -> None:
        try:
            self._serve(msg, link)
        except Exception as exc:  # noqa: BLE001 - one request must never stop the simulator
            self._refuse(link, "decode_error", msg)
            log.warning("%s from %d/%d could not be answered: %s", msg.get_type(), msg.get_srcSystem(),
                        msg.get_srcComponent(), exc)

    def _own_components(self) -> set[int]:
        p = self.params
        return {p.autopilot_component_id, p.gimbal_component_id, p.camera_component_id} - {0}

    def _serve(self, msg: Any, link: str) -> None:
        """Answer what the link's sender asks of the vehicle's components, on that link.

        Requests for the flight software's component are its own to answer
        (the router passes them on); those for component 0 are answered once,
        by the autopilot.
        """
        kind = msg.get_type()
        p = self.params
        ap = p.autopilot_component_id
        with self._to(link):
            if kind == "TIMESYNC":
                if msg.tc1 == 0:
                    self._served[link]["timesync"] += 1
                    self._autopilot.send(self._mav.timesync_encode(max(1, self._t_us * 1000), msg.ts1))
                return
            if kind in COMMAND_KINDS:
                cmd = command_of(msg)
                if cmd is not None and addressed(cmd, p.system_id, self._own_components()):
                    self._served[link]["command"] += 1
                    self._answer_command(cmd)
                return
            if self._param_service.for_us(msg):
                self._answer_param(msg, link)
                return
            if is_ping_request(msg, p.system_id, ap):
                self._served[link]["ping"] += 1
                answer_ping(self._autopilot, msg)
                return
            if is_ftp_request(msg, p.system_id, ap, broadcast=True):
                self._served[link]["ftp"] += 1
                refuse_ftp(self._autopilot, msg)
                return
            if kind.startswith("MISSION_") and int(getattr(msg, "target_system", -1)) in (0, p.system_id) \
                    and int(getattr(msg, "target_component", -1)) in (0, ap):
                self._answer_mission(msg, kind, link)

    def _answer_param(self, msg: Any, link: str) -> None:
        """The PARAM protocol on the autopilot; a set only from the flight software or an authorised ground station."""
        if link == "fsw":
            authorised = True  # only the flight software's identity reaches here on that link
        else:
            authorised = self._gcs is not None and (self._gcs.authenticated(msg) or self.params.gcs_param_set)
        in_flight = self._state is None or not self._state.landed
        out = self._param_service.handle(msg, authorised=authorised, in_flight=in_flight)
        if out is None:
            return
        self._served[link][f"param_{out.kind}"] += 1
        if out.refusal is not None:
            self._refuse(link, out.refusal.value, msg)
            log.warning("%s link: %s refused: %s", link, msg.get_type(), out.why)
            if (msg.get_type() == "PARAM_SET" and out.refusal is not SetRefusal.UNKNOWN
                    and self._refusal_texts.allow()):
                self.send_status_text(f"PARAM_SET refused: {out.why}", Severity.WARNING)
        elif out.change is not None:
            self.params = self._param_table.params
            c = out.change
            log.info("%s link: parameter %s set to %s (was %s)", link, c.name, c.new, c.old)
            self.send_status_text(f"parameter {c.name} = {c.new} {c.unit}".rstrip())

    def _answer_mission(self, msg: Any, kind: str, link: str) -> None:
        """The mission protocol of a vehicle that flies no mission: an empty list, and no uploads."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", 0)) & 0xFF
        mav = self._mav
        if kind == "MISSION_REQUEST_LIST":
            self._autopilot.send(mav.mission_count_encode(src[0], src[1], 0, mission_type))
        elif kind == "MISSION_COUNT":
            result = mavlink2.MAV_MISSION_ACCEPTED if int(msg.count) == 0 else mavlink2.MAV_MISSION_UNSUPPORTED
            self._autopilot.send(mav.mission_ack_encode(src[0], src[1], result, mission_type))
        elif kind == "MISSION_CLEAR_ALL":
            self._autopilot.send(mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_ACCEPTED, mission_type))
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            self._autopilot.send(mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_INVALID_SEQUENCE,
                                                        mission_type))
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._autopilot.send(mav.mission_ack_encode(src[0], src[1], mavlink2.MAV_MISSION_UNSUPPORTED, mission_type))
        else:
            return
        self._served[link]["mission"] += 1

    def _answer_command(self, cmd: Command) -> None:
        """COMMAND_ACK (and what was asked for) from the component addressed; the autopilot for component 0."""
        p = self.params
        camera_info = (
            cmd.command == mavlink2.MAV_CMD_REQUEST_CAMERA_INFORMATION
            or (cmd.command == mavlink2.MAV_CMD_REQUEST_MESSAGE
                and requested_message_id(cmd) == mavlink2.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        )
        if camera_info and self._camera is not None and cmd.target_component in (0, p.camera_component_id):
            cam = self._camera
            send_ack(cam, cmd, mavlink2.MAV_RESULT_ACCEPTED)
            w, h = p.camera_resolution_px
            nan = float("nan")
            cam.send(
                cam.mav.camera_information_encode(
                    time_boot_ms(self._t_us), list(b"AVGS".ljust(32, b"\0")), list(b"image dissector (sim)".ljust(32, b"\0")),
                    0, nan, nan, nan, w, h, 0, 0, 0, b"", p.gimbal_component_id, 0,
                )
            )
            return
        if cmd.target_component not in (0, p.autopilot_component_id):
            comp = self._gimbal if cmd.target_component == p.gimbal_component_id else self._camera
            send_ack(comp or self._autopilot, cmd, mavlink2.MAV_RESULT_UNSUPPORTED)
            return
        ap = self._autopilot
        if cmd.command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            wanted = requested_message_id(cmd)
            can = wanted is not None and (wanted in (*STREAM_IDS, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                     mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
                                                     mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE))
            if not can or wanted is None:
                send_ack(ap, cmd, mavlink2.MAV_RESULT_DENIED)
            elif (self._state is None and wanted not in (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
                                                         mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                         mavlink2.MAVLINK_MSG_ID_HEARTBEAT)) or (
                    wanted == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS and self._propellant_fraction is None):
                send_ack(ap, cmd, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED)  # nothing to tell yet
            else:
                send_ack(ap, cmd, mavlink2.MAV_RESULT_ACCEPTED)
                self._send_message(wanted)
        elif cmd.command == mavlink2.MAV_CMD_GET_HOME_POSITION:
            send_ack(ap, cmd, mavlink2.MAV_RESULT_ACCEPTED)
            self._send_home()
        elif cmd.command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            send_ack(ap, cmd, mavlink2.MAV_RESULT_ACCEPTED)
            send_autopilot_version(ap, VEHICLE_CAPABILITIES)
        elif cmd.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            send_ack(ap, cmd, self._set_interval(cmd))
        elif cmd.command == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            wanted = requested_message_id(cmd)
            if wanted is None:
                send_ack(ap, cmd, mavlink2.MAV_RESULT_DENIED)
            else:
                send_ack(ap, cmd, mavlink2.MAV_RESULT_ACCEPTED)
                ap.send(self._mav.message_interval_encode(wanted, self.interval_us(wanted)))
        elif cmd.command in (mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM):
            send_ack(ap, cmd, mavlink2.MAV_RESULT_DENIED)  # the descent flies itself: no mode or arming from outside
        else:
            send_ack(ap, cmd, mavlink2.MAV_RESULT_UNSUPPORTED)

    def _set_interval(self, cmd: Command) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL for a ground-station stream; from the flight software, for its state set.

        The flight software may ask for LOCAL_POSITION_NED (the state set) at
        every slot (0, the default rate) or only at the cycle boundaries (-1);
        the state set's rate is not a ground station's to change.
        """
        wanted = requested_message_id(cmd)
        raw = cmd.param(2)
        if (wanted == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED and self._is_fsw(*cmd.source)
                and self.params.fsw_state_at_boundary):
            if raw not in (0, -1):
                return int(mavlink2.MAV_RESULT_DENIED)
            every_slot = raw == 0
            if self._fsw_state_at_boundary == every_slot:
                log.info("state set to the flight software %s, as it asked",
                         "at every slot" if every_slot else "at the cycle boundaries only")
            self._fsw_state_at_boundary = not every_slot
            return int(mavlink2.MAV_RESULT_ACCEPTED)
        if wanted is None or wanted not in STREAM_IDS or not math.isfinite(raw):
            return int(mavlink2.MAV_RESULT_DENIED)
        if raw == 0:
            self._intervals_us.pop(wanted, None)
        elif raw == -1:
            self._intervals_us[wanted] = -1
        elif MIN_STREAM_INTERVAL_US <= raw <= MAX_STREAM_INTERVAL_US:
            self._intervals_us[wanted] = int(raw)
        else:
            return int(mavlink2.MAV_RESULT_DENIED)
        self._next_stream_us.pop(wanted, None)
        return int(mavlink2.MAV_RESULT_ACCEPTED)

    # -- views -----------------------------------------------------------------

    @property
    def commands(self) -> FswCommands:
        """The newest command of each kind received so far."""
        return self._commands

    @property
    def answer_commands(self) -> FswCommands:
        """The commands as they stood when the last awaited cycle marker arrived (what that answer brought;
        lockstep: what arrives after it, such as a copy sent again, waits for the next cycle)."""
        return self._answer_commands

    def forget_gimbal_command(self) -> None:
        """Forget the gimbal command received so far (lockstep: a cycle's answer brings its own, if any)."""
        self._commands = dataclasses.replace(self._commands, gimbal=None)

    @property
    def last_cycle_marker(self) -> CycleMarker | None:
        """The newest cycle marker of the flight software (whatever cycle it is for)."""
        return self._last_marker

    def power_off(self) -> None:
        """HEARTBEAT with system_status MAV_STATE_POWEROFF from every component, now and from now on: the
        landing is over and no cycle will be sent again (the flight software need not wait to answer one)."""
        self._powered_off = True
        self._send_heartbeats()

    @property
    def fsw_powered_off(self) -> bool:
        """The flight software's newest HEARTBEAT said MAV_STATE_POWEROFF: it sends nothing more to route."""
        hb = self._fsw_heartbeat
        return hb is not None and hb.system_status == mavlink2.MAV_STATE_POWEROFF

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
        extra = {"cycle_timeouts": self._cycle_timeouts, "resent_state_sets": self._resent_sets,
                 "tlog_records": self._tlog.count if self._tlog else 0,
                 "stale_markers": self._stale_markers, "refused_total": self.refused_total(),
                 "refusal_texts_suppressed": self._refusal_texts.suppressed}
        for link, served in self._served.items():
            extra.update({f"{link}_served_{k}": v for k, v in sorted(served.items())})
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

    def link_quality(self) -> dict[str, Any]:
        """The flight software's packets received and lost on its link (sequence gaps), and the state sets re-sent."""
        return {**self._fsw.sequence.to_json(), "resent_state_sets": self._resent_sets,
                "cycle_timeouts": self._cycle_timeouts}

    def fsw_silent_s(self) -> float | None:
        """Seconds (local clock) since the last accepted packet of the flight software (None before the first)."""
        return None if self._fsw_rx_clock is None else self._clock() - self._fsw_rx_clock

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
