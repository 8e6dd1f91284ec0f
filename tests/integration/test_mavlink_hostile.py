"""The MAVLink link against a hostile network: anyone who can reach a UDP port, and nothing more.

Every attack is made of real packets: a pymavlink encoder wearing the spoofed
system and component ids packs them and a plain socket sends them over
loopback to the endpoint under test (a flight-software link or a vehicle link
listening on a free port). Each test shows the attack refused and counted by
reason; none asserts a wall time (counts, or a fake local clock).
"""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.mavlink import (
    BIAS_DECAY_TYPE_MASK,
    BIAS_VELOCITY_TYPE_MASK,
    INT32_MAX,
    MAX_VEHICLE_TIME_US,
    FswLink,
    FswLinkParams,
)
from avgs_fsw.link.messages import (
    CycleMarker,
    Heartbeat,
    LandingTarget,
    Scores,
    StatusText,
    StatusTextAssembler,
)
from avgs_fsw.link.signing import SigningError
from sim_bridge.link import VehicleLink, VehicleLinkParams

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))
UINT32_MAX = 0xFFFFFFFF
NAN = float("nan")


@pytest.fixture(autouse=True)
def _state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Signing state of this test's endpoints goes to its own directory."""
    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path / "state"))


@pytest.fixture
def raw() -> Iterator[socket.socket]:
    """The attacker: a plain UDP socket on loopback."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    try:
        yield sock
    finally:
        sock.close()


# ---------------------------------------------------------------------------
# helpers


def _mav(system: int = 1, component: int = 1, key: bytes | None = None) -> Any:
    """An encoder speaking as `system`/`component`, signing with `key` if given."""
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = int((time.time() - 1420070400.0) * 100_000)
    return mav


def _until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")


def _port(link: FswLink | VehicleLink) -> int:
    t = link.transport if isinstance(link, FswLink) else link.fsw_transport
    addr = t.local_address
    assert addr is not None
    return addr[1]


def _seen(fsw: FswLink) -> int:
    s = fsw.stats
    return s.rx_packets + s.rx_bad


def _deliver(fsw: FswLink, sock: socket.socket, packets: list[bytes]) -> list[Any]:
    """Send packets to a flight-software link and poll until every one has been read (accepted or refused)."""
    want = _seen(fsw) + len(packets)
    for p in packets:
        sock.sendto(p, ("127.0.0.1", _port(fsw)))
    got: list[Any] = []
    _until(lambda: (got.extend(fsw.poll(0.02)), _seen(fsw) >= want)[1])
    return got


def _sim_seen(sim: VehicleLink) -> int:
    s = sim.stats
    return s.rx_packets + s.rx_bad


def _deliver_sim(sim: VehicleLink, sock: socket.socket, packets: list[bytes]) -> list[Any]:
    want = _sim_seen(sim) + len(packets)
    for p in packets:
        sock.sendto(p, ("127.0.0.1", _port(sim)))
    got: list[Any] = []
    _until(lambda: (got.extend(sim.pump(0.02)), _sim_seen(sim) >= want)[1])
    return got


def _state_packets(ap: Any, t_ms: int, *, alt_m: float = 700.0, vel: tuple[float, float, float] = (0.0, 0.0, 20.0)) -> list[bytes]:
    """A vehicle state at `t_ms`: attitude, altitude above ground, position (north-up, level)."""
    return [
        ap.attitude_quaternion_encode(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(ap),
        ap.altitude_encode(t_ms * 1000, alt_m, alt_m, alt_m, alt_m, alt_m, alt_m).pack(ap),
        ap.local_position_ned_encode(t_ms, 10.0, 20.0, -alt_m, *vel).pack(ap),
    ]


def _state(t_us: int, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(t_us=t_us, pos_ned_m=(1.0, 2.0, -500.0), vel_ned_mps=(0.0, 0.0, 20.0),
                                att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=500.0, landed=False)
    base.update(kw)
    return VehicleState(**base)


def _raw_packet(msg_id: int, payload: bytes, system: int, component: int, seq: int = 0) -> bytes:
    """A MAVLink 2 packet with any payload and a correct checksum (what no encoder would let through)."""
    crc_extra = mavlink2.mavlink_map[msg_id].crc_extra
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, system, component,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink2.x25crc(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + struct.pack("<H", crc)


class _Clock:
    """The local monotonic clock, plus an offset a test moves forward."""

    def __init__(self) -> None:
        self.offset_s = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.offset_s


# ---------------------------------------------------------------------------
# A. the flight software's decoder


def test_a_huge_vehicle_time_is_refused_and_big_cycle_numbers_still_send(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap = _mav()
        _deliver(fsw, raw, [ap.heartbeat_encode(2, 0, 0, 0, 4).pack(ap), *_state_packets(ap, 1000)])
        assert fsw.vehicle_time_us == 1_000_000
        _deliver(fsw, raw, [ap.altitude_encode(2**63, 0, 0, 0, 0, 650.0, 650.0).pack(ap)])
        assert fsw.vehicle_time_us == 1_000_000
        assert fsw.latest_state().alt_agl_m == 700.0  # type: ignore[union-attr]
        assert fsw.integrity()["refused"] == {"range": 1}

        # Whatever the cycle number, the marker goes out, clamped into int32.
        fsw.send_cycle_marker(CycleMarker(2**40, 1_000_000))
        fsw.send_cycle_marker(CycleMarker(-(2**40), 1_000_000))
        fsw.send_refusals()
        parser = mavlink2.MAVLink(None)
        values: dict[str, list[int]] = {}
        while sum(len(v) for v in values.values()) < 3:
            data = raw.recv(65535)
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "NAMED_VALUE_INT":
                    values.setdefault(m.name, []).append(m.value)
        assert values == {"AVGS_CYC": [INT32_MAX, -(2**31)], "AVGS_RFSD": [1]}
    finally:
        fsw.close()


def test_a_far_future_system_time_cannot_freeze_vehicle_time(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap = _mav()
        _deliver(fsw, raw, _state_packets(ap, 1000))
        _deliver(fsw, raw, [ap.system_time_encode(0, 4_000_000_000).pack(ap)])
        assert fsw.vehicle_time_us == 1_000_000
        assert fsw.integrity()["refused"] == {"time_jump": 1}
        _deliver(fsw, raw, _state_packets(ap, 2000))
        assert fsw.vehicle_time_us == 2_000_000 and fsw.latest_state().t_us == 2_000_000  # type: ignore[union-attr]
    finally:
        fsw.close()


def test_on_ground_is_refused_while_the_vehicle_is_high_or_fast(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap = _mav()
        on_ground = ap.extended_sys_state_encode(0, mavlink2.MAV_LANDED_STATE_ON_GROUND).pack(ap)
        _deliver(fsw, raw, [*_state_packets(ap, 1000, alt_m=700.0), on_ground])
        assert fsw.latest_state().landed is False  # type: ignore[union-attr]
        _deliver(fsw, raw, [*_state_packets(ap, 2000, alt_m=2.0, vel=(0.0, 0.0, 8.0)), on_ground])
        assert fsw.latest_state().landed is False  # type: ignore[union-attr]
        assert fsw.integrity()["refused"] == {"implausible": 2}
        # A real touchdown: low and slow.
        _deliver(fsw, raw, [*_state_packets(ap, 3000, alt_m=0.3, vel=(0.0, 0.0, 0.2)), on_ground])
        assert fsw.latest_state().landed is True  # type: ignore[union-attr]
        assert fsw.stats.rx_invalid == 2
        # A speed from a position seconds old says nothing: a touchdown seen by the radar alone is taken.
        fast = _state_packets(ap, 4000, alt_m=30.0, vel=(0.0, 0.0, 8.0))
        _deliver(fsw, raw, [*fast, ap.extended_sys_state_encode(0, mavlink2.MAV_LANDED_STATE_IN_AIR).pack(ap)])
        assert fsw.latest_state().landed is False  # type: ignore[union-attr]
        _deliver(fsw, raw, [*_state_packets(ap, 7000, alt_m=0.2)[:2], on_ground])  # no position since 4 s
        assert fsw.latest_state().landed is True  # type: ignore[union-attr]
        assert fsw.integrity()["refused"] == {"implausible": 2}
    finally:
        fsw.close()


def test_vehicle_state_comes_only_from_the_vehicle(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap, intruder, camera, gimbal = _mav(), _mav(77, 190), _mav(1, 100), _mav(1, 154)
        q_down = (0.7071067811865476, 0.0, -0.7071067811865476, 0.0)
        nan = float("nan")
        _deliver(fsw, raw, [
            intruder.heartbeat_encode(2, 0, 0, 0, 4).pack(intruder),
            *_state_packets(intruder, 1000),
            intruder.extended_sys_state_encode(0, mavlink2.MAV_LANDED_STATE_ON_GROUND).pack(intruder),
            camera.gimbal_device_attitude_status_encode(0, 0, 1000, 12, q_down, nan, nan, nan, 0).pack(camera),
            camera.local_position_ned_encode(1000, 1, 2, -3, 0, 0, 0).pack(camera),
        ])
        assert fsw.latest_state() is None and fsw.vehicle_time_us is None
        assert fsw.state_times().vehicle_heartbeat is None  # a HEARTBEAT from 77/190 is not the vehicle's
        integrity = fsw.integrity()
        assert integrity["refused"] == {"foreign": 6}
        assert integrity["foreign_peers"] == 2 and set(integrity["foreign_senders"]) == {"77/190", "1/100"}
        # The vehicle's own autopilot and gimbal are heard.
        _deliver(fsw, raw, [ap.heartbeat_encode(2, 0, 0, 0, 4).pack(ap), *_state_packets(ap, 2000),
                            gimbal.gimbal_device_attitude_status_encode(0, 0, 2000, 12, q_down, nan, nan, nan, 0).pack(gimbal)])
        state = fsw.latest_state()
        assert state is not None and state.t_us == 2_000_000 and state.gimbal_q_wxyz is not None
        assert fsw.state_times().vehicle_heartbeat is not None
        assert fsw.integrity()["refused"] == {"foreign": 6}
    finally:
        fsw.close()


def test_values_out_of_range_and_unknown_enumerations_are_refused(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap = _mav()
        _deliver(fsw, raw, _state_packets(ap, 1000))
        before = fsw.latest_state()
        _deliver(fsw, raw, [
            ap.local_position_ned_encode(1100, 2e6, 0, -700, 0, 0, 20).pack(ap),          # range: position
            ap.local_position_ned_encode(1100, 0, 0, -700, 3000, 0, 20).pack(ap),         # range: speed
            ap.attitude_quaternion_encode(1100, 0.5, 0, 0, 0, 0, 0, 0).pack(ap),          # range: |q| = 0.5
            ap.altitude_encode(1_100_000, 0, 0, 0, 0, 2e5, 0).pack(ap),                   # range: altitude
            ap.altitude_encode(1_100_000, 0, 0, 0, 0, float("inf"), 0).pack(ap),          # range: infinite
            ap.altitude_encode(1_100_000, 0, 0, 0, 0, NAN, 0).pack(ap),                   # unknown: no reading
            ap.distance_sensor_encode(1100, 10, 4000, 100, 0, 0, 200, 255).pack(ap),      # enum: orientation
            ap.extended_sys_state_encode(0, 9).pack(ap),                                  # enum: landed state
            ap.extended_sys_state_encode(17, mavlink2.MAV_LANDED_STATE_IN_AIR).pack(ap),  # enum: VTOL state
        ])
        assert fsw.integrity()["refused"] == {"range": 5, "enum": 3}
        assert fsw.latest_state() == before and fsw.vehicle_time_us == 1_000_000
    finally:
        fsw.close()


def test_vehicle_time_must_not_go_back_per_kind_nor_jump(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        ap = _mav()
        _deliver(fsw, raw, _state_packets(ap, 5000))
        _deliver(fsw, raw, [
            ap.local_position_ned_encode(4900, 0, 0, -700, 0, 0, 20).pack(ap),       # back for its kind
            ap.local_position_ned_encode(5000 + 31_000, 0, 0, -700, 0, 0, 20).pack(ap),  # 31 s ahead
            ap.system_time_encode(0, 4900).pack(ap),                                # first of its kind: fine
        ])
        assert fsw.integrity()["refused"] == {"time_backwards": 1, "time_jump": 1}
        assert fsw.latest_state().t_us == 5_000_000  # type: ignore[union-attr]
    finally:
        fsw.close()


def _resync_run(fsw: FswLink, raw: socket.socket, clock: _Clock, t0_ms: int, steps: int) -> None:
    """The vehicle's state every half second of the local clock, its own clock starting at `t0_ms`."""
    ap = _mav()
    for i in range(steps):
        _deliver(fsw, raw, _state_packets(ap, t0_ms + 500 * i))
        clock.offset_s += 0.5


def test_a_vehicle_that_reboots_is_followed_after_resync_s(raw: socket.socket) -> None:
    clock = _Clock()
    fsw = FswLink("udpin:127.0.0.1:0", clock=clock)
    try:
        ap = _mav()
        _deliver(fsw, raw, _state_packets(ap, 100_000))
        assert fsw.vehicle_time_us == 100_000_000
        _resync_run(fsw, raw, clock, 1000, 6)  # 2.5 s of refusals: not yet
        assert fsw.vehicle_time_us == 100_000_000
        assert fsw.integrity()["refused"] == {"time_backwards": 18}
        _resync_run(fsw, raw, clock, 4000, 2)  # past resync_s: the clock of the rebooted vehicle is taken
        assert fsw.integrity()["refused"]["time_resync"] == 1
        assert fsw.vehicle_time_us == 4_500_000
        assert fsw.latest_state().t_us == 4_500_000  # type: ignore[union-attr]
    finally:
        fsw.close()


def test_a_bogus_first_message_does_not_lock_the_link(raw: socket.socket) -> None:
    clock = _Clock()
    fsw = FswLink("udpin:127.0.0.1:0", clock=clock)
    try:
        spoof = _mav()
        _deliver(fsw, raw, [spoof.system_time_encode(0, 4_000_000_000).pack(spoof)])
        assert fsw.vehicle_time_us == 4_000_000_000_000
        _resync_run(fsw, raw, clock, 1000, 8)
        assert fsw.integrity()["refused"]["time_resync"] == 1
        state = fsw.latest_state()
        assert state is not None and state.t_us == fsw.vehicle_time_us == 1000_000 + 500_000 * 7
    finally:
        fsw.close()


def test_disagreeing_refused_times_do_not_resync(raw: socket.socket) -> None:
    clock = _Clock()
    fsw = FswLink("udpin:127.0.0.1:0", clock=clock)
    try:
        ap = _mav()
        _deliver(fsw, raw, _state_packets(ap, 500_000))
        for i in range(10):  # one spoofer at 1 s, another at 200 s: no clock they agree on
            t_ms = 1000 + i if i % 2 else 200_000 + i
            _deliver(fsw, raw, [ap.system_time_encode(0, t_ms).pack(ap)])
            clock.offset_s += 1.0
        assert "time_resync" not in fsw.integrity()["refused"]
        assert fsw.vehicle_time_us == 500_000_000
    finally:
        fsw.close()


class _ThrowingFilter:
    """A position filter that fails: the decoder must survive it."""

    def update(self, t_us: int, pos: Any, vel: Any) -> Any:
        raise ZeroDivisionError("filter broke")

    def reset(self) -> None:
        pass


def test_an_exception_in_decoding_is_counted_not_fatal(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        fsw.position_filter = _ThrowingFilter()  # type: ignore[assignment]
        ap = _mav()
        got = _deliver(fsw, raw, _state_packets(ap, 1000))
        assert len(got) == 2  # attitude and altitude; the position failed
        assert fsw.integrity()["refused"] == {"decode_error": 1}
    finally:
        fsw.close()


_FSW_DECODED = [
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE, mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
]


def _extremes(ap: Any) -> list[bytes]:
    big, inf = 3.4e38, float("inf")
    out = []
    for v in (NAN, inf, -inf, big, -big, 0.0):
        out += [
            ap.local_position_ned_encode(UINT32_MAX, v, v, v, v, v, v).pack(ap),
            ap.attitude_quaternion_encode(UINT32_MAX, v, v, v, v, v, v, v).pack(ap),
            ap.altitude_encode(2**64 - 1, v, v, v, v, v, v).pack(ap),
            ap.gimbal_device_attitude_status_encode(255, 255, UINT32_MAX, 0xFFFF, [v] * 4, v, v, v, UINT32_MAX, v, v, 255).pack(ap),
        ]
    out += [
        ap.distance_sensor_encode(UINT32_MAX, 0, 65535, 65535, 255, 255, 25, 255).pack(ap),
        ap.extended_sys_state_encode(255, 255).pack(ap),
        ap.system_time_encode(2**64 - 1, UINT32_MAX).pack(ap),
        ap.statustext_encode(255, b"x" * 50, 65535, 255).pack(ap),
    ]
    return out


def test_the_decoder_survives_random_payloads_and_extreme_values(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0")
    rng = random.Random(7)
    try:
        ap = _mav()
        packets = _extremes(ap)
        for i in range(2700):
            msg_id = _FSW_DECODED[i % len(_FSW_DECODED)]
            size = mavlink2.mavlink_map[msg_id].unpacker.size
            payload = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, size)))
            system, component = rng.choice([(1, 1), (1, 1), (1, 154), (255, 190)])
            packets.append(_raw_packet(msg_id, payload, system, component, i))
        for start in range(0, len(packets), 300):
            _deliver(fsw, raw, packets[start:start + 300])
        assert fsw.stats.rx_packets == len(packets)  # every one read, none broke the link
        s = fsw.latest_state()
        if s is not None:
            assert all(math.isfinite(c) and abs(c) <= 1e6 for c in s.pos_ned_m)
            assert math.sqrt(sum(v * v for v in s.vel_ned_mps)) <= 2000.0
            assert abs(math.sqrt(sum(c * c for c in s.att_q_wxyz)) - 1.0) < 1e-9
            assert s.alt_agl_m is None or -1000.0 < s.alt_agl_m <= 1e5
        assert fsw.vehicle_time_us is None or 0 <= fsw.vehicle_time_us <= MAX_VEHICLE_TIME_US
        assert "decode_error" not in fsw.integrity()["refused"]
        fsw.send_cycle_marker(CycleMarker((fsw.vehicle_time_us or 0) // 1000, fsw.vehicle_time_us or 0))
        fsw.send_refusals()
    finally:
        fsw.close()


def test_a_flood_of_senders_and_text_ids_keeps_memory_bounded(raw: socket.socket) -> None:
    asm = StatusTextAssembler(max_pending=16)
    for i in range(5000):
        assert asm.add((i % 255, i // 255), i % 65535 + 1, i % 256, "x" * 50) is None
    assert asm.pending_count <= 16
    fsw = FswLink("udpin:127.0.0.1:0")
    try:
        packets = []
        for i in range(3000):
            m = _mav(2 + i % 250, 1 + i // 250)
            packets.append(m.statustext_encode(6, b"y" * 50, i + 1, 0).pack(m))
            packets.append(m.local_position_ned_encode(1000, 0, 0, 0, 0, 0, 0).pack(m))
        for start in range(0, len(packets), 500):
            _deliver(fsw, raw, packets[start:start + 500])
        integrity = fsw.integrity()
        assert integrity["refused"] == {"foreign": 3000}
        assert integrity["foreign_peers"] == 3000 and len(integrity["foreign_senders"]) == 16
        assert fsw._texts.pending_count <= 16
        assert len(fsw._foreign) <= 64
    finally:
        fsw.close()


# ---------------------------------------------------------------------------
# C. sockets and peers


def test_a_udpout_link_reads_only_its_destination(raw: socket.socket) -> None:
    vehicle = raw
    fsw = FswLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}")
    try:
        local = fsw.transport.local_address
        assert local is not None and local[0] == "127.0.0.1"
        ap = _mav()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))
            for p in _state_packets(ap, 9000, alt_m=1.0):
                attacker.sendto(p, local)
        for p in _state_packets(ap, 1000):
            vehicle.sendto(p, local)
        _until(lambda: (fsw.poll(0.02), fsw.stats.rx_packets >= 3)[1])
        fsw.poll(0.05)
        assert fsw.stats.rx_packets == 3 and fsw.latest_state().t_us == 1_000_000  # type: ignore[union-attr]
    finally:
        fsw.close()


def _drain(sock: socket.socket) -> int:
    """Datagrams waiting on a socket (read without waiting)."""
    n = 0
    sock.setblocking(False)
    try:
        while True:
            sock.recv(65535)
            n += 1
    except BlockingIOError:
        return n
    finally:
        sock.setblocking(True)


def test_a_udpin_link_answers_only_peers_that_sent_a_heartbeat() -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(31)]
    try:
        fsw_mav, intruder = _mav(1, 196), _mav(77, 190)
        for s in socks:
            s.bind(("127.0.0.1", 0))
        port = _port(sim)
        for i, s in enumerate(socks[:29]):  # valid packets of every kind but a HEARTBEAT, and garbage
            s.sendto(fsw_mav.statustext_encode(6, b"hello", 0, 0).pack(fsw_mav) if i % 2 else b"\xfd\x09junk", ("127.0.0.1", port))
        socks[29].sendto(intruder.heartbeat_encode(18, 8, 0, 0, 4).pack(intruder), ("127.0.0.1", port))
        socks[30].sendto(fsw_mav.heartbeat_encode(18, 8, 0, 0, 4).pack(fsw_mav), ("127.0.0.1", port))
        _until(lambda: (sim.pump(0.02), _sim_seen(sim) >= 31)[1])
        for k in range(1, 4):
            sim.publish_state(_state(k * 1_000_000), force=True)
        _until(lambda: _drain(socks[30]) > 0)
        assert sim.fsw_transport.peers == [socks[30].getsockname()]  # type: ignore[attr-defined]
        assert sum(_drain(s) for s in socks[:30]) == 0
        assert sim.integrity()["fsw_link"]["refused"] == {"bad_frame": 15, "foreign": 1}
    finally:
        sim.close()
        for s in socks:
            s.close()


def test_udpin_peers_are_capped_and_expire() -> None:
    clock = _Clock()
    sim = VehicleLink("udpin:127.0.0.1:0", None, clock=clock)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(10)]
    try:
        fsw_mav = _mav(1, 196)
        hb = fsw_mav.heartbeat_encode(18, 8, 0, 0, 4).pack(fsw_mav)
        for s in socks:
            s.bind(("127.0.0.1", 0))
            s.sendto(hb, ("127.0.0.1", _port(sim)))
        _until(lambda: (sim.pump(0.02), _sim_seen(sim) >= 10)[1])
        assert len(sim.fsw_transport.peers) == 8  # type: ignore[attr-defined]
        assert sim.integrity()["fsw_link"]["peers_refused"] == 2
        sim.publish_state(_state(1_000_000), force=True)
        received = [_drain(s) for s in socks]
        assert sum(1 for n in received if n > 0) == 8
        # Silent for longer than peer_timeout_s: forgotten; a new heartbeat brings one back.
        clock.offset_s += 11.0
        sim.publish_state(_state(2_000_000), force=True)
        assert sum(_drain(s) for s in socks) == 0 and sim.fsw_transport.peers == []  # type: ignore[attr-defined]
        socks[9].sendto(hb, ("127.0.0.1", _port(sim)))
        _until(lambda: (sim.pump(0.02), _sim_seen(sim) >= 11)[1])
        sim.publish_state(_state(3_000_000), force=True)
        assert _drain(socks[9]) > 0 and sum(_drain(s) for s in socks[:9]) == 0
    finally:
        sim.close()
        for s in socks:
            s.close()


def test_a_tcpin_link_keeps_its_client() -> None:
    sim = VehicleLink("tcpin:127.0.0.1:0", None)
    port = _port(sim)
    fsw = FswLink(f"tcp:127.0.0.1:{port}")
    try:
        _until(lambda: any(isinstance(m, Heartbeat) for m in sim.pump(0.05)))
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as newcomer:
            _until(lambda: (sim.pump(0.02), sim.integrity()["fsw_link"]["peers_refused"] == 1)[1])
            assert newcomer.recv(1024) == b""  # closed at once
        sim.publish_state(_state(1_000_000), force=True)
        _until(lambda: (fsw.poll(0.02), fsw.latest_state() is not None)[1])
        fsw.send(CycleMarker(1, 1_000_000))
        assert sim.wait_for_cycle_marker(1, 5.0, t_us=1_000_000)
    finally:
        fsw.close()
        sim.close()


# ---------------------------------------------------------------------------
# B. the vehicle's side


def _commands_from(mav: Any, t_ms: int) -> list[bytes]:
    return [
        mav.set_position_target_local_ned_encode(t_ms, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, BIAS_VELOCITY_TYPE_MASK,
                                                 0, 0, 0, 9.0, -9.0, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.landing_target_encode(t_ms * 1000, 0, mavlink2.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, 500.0, 500.0, 0.0,
                                  (1, 0, 0, 0), 3, 1).pack(mav),
        mav.gimbal_manager_set_pitchyaw_encode(1, 1, 0, 154, 0.3, 0.0, NAN, NAN).pack(mav),
        mav.debug_float_array_encode(t_ms * 1000, b"AVGS_FOM", 1, [1.0, 1.0, 0.0, 0.0, 0.5] + [0.0] * 53).pack(mav),
        mav.named_value_int_encode(t_ms, b"AVGS_CYC", 1).pack(mav),
        mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav),
    ]


def test_the_vehicle_takes_commands_only_from_the_flight_software(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        sim.publish_state(_state(1_000_000), force=True)
        got = _deliver_sim(sim, raw, _commands_from(_mav(77, 190), 1000))
        assert got == []
        c = sim.commands
        assert (c.bias_velocity, c.landing_target, c.gimbal, c.scores, c.cycle_marker) == (None,) * 5
        assert sim.fsw_heartbeat is None and sim.last_cycle_marker is None
        integrity = sim.integrity()
        assert integrity["fsw_link"]["refused"] == {"foreign": 6}
        assert integrity["foreign_peers"] == 1 and integrity["foreign_senders"] == ["77/190"]
        assert sim.wait_for_cycle_marker(1, 0.05, t_us=1_000_000) is False
        # The same from the flight software's identity is taken.
        got = _deliver_sim(sim, raw, _commands_from(_mav(1, 196), 1000))
        assert [type(m).__name__ for m in got] == ["BiasVelocity", "LandingTarget", "GimbalPitchYaw", "Scores",
                                                    "CycleMarker", "Heartbeat"]
        assert sim.wait_for_cycle_marker(1, 0.05, t_us=1_000_000)
    finally:
        sim.close()


def test_a_setpoint_lives_by_the_vehicle_clock_not_its_claimed_time(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        sim.publish_state(_state(10_000_000), force=True)
        fsw_mav = _mav(1, 196)
        _deliver_sim(sim, raw, [
            fsw_mav.set_position_target_local_ned_encode(UINT32_MAX, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED,
                                                         BIAS_VELOCITY_TYPE_MASK, 0, 0, 0, 3.0, 0.0, 0, 0, 0, 0, 0, 0).pack(fsw_mav),
            fsw_mav.landing_target_encode(2**63, 0, mavlink2.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, 5.0, 5.0, 0.0,
                                          (1, 0, 0, 0), 3, 1).pack(fsw_mav),
        ])
        bias = sim.commands.bias_velocity
        assert bias is not None and bias.t_us == 10_000_000 and bias.vel_ne_mps == (3.0, 0.0)
        assert sim.commands.landing_target == LandingTarget(10_000_000, (5.0, 5.0, 0.0), 0)
    finally:
        sim.close()


def test_command_values_are_bounded(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        sim.publish_state(_state(1_000_000), force=True)
        m = _mav(1, 196)

        def bias(vx: float, vy: float) -> bytes:
            return m.set_position_target_local_ned_encode(1000, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, BIAS_VELOCITY_TYPE_MASK,
                                                          0, 0, 0, vx, vy, 0, 0, 0, 0, 0, 0).pack(m)

        _deliver_sim(sim, raw, [
            bias(150.0, 150.0),  # |v| = 212 m/s
            bias(NAN, 0.0),
            m.gimbal_manager_set_pitchyaw_encode(1, 1, 0, 154, 7.0, 0.0, NAN, NAN).pack(m),
            m.gimbal_manager_set_pitchyaw_encode(1, 1, 0, 154, 0.0, float("inf"), NAN, NAN).pack(m),
            m.landing_target_encode(0, 0, mavlink2.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, 2e6, 0.0, 0.0,
                                    (1, 0, 0, 0), 3, 1).pack(m),
        ])
        c = sim.commands
        assert (c.bias_velocity, c.gimbal, c.landing_target) == (None, None, None)
        assert sim.integrity()["fsw_link"]["refused"] == {"range": 5}
        assert sim.stats.rx_invalid == 5
    finally:
        sim.close()


def test_a_bias_decay_is_bounded_and_only_a_decay_is_flown(raw: socket.socket) -> None:
    """The acceleration feed-forward of a bias: finite, within the limit, else the setpoint is refused;
    a rate that makes the bias grow is taken as no decay (the vehicle never speeds a bias up on its own)."""
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        sim.publish_state(_state(1_000_000), force=True)
        m = _mav(1, 196)

        def bias(vx: float, vy: float, ax: float, ay: float) -> bytes:
            return m.set_position_target_local_ned_encode(1000, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED,
                                                          BIAS_DECAY_TYPE_MASK, 0, 0, 0, vx, vy, 0, ax, ay, 0,
                                                          0, 0).pack(m)

        _deliver_sim(sim, raw, [bias(3.0, 0.0, NAN, 0.0), bias(3.0, 0.0, 0.0, float("inf")),
                                bias(3.0, 0.0, -1e9, 0.0), bias(3.0, 0.0, 0.0, 1e4)])
        assert sim.commands.bias_velocity is None
        assert sim.integrity()["fsw_link"]["refused"] == {"range": 4}
        _deliver_sim(sim, raw, [bias(3.0, 4.0, 0.3, 0.4)])  # a bias told to grow: flown as a plain bias
        b = sim.commands.bias_velocity
        assert b is not None and b.vel_ne_mps == (3.0, 4.0) and not b.decays
        assert b.flown_out(100.0) == (3.0, 4.0)
        _deliver_sim(sim, raw, [bias(3.0, 4.0, -0.3, -0.4)])  # a decay: to zero in 10 s, then zero
        b = sim.commands.bias_velocity
        assert b is not None and b.decays
        assert b.flown_out(5.0) == pytest.approx((1.5, 2.0)) and b.flown_out(60.0) == pytest.approx((0.0, 0.0))
    finally:
        sim.close()


def test_a_cycle_marker_answers_only_its_own_cycle_and_boundary(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        m = _mav(1, 196)
        sim.publish_state(_state(5_000_000), force=True)
        _deliver_sim(sim, raw, [m.named_value_int_encode(UINT32_MAX, b"AVGS_CYC", INT32_MAX).pack(m)])
        assert sim.wait_for_cycle_marker(5, 0.05, t_us=5_000_000) is False
        _deliver_sim(sim, raw, [m.named_value_int_encode(6000, b"AVGS_CYC", 5).pack(m),   # right cycle, wrong time
                                m.named_value_int_encode(5000, b"AVGS_CYC", 4).pack(m)])  # right time, wrong cycle
        assert sim.wait_for_cycle_marker(5, 0.05, t_us=5_000_000) is False
        _deliver_sim(sim, raw, [m.named_value_int_encode(5000, b"AVGS_CYC", 5).pack(m)])
        assert sim.wait_for_cycle_marker(5, 0.05, t_us=5_000_000)
        assert sim.wait_for_cycle_marker(6, 0.05, t_us=6_000_000) is False
        assert sim.integrity()["stale_markers"] == 3
        assert sim.stats.extra["cycle_timeouts"] == 3
    finally:
        sim.close()


def _gcs_pair(udp_listener: socket.socket, **kw: Any) -> tuple[VehicleLink, FswLink]:
    sim = VehicleLink("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{udp_listener.getsockname()[1]}", **kw)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}")
    _until(lambda: any(isinstance(m, Heartbeat) for m in sim.pump(0.05)))
    return sim, fsw


def test_the_router_does_not_pass_on_spoofed_ground_station_packets(udp_listener: socket.socket) -> None:
    sim, fsw = _gcs_pair(udp_listener)
    try:
        gcs_port = sim.gcs_transport.local_address[1]  # type: ignore[union-attr]
        spoofs = [_mav(1, 1), _mav(1, 154), _mav(1, 100), _mav(1, 196)]
        for s in spoofs:
            for p in _state_packets(s, 9000, alt_m=1.0):
                udp_listener.sendto(p, ("127.0.0.1", gcs_port))
        gcs = _mav(255, 190)
        udp_listener.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), ("127.0.0.1", gcs_port))
        heard: list[Any] = []
        _until(lambda: (sim.pump(0.02), heard.extend(fsw.poll(0.02)),
                        any(isinstance(m, Heartbeat) and m.system_id == 255 for m in heard))[2])
        assert sim.integrity()["gcs_link"]["refused"] == {"spoofed": 12}
        assert fsw.latest_state() is None and fsw.vehicle_time_us is None
    finally:
        fsw.close()
        sim.close()


@pytest.mark.parametrize("steering", [False, True])
def test_ground_station_steering_is_off_unless_configured(udp_listener: socket.socket, steering: bool) -> None:
    sim, fsw = _gcs_pair(udp_listener, params=VehicleLinkParams(gcs_steering=steering))
    try:
        sim.publish_state(_state(4_000_000), force=True)
        gcs_port = sim.gcs_transport.local_address[1]  # type: ignore[union-attr]
        g = _mav(255, 190)
        udp_listener.sendto(g.set_position_target_local_ned_encode(0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED,
                                                                   BIAS_VELOCITY_TYPE_MASK, 0, 0, 0, 2.0, 1.0,
                                                                   0, 0, 0, 0, 0, 0).pack(g), ("127.0.0.1", gcs_port))
        _until(lambda: (sim.pump(0.02), sim.stats.extra["gcs_rx_packets"] >= 1)[1])
        if steering:
            assert sim.commands.bias_velocity is not None and sim.commands.bias_velocity.t_us == 4_000_000
            assert sim.integrity()["gcs_link"]["refused"] == {}
        else:
            assert sim.commands.bias_velocity is None
            assert sim.integrity()["gcs_link"]["refused"] == {"steering_off": 1}
    finally:
        fsw.close()
        sim.close()


def test_the_vehicle_publishes_its_refusal_count(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        fsw_mav = _mav(1, 196)
        raw.sendto(fsw_mav.heartbeat_encode(18, 8, 0, 0, 4).pack(fsw_mav), ("127.0.0.1", _port(sim)))
        _deliver_sim(sim, raw, [b"\xfd\x09junk", *_commands_from(_mav(77, 190), 1000)])
        sim.publish_state(_state(1_000_000), force=True)
        parser = mavlink2.MAVLink(None)
        values: list[int] = []
        while not values:
            for m in parser.parse_buffer(raw.recv(65535)) or []:
                if m.get_type() == "NAMED_VALUE_INT" and m.name == "SIM_RFSD":
                    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
                    values.append(m.value)
        assert values == [sim.refused_total()] == [7]
    finally:
        sim.close()


# ---------------------------------------------------------------------------
# D. signing


def test_a_signed_link_refuses_unsigned_forged_and_replayed_packets(raw: socket.socket) -> None:
    fsw = FswLink("udpin:127.0.0.1:0", signing_key=KEY)
    try:
        ap, forger, plain = _mav(key=KEY), _mav(key=OTHER_KEY), _mav()
        good = _state_packets(ap, 1000)
        _deliver(fsw, raw, good)
        assert fsw.latest_state() is not None
        _deliver(fsw, raw, [*good,                                        # replayed
                            *_state_packets(forger, 2000, alt_m=1.0),      # another key
                            *_state_packets(plain, 2000, alt_m=1.0)])      # unsigned
        assert fsw.latest_state().t_us == 1_000_000  # type: ignore[union-attr]
        integrity = fsw.integrity()
        assert integrity["signing"] is True
        assert integrity["refused"] == {"replayed": 3, "bad_signature": 3, "unsigned": 3}
    finally:
        fsw.close()


def test_a_replay_after_a_restart_of_the_receiver_is_refused(raw: socket.socket) -> None:
    ap = _mav(key=KEY)
    captured = _state_packets(ap, 1000)
    first = FswLink("udpin:127.0.0.1:0", signing_key=KEY)
    try:
        _deliver(first, raw, captured)
        assert first.latest_state() is not None
    finally:
        first.close()
    restarted = FswLink("udpin:127.0.0.1:0", signing_key=KEY)
    try:
        _deliver(restarted, raw, captured)
        assert restarted.latest_state() is None
        assert restarted.integrity()["refused"] == {"replayed": 3}
        _deliver(restarted, raw, _state_packets(ap, 2000))  # the vehicle goes on: newer timestamps
        assert restarted.latest_state().t_us == 2_000_000  # type: ignore[union-attr]
    finally:
        restarted.close()
    state_files = os.listdir(os.environ["AVGS_STATE_DIR"])
    assert len(state_files) == 1 and KEY.hex() not in state_files[0]


def _sent_timestamps(sock: socket.socket, n: int) -> list[int]:
    out = []
    for _ in range(n):
        data = sock.recv(65535)
        assert data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
        out.append(int.from_bytes(data[-12:-6], "little"))
    return out


def test_outgoing_timestamps_never_go_back_across_a_restart(raw: socket.socket) -> None:
    now = time.time()
    url = f"udpout:127.0.0.1:{raw.getsockname()[1]}"
    fsw = FswLink(url, signing_key=KEY, wall_clock=lambda: now)
    for i in range(5):
        fsw.send(StatusText(f"before {i}"))
    fsw.close()
    before = _sent_timestamps(raw, 6)  # the heartbeat and five texts
    assert before == sorted(before) and len(set(before)) == 6
    fsw = FswLink(url, signing_key=KEY, wall_clock=lambda: now - 3600.0)  # the clock went back an hour
    try:
        fsw.send(StatusText("after"))
        after = _sent_timestamps(raw, 2)
    finally:
        fsw.close()
    assert min(after) > max(before)


def _pump_both(sim: VehicleLink, fsw: FswLink, k: int) -> None:
    sim.publish_state(_state(k * 20_000), force=True)
    sim.pump(0.01)
    fsw.poll(0.01)


def test_a_signed_flight_software_says_when_the_vehicle_is_unsigned() -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}", signing_key=KEY)
    try:
        _until(lambda: (sim.pump(0.02), sim.fsw_heartbeat is not None)[1])  # an unkeyed vehicle takes signed packets
        with pytest.raises(SigningError) as info:
            for k in range(1, 200):
                _pump_both(sim, fsw, k)
        assert str(info.value).startswith("MAVLink signing: the vehicle's packets are unsigned (signing key on this side only?)")
        assert "\n" not in str(info.value)
        assert k <= 3  # a state set is 9 packets: more than 5 refused in the first one
    finally:
        fsw.close()
        sim.close()


def test_ends_with_different_keys_say_so() -> None:
    # The flight software listens: the vehicle's packets reach it, signed with the other key.
    fsw = FswLink("udpin:127.0.0.1:0", signing_key=KEY)
    sim = VehicleLink(f"udpout:127.0.0.1:{_port(fsw)}", None, signing_key=OTHER_KEY)
    try:
        with pytest.raises(SigningError, match="the vehicle's packets are signed with another key") as info:
            for k in range(1, 200):
                _pump_both(sim, fsw, k)
        assert k <= 3 and "\n" not in str(info.value)
    finally:
        fsw.close()
        sim.close()
    # The vehicle listens: it never answers a flight software it cannot verify, and says why.
    sim = VehicleLink("udpin:127.0.0.1:0", None, signing_key=OTHER_KEY)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}", signing_key=KEY)
    try:
        for i in range(6):
            fsw.send(StatusText(f"cycle {i}"))
        with pytest.raises(SigningError, match="the flight software's packets are signed with another key"):
            for _ in range(100):
                sim.pump(0.02)
        assert fsw.stats.rx_packets == 0  # not admitted: nothing was sent to it
    finally:
        fsw.close()
        sim.close()


def test_a_signed_vehicle_says_when_the_flight_software_is_unsigned(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None, signing_key=KEY)
    try:
        m = _mav(1, 196)
        for i in range(6):
            raw.sendto(m.statustext_encode(6, f"unsigned {i}".encode(), 0, 0).pack(m), ("127.0.0.1", _port(sim)))
        with pytest.raises(SigningError, match="the flight software's packets are unsigned"):
            for _ in range(100):
                sim.pump(0.02)
        with pytest.raises(SigningError, match="the flight software's packets are unsigned"):
            sim.wait_for_cycle_marker(1, 1.0)
    finally:
        sim.close()


def test_an_attackers_unsigned_packets_never_end_a_healthy_signed_link(raw: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", None, signing_key=KEY)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}", signing_key=KEY)
    try:
        _until(lambda: (sim.pump(0.02), sim.fsw_heartbeat is not None)[1])
        m = _mav(1, 196)
        _deliver_sim(sim, raw, [m.named_value_int_encode(1000, b"AVGS_CYC", 1).pack(m) for _ in range(50)])
        sim.publish_state(_state(1_000_000), force=True)
        _until(lambda: (fsw.poll(0.02), fsw.latest_state() is not None)[1])
        fsw.send_cycle_marker(CycleMarker(1, 1_000_000))
        assert sim.wait_for_cycle_marker(1, 5.0, t_us=1_000_000)
        assert sim.integrity()["fsw_link"]["refused"] == {"unsigned": 50}
    finally:
        fsw.close()
        sim.close()


def test_the_ground_station_link_is_signed_with_its_own_key(udp_listener: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{udp_listener.getsockname()[1]}",
                      signing_key=KEY, gcs_signing_key=OTHER_KEY)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}", signing_key=KEY)
    try:
        _until(lambda: (sim.pump(0.02), sim.fsw_heartbeat is not None)[1])
        sim.publish_state(_state(1_000_000), force=True)
        fsw.send(Scores(1_000_000, 1, (1, 1), (0.5,), (0, 0)))
        _until(lambda: (sim.pump(0.02), sim.commands.scores is not None)[1])
        # The ground station holds the other key only: everything it gets checks out with it.
        gcs = mavlink2.MAVLink(None)
        gcs.signing.secret_key = OTHER_KEY
        gcs.robust_parsing = True
        seen: list[Any] = []
        while not any(m.get_srcComponent() == 196 and m.get_type() == "DEBUG_FLOAT_ARRAY" for m in seen):
            data = udp_listener.recv(65535)
            assert data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
            seen.extend(gcs.parse_buffer(data) or [])
        assert "BAD_DATA" not in {m.get_type() for m in seen}
        assert {(m.get_srcSystem(), m.get_srcComponent()) for m in seen} >= {(1, 1), (1, 196)}
        # ...and what it signs reaches the flight software, signed again with the flight software's key.
        g = _mav(255, 190, key=OTHER_KEY)
        udp_listener.sendto(g.heartbeat_encode(6, 8, 0, 0, 4).pack(g), sim.gcs_transport.local_address)  # type: ignore[union-attr]
        heard: list[Any] = []
        _until(lambda: (sim.pump(0.02), heard.extend(fsw.poll(0.02)),
                        any(isinstance(m, Heartbeat) and m.system_id == 255 for m in heard))[2])
        assert fsw.integrity()["refused"] == {} and sim.integrity()["gcs_link"]["refused"] == {}
    finally:
        fsw.close()
        sim.close()


def test_unsigned_ground_station_packets_are_held_back_from_a_signed_flight_software(udp_listener: socket.socket) -> None:
    sim = VehicleLink("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{udp_listener.getsockname()[1]}", signing_key=KEY)
    fsw = FswLink(f"udpout:127.0.0.1:{_port(sim)}", signing_key=KEY)
    try:
        _until(lambda: (sim.pump(0.02), sim.fsw_heartbeat is not None)[1])
        g = _mav(255, 190)
        udp_listener.sendto(g.heartbeat_encode(6, 8, 0, 0, 4).pack(g), sim.gcs_transport.local_address)  # type: ignore[union-attr]
        _until(lambda: (sim.pump(0.02), sim.stats.extra["gcs_held_back"] == 1)[1])
        sim.publish_state(_state(1_000_000), force=True)
        _until(lambda: (fsw.poll(0.02), fsw.latest_state() is not None)[1])
        assert fsw.integrity()["refused"] == {}
    finally:
        fsw.close()
        sim.close()


def test_params_of_the_checks_are_documented() -> None:
    p = FswLinkParams()
    assert (p.max_time_jump_s, p.resync_s, p.landed_max_alt_m, p.peer_timeout_s, p.max_peers) == (30.0, 3.0, 10.0, 10.0, 8)
    v = VehicleLinkParams()
    assert (v.fsw_system_id, v.fsw_component_id, v.gcs_steering) == (1, 196, False)
