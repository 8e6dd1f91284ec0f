"""What the simulated vehicle shows and answers a ground station: modes, health, streams, commands, parameters.

The vehicle endpoint is real (`VehicleLink` over UDP on loopback). Two plain
sockets stand for the ground station (its link is `udpout` to one) and for
the flight software (`udpin` admits it on its HEARTBEAT). What they receive
is decoded by pymavlink, and the vehicle's modes with the decoder MAVProxy
uses. Nothing a ground station asks may change what the flight software
gets; only an authorised PARAM_SET changes anything.
"""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.messages import StatusTextAssembler
from avgs_fsw.link.modes import AvgsMode
from avgs_fsw.link.param_table import from_wire, to_wire
from avgs_fsw.link.services import FTP_OPCODE_NAK
from sim_bridge.link.mavlink_vehicle import (
    ALL_HEALTHY,
    AVOIDANCE,
    SENSOR_ALTIMETER,
    SENSOR_VELOCITY_RADAR,
    STREAM_IDS,
    VehicleLink,
    VehicleLinkParams,
)
from sim_bridge.link.vehicle_params import VEHICLE_PARAM_SPECS

pytestmark = pytest.mark.timeout(60)

GCS_KEY = bytes(range(50, 82))
GCS = (255, 190)
FSW = (1, 196)


@pytest.fixture(autouse=True)
def _state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path / "state"))


def _state(t_us: int, *, alt_m: float = 800.0, landed: bool = False, agl: bool = True) -> VehicleState:
    return VehicleState(t_us=t_us, pos_ned_m=(10.0, -20.0, -alt_m), vel_ned_mps=(3.0, 4.0, 0.0 if landed else 40.0),
                        att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=alt_m if agl else None, landed=landed)


class _Peer:
    """A plain socket and a pymavlink decoder: one side of one of the vehicle's links."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.got: list[Any] = []

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def read(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            self.got.extend(m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")

    def of(self, kind: str, src: tuple[int, int] | None = None) -> list[Any]:
        return [m for m in self.got if m.get_type() == kind
                and (src is None or (m.get_srcSystem(), m.get_srcComponent()) == src)]

    def texts(self, src: tuple[int, int]) -> list[str]:
        joined = StatusTextAssembler()
        out = [joined.add(src, m.id, m.chunk_seq, m.text) for m in self.of("STATUSTEXT", src)]
        return [t for t in out if t is not None]


class _Rig:
    """A vehicle with a ground station and (once `join_fsw`) a flight software on its links."""

    def __init__(self, gcs_key: bytes | None = None, **params: Any) -> None:
        self.gcs = _Peer()
        self.fsw = _Peer()
        self.key = gcs_key
        self.sim = VehicleLink("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{self.gcs.port}",
                               params=VehicleLinkParams(**params), gcs_signing_key=gcs_key)
        self.t_us = 0

    def mav(self, src: tuple[int, int] = GCS, signed: bool = False) -> Any:
        mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        if signed:
            assert self.key is not None
            mav.signing.secret_key = self.key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = int((time.time() - 1420070400.0) * 100_000)
        return mav

    def _deliver(self, peer: _Peer, port: int, packets: list[bytes], seen: Callable[[], int]) -> None:
        want = seen() + len(packets)
        for p in packets:
            peer.sock.sendto(p, ("127.0.0.1", port))
        deadline = time.monotonic() + 5.0
        while seen() < want:
            self.sim.pump(0.01)
            assert time.monotonic() < deadline, "the vehicle did not read what was sent"

    def from_gcs(self, *packets: bytes) -> None:
        t = self.sim.gcs_transport
        assert t is not None and t.local_address is not None
        self._deliver(self.gcs, t.local_address[1], list(packets),
                      lambda: self.sim.stats.extra["gcs_rx_packets"] + self.sim.stats.extra["gcs_rx_bad"])

    def from_fsw(self, *packets: bytes) -> None:
        addr = self.sim.fsw_transport.local_address
        assert addr is not None
        self._deliver(self.fsw, addr[1], list(packets), lambda: self.sim.stats.rx_packets + self.sim.stats.rx_bad)

    def join_fsw(self, mode: AvgsMode = AvgsMode.UNKNOWN) -> None:
        m = self.mav(FSW)
        self.from_fsw(m.heartbeat_encode(18, 8, 0, int(mode), 4).pack(m))

    def fly(self, seconds: float, **state: Any) -> None:
        """Publish states at 50 Hz of vehicle time for `seconds`."""
        for _ in range(int(round(seconds * 50))):
            self.t_us += 20_000
            self.sim.publish_state(_state(self.t_us, **state), propellant_fraction=0.4, throttle_fraction=0.55)
            self.sim.pump(0.0)
            self.gcs.read()
            self.fsw.read()

    def settle(self, until: Callable[[], bool] | None = None, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self.sim.pump(0.005)
            self.gcs.read()
            self.fsw.read()
            if until is None:
                if time.monotonic() > deadline - timeout_s + 0.1:
                    return
            elif until():
                return
            assert time.monotonic() < deadline, "not answered"

    def close(self) -> None:
        self.sim.close()
        self.gcs.sock.close()
        self.fsw.sock.close()


@pytest.fixture
def rig() -> Iterator[_Rig]:
    r = _Rig()
    yield r
    r.close()


def _mode(hb: Any) -> str:
    return str(mavutil.mode_string_v10(hb))


# ---------------------------------------------------------------------------
# modes and health


def test_the_descent_phases_are_flight_modes_a_ground_station_names(rig: _Rig) -> None:
    rig.join_fsw()
    rig.fly(1.0)
    rig.settle(lambda: bool(rig.gcs.of("HEARTBEAT", (1, 1))))
    hb = rig.gcs.of("HEARTBEAT", (1, 1))[-1]
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and hb.type == mavlink2.MAV_TYPE_ROCKET
    assert _mode(hb) == "MISSION" and hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    fsw = rig.mav(FSW)
    rig.from_fsw(fsw.set_position_target_local_ned_encode(0, 1, 1, 1, 3559, 0, 0, 0, 2.0, 0.0, 0, 0, 0, 0, 0, 0)
                 .pack(fsw))
    rig.fly(1.0)
    assert rig.sim.phase.name == "GUIDED"
    rig.settle(lambda: _mode(rig.gcs.of("HEARTBEAT", (1, 1))[-1]) == "OFFBOARD")
    rig.fly(1.0, alt_m=10.0)
    rig.settle(lambda: _mode(rig.gcs.of("HEARTBEAT", (1, 1))[-1]) == "LAND")
    ess = rig.gcs.of("EXTENDED_SYS_STATE")[-1]
    assert ess.landed_state == mavlink2.MAV_LANDED_STATE_LANDING
    rig.fly(1.0, alt_m=0.3, landed=True)
    rig.settle(lambda: rig.gcs.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND)
    hb = rig.gcs.of("HEARTBEAT", (1, 1))[-1]
    assert _mode(hb) == "LAND" and not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    # the flight software gets the same landed states: LANDING is in the air for it
    assert {m.landed_state for m in rig.fsw.of("EXTENDED_SYS_STATE")} >= {
        mavlink2.MAV_LANDED_STATE_IN_AIR, mavlink2.MAV_LANDED_STATE_LANDING, mavlink2.MAV_LANDED_STATE_ON_GROUND}


def test_sys_status_shows_the_subsystems_as_they_are(rig: _Rig) -> None:
    rig.fly(1.0)
    rig.settle(lambda: bool(rig.gcs.of("SYS_STATUS")))
    s = rig.gcs.of("SYS_STATUS")[-1]
    imu = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    for bit in (imu, SENSOR_ALTIMETER, SENSOR_VELOCITY_RADAR, mavlink2.MAV_SYS_STATUS_PREARM_CHECK):
        assert s.onboard_control_sensors_present & bit == bit and s.onboard_control_sensors_enabled & bit == bit
    assert s.onboard_control_sensors_health == ALL_HEALTHY
    assert s.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_GEOFENCE  # no fence, so no false breach
    assert not s.onboard_control_sensors_present & (mavlink2.MAV_SYS_STATUS_SENSOR_GPS
                                                    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | AVOIDANCE)
    assert not s.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER  # there is none
    assert s.battery_remaining == 40 and s.voltage_battery == 65535 and s.current_battery == -1
    rig.fly(1.0, agl=False)  # the radar altimeter gives no reading: its error shows
    rig.join_fsw(AvgsMode.TRACK)
    n = len(rig.gcs.of("SYS_STATUS"))
    rig.fly(1.0, agl=False)
    rig.settle(lambda: len(rig.gcs.of("SYS_STATUS")) > n)
    s = rig.gcs.of("SYS_STATUS")[-1]
    assert not s.onboard_control_sensors_health & SENSOR_ALTIMETER
    assert s.onboard_control_sensors_present & AVOIDANCE and s.onboard_control_sensors_enabled & AVOIDANCE
    assert s.onboard_control_sensors_health & AVOIDANCE
    rig.join_fsw(AvgsMode.FALLBACK)
    n = len(rig.gcs.of("SYS_STATUS"))
    rig.fly(1.0)
    rig.settle(lambda: len(rig.gcs.of("SYS_STATUS")) > n)
    assert not rig.gcs.of("SYS_STATUS")[-1].onboard_control_sensors_health & AVOIDANCE


def test_the_ground_station_streams_go_to_the_ground_station_only(rig: _Rig) -> None:
    rig.join_fsw()
    rig.fly(2.0)
    rig.settle()
    for msg_id in STREAM_IDS:
        name = mavlink2.mavlink_map[msg_id].msgname
        assert rig.gcs.of(name), name
        assert not rig.fsw.of(name), f"{name} reached the flight software"
    assert rig.fsw.of("LOCAL_POSITION_NED") and rig.fsw.of("NAMED_VALUE_INT")  # the state set and SIM_RFSD do
    order = [m.get_type() for m in rig.gcs.got if m.get_type() in ("BATTERY_STATUS", "SYS_STATUS")]
    assert order[0] == "BATTERY_STATUS"  # MAVSDK reads SYS_STATUS's unknown voltage until it has one
    b = rig.gcs.of("BATTERY_STATUS")[-1]
    assert (b.battery_function, b.battery_remaining, b.voltages[0]) == (mavlink2.MAV_BATTERY_FUNCTION_PROPULSION, 40, 65535)
    home = rig.gcs.of("HOME_POSITION")[-1]
    p = VehicleLinkParams()
    assert (home.latitude, home.longitude, home.altitude) == (round(p.origin_lat_deg * 1e7), round(p.origin_lon_deg * 1e7), 0)
    hud = rig.gcs.of("VFR_HUD")[-1]
    assert (hud.groundspeed, hud.climb, hud.throttle, hud.alt) == pytest.approx((5.0, -40.0, 55, 800.0))
    att = rig.gcs.of("ATTITUDE")[-1]
    assert (att.roll, att.pitch, att.yaw) == (0.0, 0.0, 0.0)


def test_message_intervals_change_the_ground_station_streams_and_never_the_state_set(rig: _Rig) -> None:
    rig.join_fsw()
    gcs = rig.mav()
    cl = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    rig.from_gcs(gcs.command_long_encode(1, 1, cl, 0, 30, 100_000, 0, 0, 0, 0, 0).pack(gcs),   # ATTITUDE at 10 Hz
                 gcs.command_long_encode(1, 1, cl, 0, 74, -1, 0, 0, 0, 0, 0).pack(gcs),        # VFR_HUD off
                 gcs.command_long_encode(1, 1, cl, 0, 32, 1000, 0, 0, 0, 0, 0).pack(gcs),      # LOCAL_POSITION_NED: no
                 gcs.command_long_encode(1, 1, cl, 0, 30, float("nan"), 0, 0, 0, 0, 0).pack(gcs),
                 gcs.command_long_encode(1, 1, mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0).pack(gcs))
    rig.settle(lambda: len(rig.gcs.of("COMMAND_ACK")) >= 5)
    assert [a.result for a in rig.gcs.of("COMMAND_ACK")] == [0, 0, mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_DENIED, 0]
    assert rig.gcs.of("MESSAGE_INTERVAL")[0].interval_us == 100_000
    rig.fly(2.0)
    rig.settle()
    assert 19 <= len(rig.gcs.of("ATTITUDE")) <= 21  # 2 s of vehicle time at 10 Hz
    assert not rig.gcs.of("VFR_HUD")
    assert 99 <= len(rig.fsw.of("LOCAL_POSITION_NED")) <= 101  # the flight software's 50 Hz, as before


def test_every_command_to_the_vehicle_or_to_component_0_is_acknowledged(rig: _Rig) -> None:
    rig.fly(0.2)
    gcs = rig.mav()
    rm = mavlink2.MAV_CMD_REQUEST_MESSAGE
    rig.from_gcs(
        gcs.command_long_encode(1, 1, rm, 0, 242, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_int_encode(1, 0, 0, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(0, 0, rm, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 1, rm, 0, 32, 0, 0, 0, 0, 0, 0).pack(gcs),     # a state-set message: not on request
        gcs.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 154, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 196, rm, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs),  # the flight software's to answer
        gcs.command_long_encode(7, 1, rm, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs),    # another system
    )
    rig.settle(lambda: len(rig.gcs.of("COMMAND_ACK")) >= 7)
    rig.settle()
    acks = [(a.get_srcComponent(), a.command, a.result, a.target_system, a.target_component)
            for a in rig.gcs.of("COMMAND_ACK")]
    assert acks == [(1, rm, 0, 255, 190), (1, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 255, 190), (1, rm, 0, 255, 190),
                    (1, rm, mavlink2.MAV_RESULT_DENIED, 255, 190),
                    (1, mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_DENIED, 255, 190),
                    (1, 31337, mavlink2.MAV_RESULT_UNSUPPORTED, 255, 190),
                    (154, mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_UNSUPPORTED, 255, 190)]
    assert len(rig.gcs.of("HOME_POSITION")) >= 2
    version = rig.gcs.of("AUTOPILOT_VERSION")[0]
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP


def test_mission_ping_and_ftp_have_answers(rig: _Rig) -> None:
    rig.fly(0.2)
    gcs = rig.mav()
    header = struct.pack("<HBBBBBBI", 9, 0, 4, 0, 0, 0, 0, 0)
    rig.from_gcs(gcs.mission_request_list_encode(1, 1, 0).pack(gcs),
                 gcs.mission_request_list_encode(1, 1, 1).pack(gcs),
                 gcs.mission_count_encode(1, 1, 5, 0).pack(gcs),
                 gcs.mission_clear_all_encode(1, 1, 0).pack(gcs),
                 gcs.mission_request_int_encode(1, 1, 0, 0).pack(gcs),
                 gcs.ping_encode(1234, 3, 0, 0).pack(gcs),
                 gcs.file_transfer_protocol_encode(0, 1, 1, list(header.ljust(251, b"\0"))).pack(gcs),
                 gcs.file_transfer_protocol_encode(0, 0, 0, list(header.ljust(251, b"\0"))).pack(gcs))  # MAVProxy's first
    rig.settle(lambda: bool(rig.gcs.of("PING")) and len(rig.gcs.of("FILE_TRANSFER_PROTOCOL")) >= 2
               and len(rig.gcs.of("MISSION_ACK")) >= 3)
    assert [(c.count, c.mission_type) for c in rig.gcs.of("MISSION_COUNT")] == [(0, 0), (0, 1)]
    assert [a.type for a in rig.gcs.of("MISSION_ACK")] == [
        mavlink2.MAV_MISSION_UNSUPPORTED, mavlink2.MAV_MISSION_ACCEPTED, mavlink2.MAV_MISSION_INVALID_SEQUENCE]
    ping = rig.gcs.of("PING")[0]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (1234, 3, 255, 190)
    ftp = rig.gcs.of("FILE_TRANSFER_PROTOCOL")[0]
    assert struct.unpack("<HBB", bytes(ftp.payload[:4])) == (10, 0, FTP_OPCODE_NAK)


# ---------------------------------------------------------------------------
# parameters


def _values(peer: _Peer) -> dict[str, float | int]:
    return {m.param_id: from_wire(m.param_value, m.param_type) for m in peer.of("PARAM_VALUE", (1, 1))}  # type: ignore[misc]


def _set(mav: Any, name: str, value: float, type_: int = 9) -> bytes:
    return bytes(mav.param_set_encode(1, 1, name.encode(), value if type_ == 9 else to_wire(int(value), type_), type_)
                 .pack(mav))  # type: ignore[arg-type]


def test_the_vehicle_lists_its_settings(rig: _Rig) -> None:
    gcs = rig.mav()
    rig.from_gcs(gcs.param_request_list_encode(1, 0).pack(gcs))  # component 0: all components answer
    rig.settle(lambda: len(rig.gcs.of("PARAM_VALUE")) >= len(VEHICLE_PARAM_SPECS))
    got = _values(rig.gcs)
    assert list(got) == [s.name for s in VEHICLE_PARAM_SPECS]
    p = VehicleLinkParams()
    assert got["SIM_TELEM_HZ"] == pytest.approx(p.telemetry_rate_hz) and got["SIM_GCS_STEER"] == 0
    assert got["SIM_FSW_COMPID"] == 196


def test_an_unsigned_ground_station_cannot_set_the_vehicle_s_parameters(rig: _Rig) -> None:
    rig.fly(0.2)
    gcs = rig.mav()
    rig.from_gcs(_set(gcs, "SIM_TELEM_HZ", 20.0))
    rig.settle(lambda: bool(rig.gcs.of("PARAM_ERROR")) and bool(rig.gcs.texts((1, 1))))
    assert rig.gcs.of("PARAM_ERROR")[0].error == mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED
    assert _values(rig.gcs) == {"SIM_TELEM_HZ": 4.0} and rig.sim.params.telemetry_rate_hz == 4.0
    assert "not authorised" in rig.gcs.texts((1, 1))[0]
    assert rig.sim.integrity()["gcs_link"]["refused"] == {"param_unauthorised": 1}


def test_with_gcs_param_set_the_ground_station_sets_what_may_change_and_nothing_else() -> None:
    rig = _Rig(gcs_param_set=True)
    try:
        rig.fly(0.2)
        gcs = rig.mav()
        rig.from_gcs(_set(gcs, "SIM_TELEM_HZ", 10.0), _set(gcs, "SIM_STATE_HZ", 10.0),
                     _set(gcs, "SIM_GCS_STEER", 1, 2), _set(gcs, "SIM_TELEM_HZ", 1e6),
                     _set(gcs, "SIM_ORIGIN_ALT", 1e30))  # would overflow GLOBAL_POSITION_INT's alt and stop the vehicle
        rig.settle(lambda: len(rig.gcs.of("PARAM_VALUE")) >= 5)
        errors = [(e.param_id, e.error) for e in rig.gcs.of("PARAM_ERROR")]
        assert errors == [("SIM_STATE_HZ", mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED),  # not in flight
                          ("SIM_GCS_STEER", mavlink2.MAV_PARAM_ERROR_READ_ONLY),
                          ("SIM_TELEM_HZ", mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE),
                          ("SIM_ORIGIN_ALT", mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)]
        assert rig.sim.params.telemetry_rate_hz == 10.0 and rig.sim.params.state_rate_hz == 50.0
        assert rig.sim.params.gcs_steering is False
        n = len(rig.gcs.of("GLOBAL_POSITION_INT"))
        rig.fly(1.0)
        rig.settle()
        assert 9 <= len(rig.gcs.of("GLOBAL_POSITION_INT")) - n <= 11  # the new rate, 10 Hz of vehicle time
    finally:
        rig.close()


def test_a_ground_station_signing_with_its_key_may_set_and_the_flight_software_may_always() -> None:
    rig = _Rig(gcs_key=GCS_KEY)
    try:
        rig.fly(0.2)
        rig.from_gcs(_set(rig.mav(signed=True), "SIM_HB_PERIOD", 0.5))
        rig.join_fsw()
        rig.from_fsw(_set(rig.mav(FSW), "SIM_ORIGIN_LAT", 10.0))
        rig.settle(lambda: len(rig.gcs.of("PARAM_VALUE")) >= 1 and len(rig.fsw.of("PARAM_VALUE")) >= 1)
        assert rig.sim.params.heartbeat_period_s == 0.5 and rig.sim.params.origin_lat_deg == pytest.approx(10.0)
        assert not rig.gcs.of("PARAM_ERROR") and not rig.fsw.of("PARAM_ERROR")
    finally:
        rig.close()


# ---------------------------------------------------------------------------
# the flight software's texts


def test_the_flight_software_s_texts_are_repeated_as_the_autopilot_s_for_the_ground_station(rig: _Rig) -> None:
    rig.join_fsw()
    fsw = rig.mav(FSW)
    text = "AVGS alt 938 m: site 0,0 at N 15.0 E 182.0, bias 16.1 m/s"  # two chunks
    rig.from_fsw(fsw.statustext_encode(6, text[:50].encode(), 1, 0).pack(fsw),
                 fsw.statustext_encode(6, text[50:].encode(), 1, 1).pack(fsw))
    rig.settle(lambda: bool(rig.gcs.texts((1, 1))))
    assert rig.gcs.texts(FSW) == [text] and rig.gcs.texts((1, 1)) == [text]
    relayed = rig.gcs.of("STATUSTEXT", (1, 1))
    assert all(m.id != 1 for m in relayed)  # its own chunk ids: a one-buffer client (MAVSDK) keeps them apart
    assert not rig.fsw.of("STATUSTEXT", (1, 1))  # the flight software does not get its own text back


def test_the_relay_can_be_turned_off() -> None:
    rig = _Rig(relay_fsw_text=False)
    try:
        rig.join_fsw()
        fsw = rig.mav(FSW)
        rig.from_fsw(fsw.statustext_encode(6, b"AVGS hello", 0, 0).pack(fsw))
        rig.settle(lambda: bool(rig.gcs.texts(FSW)))
        rig.settle()
        assert rig.gcs.texts((1, 1)) == []
    finally:
        rig.close()
