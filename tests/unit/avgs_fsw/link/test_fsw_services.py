"""What the AVGS component answers ground stations: parameters, commands, ping, FTP, its mode in the HEARTBEAT.

The flight software's link is real (`FswLink` over UDP on loopback); a plain
socket stands where the vehicle's router is, and what it sends is packed by
pymavlink wearing a ground station's identity (or the vehicle's), as the
router would pass it on. Each defence has its attack: a set from a sender
that may not set, a set outside the limits, a set in flight of what may not
change in flight, a flood of list requests, malformed values.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.guidance import GuidanceParams
from avgs_fsw.link.mavlink import FswLink, FswLinkParams
from avgs_fsw.link.messages import StatusTextAssembler
from avgs_fsw.link.modes import AvgsMode
from avgs_fsw.link.param_table import (
    GUIDANCE_PARAM_SPECS,
    ParamType,
    from_wire,
    guidance_param_table,
    to_wire,
)
from avgs_fsw.link.services import FTP_ERROR_UNKNOWN_COMMAND, FTP_OPCODE_NAK

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))
GCS = (255, 190)


@pytest.fixture(autouse=True)
def _state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path / "state"))


class _Clock:
    """The link's local clock: real time plus an offset a test moves on."""

    def __init__(self, frozen: bool = False) -> None:
        self.offset_s = 0.0
        self._frozen_at = time.monotonic() if frozen else None

    def __call__(self) -> float:
        base = self._frozen_at if self._frozen_at is not None else time.monotonic()
        return base + self.offset_s


class _Router:
    """The vehicle's side of the flight software's link: a socket, encoders, and what came back."""

    def __init__(self, key: bytes | None = None, clock: _Clock | None = None, **params: Any) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.key = key
        self.fsw = FswLink(f"udpout:127.0.0.1:{self.sock.getsockname()[1]}", params=FswLinkParams(**params),
                           signing_key=key, clock=clock or time.monotonic)
        self.table = guidance_param_table(GuidanceParams())
        self.fsw.serve_params(self.table)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.got: list[Any] = []

    def mav(self, src: tuple[int, int] = GCS, signed: bool | None = None) -> Any:
        mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        if signed if signed is not None else self.key is not None:
            assert self.key is not None
            mav.signing.secret_key = self.key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = int((time.time() - 1420070400.0) * 100_000)
        return mav

    def send(self, *packets: bytes) -> None:
        addr = self.fsw.transport.local_address
        assert addr is not None
        want = self.fsw.stats.rx_packets + self.fsw.stats.rx_bad + len(packets)
        for p in packets:
            self.sock.sendto(p, addr)
        deadline = time.monotonic() + 5.0
        while self.fsw.stats.rx_packets + self.fsw.stats.rx_bad < want:
            self.fsw.poll(0.0)
            assert time.monotonic() < deadline, "the flight software did not read what was sent"
            time.sleep(0.001)

    def collect(self, done: Callable[[list[Any]], bool], timeout_s: float = 5.0) -> list[Any]:
        deadline = time.monotonic() + timeout_s
        while not done(self.got):
            self.fsw.poll(0.0)
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                assert time.monotonic() < deadline, f"not answered: {[m.get_type() for m in self.got]}"
                time.sleep(0.002)
                continue
            self.got.extend(m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
        return self.got

    def settle(self, n: int = 20) -> list[Any]:
        """Whatever else comes within a short while (to show that nothing more was sent)."""
        for _ in range(n):
            self.fsw.poll(0.0)
            try:
                data = self.sock.recv(65535)
                self.got.extend(m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
            except BlockingIOError:
                time.sleep(0.005)
        return self.got

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.got if m.get_type() == kind]

    def texts(self) -> list[str]:
        """The STATUSTEXTs, chunks joined."""
        joined = StatusTextAssembler()
        out = [joined.add((m.get_srcSystem(), m.get_srcComponent()), m.id, m.chunk_seq, m.text)
               for m in self.of("STATUSTEXT")]
        return [t for t in out if t is not None]

    def close(self) -> None:
        self.fsw.close()
        self.sock.close()


@pytest.fixture
def router() -> Iterator[_Router]:
    r = _Router()
    yield r
    r.close()


def _set(mav: Any, name: str, value: float | int, type_: int = 9, target: tuple[int, int] = (1, 196)) -> bytes:
    raw = to_wire(value, ParamType(type_)) if type_ in (2, 6, 9) else float(value)
    return bytes(mav.param_set_encode(target[0], target[1], name.encode(), raw, type_).pack(mav))


def _values(r: _Router) -> dict[str, float | int]:
    return {m.param_id: from_wire(m.param_value, m.param_type) for m in r.of("PARAM_VALUE")}  # type: ignore[misc]


# ---------------------------------------------------------------------------
# reading


def test_a_list_request_gets_every_parameter_with_its_type_count_and_index(router: _Router) -> None:
    gcs = router.mav()
    router.send(gcs.param_request_list_encode(1, 196).pack(gcs))
    values = router.collect(lambda g: len([m for m in g if m.get_type() == "PARAM_VALUE"]) >= len(GUIDANCE_PARAM_SPECS))
    pv = [m for m in values if m.get_type() == "PARAM_VALUE"]
    assert [m.param_id for m in pv] == [s.name for s in GUIDANCE_PARAM_SPECS]
    assert {m.param_count for m in pv} == {len(GUIDANCE_PARAM_SPECS)} and [m.param_index for m in pv] == list(range(len(pv)))
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 196) for m in pv)
    got = _values(router)
    g = GuidanceParams()
    assert got["AVGS_LOCK_ALT"] == g.lock_alt_m and got["AVGS_GRID_ROWS"] == g.grid[0] and got["AVGS_STEER"] == 1
    types = {m.param_id: m.param_type for m in pv}
    assert types["AVGS_LOCK_ALT"] == mavlink2.MAV_PARAM_TYPE_REAL32
    assert types["AVGS_GRID_ROWS"] == mavlink2.MAV_PARAM_TYPE_INT32 and types["AVGS_STEER"] == mavlink2.MAV_PARAM_TYPE_INT8


def test_reads_by_name_and_index_and_an_unknown_name_is_an_error(router: _Router) -> None:
    gcs = router.mav()
    router.send(gcs.param_request_read_encode(1, 196, b"AVGS_HYST", -1).pack(gcs),
                gcs.param_request_read_encode(1, 196, b"", 1).pack(gcs),
                gcs.param_request_read_encode(1, 196, b"NO_SUCH_PARAM", -1).pack(gcs))
    router.collect(lambda g: len([m for m in g if m.get_type() in ("PARAM_VALUE", "PARAM_ERROR")]) >= 3)
    assert [m.param_id for m in router.of("PARAM_VALUE")] == ["AVGS_HYST", "AVGS_LOCK_ALT"]
    err = router.of("PARAM_ERROR")[0]
    assert (err.param_id, err.error, err.target_system, err.target_component) == (
        "NO_SUCH_PARAM", mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST, 255, 190)
    assert router.fsw.refused() == {"param_unknown": 1}


def test_requests_for_other_components_are_left_alone(router: _Router) -> None:
    gcs = router.mav()
    router.send(gcs.param_request_list_encode(1, 1).pack(gcs), gcs.param_request_read_encode(1, 1, b"AVGS_HYST", -1).pack(gcs),
                gcs.param_request_read_encode(1, 0, b"SIM_TELEM_HZ", -1).pack(gcs),  # component 0, not ours
                gcs.param_request_list_encode(2, 196).pack(gcs))
    assert not [m for m in router.settle() if m.get_type() in ("PARAM_VALUE", "PARAM_ERROR")]
    assert router.fsw.refused() == {}


def test_a_flood_of_list_requests_is_answered_once_per_interval() -> None:
    clock = _Clock(frozen=True)
    r = _Router(clock=clock)
    try:
        gcs = r.mav()
        r.send(*[gcs.param_request_list_encode(1, 196).pack(gcs) for _ in range(100)])
        r.settle(40)
        assert len(r.of("PARAM_VALUE")) == len(GUIDANCE_PARAM_SPECS)  # 100 asked, one list sent
        assert r.fsw.stats.extra["served_param_list"] == 100
        clock.offset_s += 1.0
        r.send(gcs.param_request_list_encode(1, 196).pack(gcs))
        r.collect(lambda g: len([m for m in g if m.get_type() == "PARAM_VALUE"]) >= 2 * len(GUIDANCE_PARAM_SPECS))
    finally:
        r.close()


# ---------------------------------------------------------------------------
# setting: who may, what, when


def test_an_unsigned_ground_station_cannot_turn_the_steering_off(router: _Router) -> None:
    gcs = router.mav()
    router.send(_set(gcs, "AVGS_STEER", 0, mavlink2.MAV_PARAM_TYPE_INT8))
    router.collect(lambda g: bool(router.texts()))
    err = router.of("PARAM_ERROR")[0]
    assert err.error == mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED and err.param_id == "AVGS_STEER"
    assert _values(router) == {"AVGS_STEER": 1}  # the value kept, as PARAM_VALUE
    assert router.of("STATUSTEXT")[0].severity == mavlink2.MAV_SEVERITY_WARNING
    assert router.texts() == ["AVGS PARAM_SET refused: AVGS_STEER: parameter changes from this sender are not authorised"]
    assert router.table.params.steer is True and router.table.take_changes() == []
    assert router.fsw.refused() == {"param_unauthorised": 1}


def test_with_gcs_param_set_on_an_unsigned_ground_station_may_set() -> None:
    r = _Router(gcs_param_set=True)
    try:
        gcs = r.mav()
        r.send(_set(gcs, "AVGS_STEER", 0, mavlink2.MAV_PARAM_TYPE_INT8))
        r.collect(lambda g: any(m.get_type() == "PARAM_VALUE" for m in g))
        assert _values(r) == {"AVGS_STEER": 0} and not r.of("PARAM_ERROR")
        assert r.table.params.steer is False and [c.name for c in r.table.take_changes()] == ["AVGS_STEER"]
        assert r.fsw.refused() == {}
    finally:
        r.close()


def test_on_a_signed_link_a_set_signed_with_the_key_is_honoured() -> None:
    r = _Router(key=KEY)
    try:
        signed, unsigned = r.mav(signed=True), r.mav(signed=False)
        r.send(_set(unsigned, "AVGS_HYST", 0.3))  # refused by the endpoint: unsigned on a keyed link
        assert r.fsw.refused() == {"unsigned": 1}
        r.send(_set(signed, "AVGS_HYST", 0.25))
        r.collect(lambda g: any(m.get_type() == "PARAM_VALUE" for m in g))
        assert _values(r) == {"AVGS_HYST": 0.25} and r.table.params.hysteresis_margin == 0.25
    finally:
        r.close()


def test_a_set_outside_the_limits_is_refused_with_its_reason() -> None:
    r = _Router(gcs_param_set=True)
    try:
        gcs = r.mav()
        r.send(_set(gcs, "AVGS_LOCK_ALT", 20000.0))
        r.collect(lambda g: bool(r.texts()))
        assert r.of("PARAM_ERROR")[0].error == mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        assert _values(r) == {"AVGS_LOCK_ALT": 15.0}
        assert r.texts() == ["AVGS PARAM_SET refused: AVGS_LOCK_ALT: 20000 m is above the maximum 10000 m"]
        assert r.fsw.refused() == {"param_invalid": 1}
    finally:
        r.close()


def _vehicle_state(r: _Router, t_ms: int, *, landed: bool) -> None:
    ap = r.mav((1, 1))
    alt = 0.5 if landed else 500.0
    r.send(ap.attitude_quaternion_encode(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(ap),
           ap.altitude_encode(t_ms * 1000, alt, alt, alt, alt, alt, alt).pack(ap),
           ap.local_position_ned_encode(t_ms, 0.0, 0.0, -alt, 0.0, 0.0, 0.0 if landed else 20.0).pack(ap),
           ap.extended_sys_state_encode(0, mavlink2.MAV_LANDED_STATE_ON_GROUND if landed
                                        else mavlink2.MAV_LANDED_STATE_IN_AIR).pack(ap))


def test_what_may_not_change_in_flight_is_refused_until_the_vehicle_is_on_the_ground() -> None:
    r = _Router(gcs_param_set=True)
    try:
        gcs = r.mav()
        assert r.fsw.in_flight  # no state yet: taken as in flight
        r.send(_set(gcs, "AVGS_SFV", 10.0))
        _vehicle_state(r, 1000, landed=False)
        r.send(_set(gcs, "AVGS_SFV", 10.0), _set(gcs, "AVGS_LOCK_ALT", 25.0))  # the second may change in flight
        r.collect(lambda g: len([m for m in g if m.get_type() == "PARAM_VALUE"]) >= 3)
        assert [e.error for e in r.of("PARAM_ERROR")] == [mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED] * 2
        assert r.table.params.sfv_full_deg == 20.0 and r.table.params.lock_alt_m == 25.0
        _vehicle_state(r, 2000, landed=True)
        assert not r.fsw.in_flight
        r.send(_set(gcs, "AVGS_SFV", 10.0))
        r.collect(lambda g: len([m for m in g if m.get_type() == "PARAM_VALUE"]) >= 4)
        assert r.table.params.sfv_full_deg == 10.0
        assert r.fsw.refused() == {"param_in_flight": 2}
    finally:
        r.close()


@pytest.mark.parametrize(("raw", "type_"), [
    (math.nan, 9), (math.inf, 9), (-math.inf, 9), (1e38, 9), (3.0, 10), (3.0, 8),
    (struct.unpack("<f", struct.pack("<i", 1 << 30))[0], 6),
])
def test_malformed_values_are_refused_without_harm(raw: float, type_: int) -> None:
    r = _Router(gcs_param_set=True)
    try:
        gcs = r.mav()
        name = "AVGS_STEER" if type_ == 6 else "AVGS_LOCK_ALT"  # both may change in flight
        r.send(bytes(gcs.param_set_encode(1, 196, name.encode(), raw, type_).pack(gcs)))
        r.collect(lambda g: any(m.get_type() == "PARAM_ERROR" for m in g))
        assert r.table.params == GuidanceParams() and r.fsw.refused() == {"param_invalid": 1}
    finally:
        r.close()


def test_refusal_texts_are_limited_but_every_refusal_is_answered_and_counted() -> None:
    clock = _Clock(frozen=True)
    r = _Router(clock=clock)
    try:
        gcs = r.mav()
        r.send(*[_set(gcs, "AVGS_STEER", 0, 2) for _ in range(20)])
        r.collect(lambda g: len([m for m in g if m.get_type() == "PARAM_ERROR"]) >= 20)
        r.settle()
        assert len(r.texts()) == 1 and r.fsw.stats.extra["refusal_texts_suppressed"] == 19
        assert r.fsw.refused() == {"param_unauthorised": 20}
    finally:
        r.close()


def test_a_sixteen_character_name_without_a_terminating_zero_is_read(router: _Router) -> None:
    gcs = router.mav()
    name = "AVGS_DIV_BUDGET"  # 15: fits; a 16-character one of ours would too
    router.send(gcs.param_request_read_encode(1, 196, name.encode().ljust(16, b"X"), -1).pack(gcs),
                gcs.param_request_read_encode(1, 196, name.encode(), -1).pack(gcs))
    router.collect(lambda g: any(m.get_type() == "PARAM_VALUE" for m in g))
    assert [m.param_id for m in router.of("PARAM_VALUE")] == [name]
    assert router.of("PARAM_ERROR")[0].param_id == name + "X"


# ---------------------------------------------------------------------------
# commands, ping, FTP, HEARTBEAT


def test_every_command_to_the_avgs_component_is_acknowledged(router: _Router) -> None:
    gcs = router.mav()
    router.send(
        gcs.command_long_encode(1, 196, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_int_encode(1, 196, 0, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 196, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 33, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 196, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, math.nan, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 196, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs),
        gcs.command_long_encode(1, 0, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs),  # the autopilot's
        gcs.command_long_encode(1, 1, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs),
    )
    router.collect(lambda g: len([m for m in g if m.get_type() == "COMMAND_ACK"]) >= 5)
    router.settle()
    acks = [(a.command, a.result, a.target_system, a.target_component) for a in router.of("COMMAND_ACK")]
    rm = mavlink2.MAV_CMD_REQUEST_MESSAGE
    assert acks == [(rm, 0, 255, 190), (rm, 0, 255, 190), (rm, mavlink2.MAV_RESULT_DENIED, 255, 190),
                    (rm, mavlink2.MAV_RESULT_DENIED, 255, 190),
                    (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_UNSUPPORTED, 255, 190)]
    versions = router.of("AUTOPILOT_VERSION")
    assert len(versions) == 2
    assert versions[0].capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert versions[0].capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert versions[0].flight_sw_version >> 16 == 0x0001  # 0.1.x


def test_pings_are_answered_to_whoever_asked(router: _Router) -> None:
    gcs = router.mav()
    router.send(gcs.ping_encode(111, 7, 0, 0).pack(gcs), gcs.ping_encode(222, 8, 1, 196).pack(gcs),
                gcs.ping_encode(333, 9, 255, 190).pack(gcs))  # someone's answer: not a request
    router.collect(lambda g: len([m for m in g if m.get_type() == "PING"]) >= 2)
    router.settle()
    assert [(p.time_usec, p.seq, p.target_system, p.target_component) for p in router.of("PING")] == [
        (111, 7, 255, 190), (222, 8, 255, 190)]


def test_ftp_is_refused_at_once_so_a_ground_station_falls_back_to_the_parameter_protocol(router: _Router) -> None:
    gcs = router.mav()
    header = struct.pack("<HBBBBBBI", 41, 0, 4, 0, 0, 0, 0, 0)  # OpenFileRO, seq 41
    router.send(gcs.file_transfer_protocol_encode(0, 1, 196, list(header + b"@PARAM/param.pck".ljust(239, b"\0"))).pack(gcs))
    router.collect(lambda g: any(m.get_type() == "FILE_TRANSFER_PROTOCOL" for m in g))
    reply = router.of("FILE_TRANSFER_PROTOCOL")[0]
    seq, session, opcode, size, req_opcode = struct.unpack("<HBBBB", bytes(reply.payload[:6]))
    assert (reply.target_system, reply.target_component) == GCS
    assert (seq, opcode, size, req_opcode, reply.payload[12]) == (42, FTP_OPCODE_NAK, 1, 4, FTP_ERROR_UNKNOWN_COMMAND)


def test_the_heartbeat_carries_the_guidance_mode_without_claiming_the_flight_mode(router: _Router) -> None:
    router.collect(lambda g: any(m.get_type() == "HEARTBEAT" for m in g))
    first = router.of("HEARTBEAT")[0]
    assert (first.custom_mode, first.base_mode, first.system_status) == (AvgsMode.UNKNOWN, 0, mavlink2.MAV_STATE_STANDBY)
    router.fsw.set_guidance_mode(AvgsMode.TRACK)
    router.fsw.set_guidance_mode(AvgsMode.TRACK)  # no change: nothing more
    router.fsw.set_guidance_mode(AvgsMode.FALLBACK)
    router.collect(lambda g: len([m for m in g if m.get_type() == "HEARTBEAT"]) >= 3)
    hbs = router.of("HEARTBEAT")
    assert [(h.custom_mode, h.system_status) for h in hbs[1:3]] == [
        (AvgsMode.TRACK, mavlink2.MAV_STATE_ACTIVE), (AvgsMode.FALLBACK, mavlink2.MAV_STATE_CRITICAL)]
    assert all(h.base_mode == 0 and h.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER for h in hbs)


def _heartbeat(mav: Any, status: int) -> bytes:
    return bytes(mav.heartbeat_encode(mavlink2.MAV_TYPE_ROCKET, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, status).pack(mav))


def test_only_the_vehicle_itself_can_say_it_powers_off(router: _Router) -> None:
    # the end of a landing's wait for a repeat: a ground station, the gimbal or another system saying
    # POWEROFF is not the vehicle saying it
    for src in (GCS, (1, 154), (7, 1)):
        router.send(_heartbeat(router.mav(src), mavlink2.MAV_STATE_POWEROFF))
        assert not router.fsw.vehicle_powered_off, src
    router.send(_heartbeat(router.mav((1, 1)), mavlink2.MAV_STATE_STANDBY))
    assert not router.fsw.vehicle_powered_off
    router.send(_heartbeat(router.mav((1, 1)), mavlink2.MAV_STATE_POWEROFF))
    assert router.fsw.vehicle_powered_off
    router.send(_heartbeat(router.mav((1, 1)), mavlink2.MAV_STATE_ACTIVE))  # powered up again: flying
    assert not router.fsw.vehicle_powered_off


def test_the_flight_software_says_it_powers_off_in_every_heartbeat_after(router: _Router) -> None:
    router.collect(lambda g: any(m.get_type() == "HEARTBEAT" for m in g))
    router.fsw.send_power_off()
    router.fsw.set_guidance_mode(AvgsMode.TRACK)  # a later heartbeat still says so
    router.collect(lambda g: len([m for m in g if m.get_type() == "HEARTBEAT"]) >= 3)
    hbs = router.of("HEARTBEAT")
    assert hbs[0].system_status != mavlink2.MAV_STATE_POWEROFF
    assert [h.system_status for h in hbs[1:3]] == [mavlink2.MAV_STATE_POWEROFF] * 2
