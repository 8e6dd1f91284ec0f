"""The MAVLink link end to end: the flight software's FswLink against the simulator's VehicleLink.

Real pymavlink framing over UDP loopback, TCP and a pseudo-terminal pair; a
plain socket stands in for the ground station and decodes what it receives
with its own parser, so the wire format is checked independently of the
adapters' decoders.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q, quat_from_euler, quat_to_euler, rotate
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link.mavlink import (
    BIAS_VELOCITY_TYPE_MASK,
    FswLink,
    LinkError,
    LinkUrlError,
    parse_link_url,
)
from avgs_fsw.link.messages import (
    BiasVelocity,
    CycleMarker,
    GimbalPitchYaw,
    Heartbeat,
    LandingTarget,
    Scores,
    Severity,
    StatusText,
    StatusTextAssembler,
    camera_q_from_gimbal_q,
    camera_q_from_pitch_yaw,
    gimbal_q_from_camera_q,
    pitch_yaw_from_camera_q,
    split_status_text,
)
from sim_bridge.link import VehicleLink, VehicleLinkParams

pytestmark = pytest.mark.timeout(30)

KEY = bytes(range(32))


# ---------------------------------------------------------------------------
# helpers


def _pair(gcs_url: str | None = None, **kw: Any) -> tuple[VehicleLink, FswLink]:
    """A vehicle listening on a free port and a flight software sending to it, introduced."""
    fsw_kw = {k[4:]: v for k, v in kw.items() if k.startswith("fsw_")}
    sim_kw = {k: v for k, v in kw.items() if not k.startswith("fsw_")}
    sim = VehicleLink("udpin:127.0.0.1:0", gcs_url, **sim_kw)
    port = sim.fsw_transport.local_address[1]  # type: ignore[index]
    fsw = FswLink(f"udpout:127.0.0.1:{port}", **fsw_kw)
    _until(lambda: any(isinstance(m, Heartbeat) and m.component_id == 196 for m in sim.pump(0.05)))
    return sim, fsw


def _until(cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")


def _fsw_wait_state(fsw: FswLink, t_us: int, timeout_s: float = 3.0, sim: VehicleLink | None = None) -> VehicleState:
    deadline = time.monotonic() + timeout_s
    while True:
        if sim is not None:
            sim.pump()
        fsw.poll(0.05)
        s = fsw.latest_state()
        if s is not None and s.t_us >= t_us:
            return s
        if time.monotonic() > deadline:
            raise AssertionError(f"no state at {t_us} us (have {s})")


def _sim_collect(sim: VehicleLink, n_or_cond: Callable[[list[Any]], bool], timeout_s: float = 3.0) -> list[Any]:
    got: list[Any] = []
    deadline = time.monotonic() + timeout_s
    while not n_or_cond(got):
        got.extend(sim.pump(0.05))
        if time.monotonic() > deadline:
            raise AssertionError(f"only got {got}")
    return got


def _gcs_packets(sock: socket.socket, cond: Callable[[list[Any]], bool], timeout_s: float = 3.0) -> tuple[list[Any], list[bytes]]:
    """Datagrams the stand-in ground station receives, decoded by its own parser."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    msgs: list[Any] = []
    raw: list[bytes] = []
    sock.settimeout(0.05)
    deadline = time.monotonic() + timeout_s
    while not cond(msgs):
        if time.monotonic() > deadline:
            raise AssertionError(f"ground station saw only {sorted({m.get_type() for m in msgs})}")
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        raw.append(data)
        msgs.extend(parser.parse_buffer(data) or [])
    return msgs, raw


def _state(t_us: int, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(
        t_us=t_us,
        pos_ned_m=(12.5, -40.25, -812.0),
        vel_ned_mps=(3.5, -1.25, 42.0),
        att_q_wxyz=quat_from_euler(0.05, -0.1, 0.7),
        alt_agl_m=809.5,
        landed=False,
        gimbal_q_wxyz=camera_q_from_pitch_yaw(-1.3, 0.4),
    )
    base.update(kw)
    return VehicleState(**base)


def _close_all(*links: Any) -> None:
    for link in links:
        link.close()


# ---------------------------------------------------------------------------
# URLs


@pytest.mark.parametrize(
    ("url", "kind", "where"),
    [
        ("udpout:127.0.0.1:14540", "udpout", ("127.0.0.1", 14540)),
        ("udpin:0.0.0.0:14540", "udpin", ("0.0.0.0", 14540)),
        ("udp:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
        ("tcp:localhost:5760", "tcp", ("localhost", 5760)),
        ("tcpin:0.0.0.0:5760", "tcpin", ("0.0.0.0", 5760)),
        ("serial:/dev/ttyUSB0:921600", "serial", ("/dev/ttyUSB0", 921600)),
        ("/dev/pts/7:57600", "serial", ("/dev/pts/7", 57600)),
        ("/dev/ttyACM0", "serial", ("/dev/ttyACM0", 115200)),
        ("/dev/ttyS1,38400", "serial", ("/dev/ttyS1", 38400)),
    ],
)
def test_link_urls_parse(url: str, kind: str, where: tuple[Any, Any]) -> None:
    u = parse_link_url(url)
    assert u.kind == kind
    assert ((u.host, u.port) if kind != "serial" else (u.device, u.baud)) == where


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("", "empty"),
        ("udpout:127.0.0.1", "HOST:PORT"),
        ("udpout:127.0.0.1:abc", "not a number"),
        ("udpout:127.0.0.1:70000", "outside"),
        ("udpout:127.0.0.1:0", "outside"),
        ("tcp::5760", "HOST:PORT"),
        ("carrier-pigeon:1:2", "unknown link kind"),
        ("localhost", "no link kind"),
        ("serial:/dev/ttyUSB0:12345", "baud rate 12345"),
        ("serial:", "missing serial device"),
    ],
)
def test_bad_link_urls_are_named(url: str, why: str) -> None:
    with pytest.raises(LinkUrlError) as info:
        parse_link_url(url)
    assert repr(url.strip()) in str(info.value)
    assert why in str(info.value)


def test_links_that_cannot_open_say_which(tmp_path: Path) -> None:
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        FswLink("serial:/dev/does-not-exist:57600")
    not_a_tty = tmp_path / "plain-file"
    not_a_tty.write_bytes(b"")
    with pytest.raises(LinkError, match="not a serial line"):
        FswLink(f"{not_a_tty}:57600")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        with pytest.raises(LinkError, match=f"udpin:127.0.0.1:{port}"):
            FswLink(f"udpin:127.0.0.1:{port}")
    with pytest.raises(LinkError, match="32 bytes"):
        FswLink("udpout:127.0.0.1:9", signing_key=b"short")


# ---------------------------------------------------------------------------
# pure pieces of the link


def test_status_text_chunks_round_trip() -> None:
    assert split_status_text("short") == ["short"]
    exact = "a" * 100
    chunks = split_status_text(exact)
    assert chunks == ["a" * 50, "a" * 50, ""]
    long = "site r0c2 " * 13
    chunks = split_status_text(long)
    assert all(len(c) <= 50 for c in chunks) and len(chunks[-1]) < 50
    asm = StatusTextAssembler()
    results = [asm.add((1, 196), 7, i, c) for i, c in enumerate(chunks)]
    assert results[:-1] == [None] * (len(chunks) - 1) and results[-1] == long
    assert split_status_text("d\u00e9cision") == ["d?cision"]


def test_gimbal_frames_follow_the_mavlink_convention() -> None:
    # Straight down with image up to the north is gimbal pitch -90 deg, yaw 0 in MAVLink's FRD frame.
    g = gimbal_q_from_camera_q(NADIR_NORTH_UP_Q)
    roll, pitch, yaw = quat_to_euler(g)
    assert pitch == pytest.approx(-math.pi / 2, abs=1e-9)
    assert np.allclose(camera_q_from_pitch_yaw(-math.pi / 2, 0.0), NADIR_NORTH_UP_Q, atol=1e-12)
    # Level, looking east: the boresight (camera z) is east, image down (camera y) is down.
    q = camera_q_from_pitch_yaw(0.0, math.pi / 2)
    assert np.allclose(rotate(q, [0, 0, 1]), [0, 1, 0], atol=1e-12)
    assert np.allclose(rotate(q, [0, 1, 0]), [0, 0, 1], atol=1e-12)
    assert pitch_yaw_from_camera_q(q) == pytest.approx((0.0, math.pi / 2))
    assert pitch_yaw_from_camera_q(camera_q_from_pitch_yaw(-1.1, -2.0)) == pytest.approx((-1.1, -2.0))
    assert np.allclose(camera_q_from_gimbal_q(gimbal_q_from_camera_q(q)), q)


def test_scores_refuse_a_shape_that_does_not_fit() -> None:
    with pytest.raises(ValueError, match="grid"):
        Scores(0, 1, (3, 3), (1.0,) * 8)
    with pytest.raises(ValueError, match="choice"):
        Scores(0, 1, (3, 3), (1.0,) * 9, (3, 0))


# ---------------------------------------------------------------------------
# state and commands over UDP


def test_state_round_trip_over_udp() -> None:
    sim, fsw = _pair()
    try:
        assert fsw.latest_state() is None
        sent = _state(2_000_000)
        assert sim.publish_state(sent, force=True)
        got = _fsw_wait_state(fsw, sent.t_us)
        assert got.t_us == sent.t_us
        assert got.pos_ned_m == pytest.approx(sent.pos_ned_m, abs=1e-4)
        assert got.vel_ned_mps == pytest.approx(sent.vel_ned_mps, abs=1e-5)
        assert got.att_q_wxyz == pytest.approx(sent.att_q_wxyz, abs=1e-6)
        assert got.alt_agl_m == pytest.approx(809.5, abs=1e-3)  # above DISTANCE_SENSOR's 655 m: from ALTITUDE
        assert got.gimbal_q_wxyz == pytest.approx(sent.gimbal_q_wxyz, abs=1e-6)
        assert got.landed is False
        times = fsw.state_times()
        assert times.position is not None and times.position.t_us == sent.t_us
        assert times.attitude is not None and times.attitude.t_us == sent.t_us
        assert times.gimbal is not None and times.altitude is not None and times.vehicle_heartbeat is not None
        assert fsw.vehicle_time_us == sent.t_us

        # Not due yet at 50 Hz: nothing goes out; at the next slot it does.
        assert not sim.publish_state(_state(2_010_000))
        slow = (0.0, 0.0, 0.5)
        assert sim.publish_state(_state(2_020_000, vel_ned_mps=slow, alt_agl_m=3.25, gimbal_q_wxyz=None))
        got = _fsw_wait_state(fsw, 2_020_000)
        assert got.alt_agl_m == pytest.approx(3.25, abs=1e-3)
        assert got.landed is False
        assert sim.publish_state(_state(2_040_000, vel_ned_mps=(0.0, 0.0, 0.0), alt_agl_m=0.0, landed=True,
                                        gimbal_q_wxyz=None))
        got = _fsw_wait_state(fsw, 2_040_000)
        assert got.landed is True
        assert got.gimbal_q_wxyz == pytest.approx(sent.gimbal_q_wxyz, abs=1e-6)  # last report kept
        assert fsw.state_times().gimbal.t_us == 2_000_000  # type: ignore[union-attr]  # ...and visibly old
        assert fsw.stats.rx_bad == 0
    finally:
        _close_all(fsw, sim)


def test_commands_round_trip_over_udp(udp_listener: socket.socket) -> None:
    sim, fsw = _pair(f"udpout:127.0.0.1:{udp_listener.getsockname()[1]}")
    try:
        sim.publish_state(_state(5_000_000), force=True)
        _fsw_wait_state(fsw, 5_000_000)
        long_text = "cycle 5: site r0c2 at (31.2, -7.9) m, bias (1.20, -0.35) m/s, fom min 0.118"
        commands = [
            BiasVelocity(5_000_000, (1.25, -0.375)),
            LandingTarget(5_000_000, (31.25, -7.875, 0.5)),
            GimbalPitchYaw(-1.25, 0.5),
            GimbalPitchYaw(-0.75, -0.25, yaw_in_earth_frame=False, pitch_rate_radps=0.5),
            StatusText(long_text, Severity.INFO),
            Scores(5_000_000, 5, (3, 3), tuple(0.125 * i for i in range(9)), (0, 2)),
            Scores(5_000_000, 5, (2, 3), (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), None),
            CycleMarker(5, 5_000_000),
        ]
        for c in commands:
            fsw.send(c)
        got = _sim_collect(sim, lambda g: any(isinstance(m, CycleMarker) for m in g))
        got = [m for m in got if not isinstance(m, Heartbeat)]
        assert got == commands
        assert sim.commands.bias_velocity == commands[0]
        assert sim.commands.gimbal == commands[3]
        assert sim.last_cycle_marker == CycleMarker(5, 5_000_000)

        # What a ground station decodes on its own: the frames, masks and names of the ICD.
        msgs, _ = _gcs_packets(udp_listener, lambda ms: any(m.get_type() == "NAMED_VALUE_INT" and m.get_srcComponent() == 196
                                                            for m in ms))
        by_type: dict[str, list[Any]] = {}
        for m in msgs:
            if m.get_srcComponent() == 196:
                by_type.setdefault(m.get_type(), []).append(m)
        sp = by_type["SET_POSITION_TARGET_LOCAL_NED"][0]
        assert BIAS_VELOCITY_TYPE_MASK == 3559
        assert (sp.coordinate_frame, sp.type_mask) == (mavlink2.MAV_FRAME_LOCAL_NED, 3559)
        assert (sp.target_system, sp.target_component, sp.vx, sp.vy) == (1, 1, 1.25, -0.375)
        lt = by_type["LANDING_TARGET"][0]
        assert (lt.position_valid, lt.frame, lt.x, lt.y, lt.z) == (1, mavlink2.MAV_FRAME_LOCAL_NED, 31.25, -7.875, 0.5)
        assert lt.time_usec == 5_000_000 and lt.distance > 800
        g0, g1 = by_type["GIMBAL_MANAGER_SET_PITCHYAW"]
        assert g0.flags & mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME and (g0.target_system, g0.target_component) == (1, 1)
        assert g1.flags & mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME and math.isnan(g1.yaw_rate)
        texts = by_type["STATUSTEXT"]
        assert len(texts) == 2 and {t.id for t in texts} != {0} and [t.chunk_seq for t in texts] == [0, 1]
        assert "".join(t.text for t in texts) == long_text
        fom = by_type["DEBUG_FLOAT_ARRAY"][0]
        assert fom.name == "AVGS_FOM" and fom.array_id == 5 and fom.data[:5] == [3.0, 3.0, 0.0, 2.0, 0.0]
        named = {m.name: m.value for m in by_type["NAMED_VALUE_FLOAT"]}
        assert (named["FOM_00"], named["FOM_12"], named["FOM_22"]) == (1.0, 6.0, 1.0)  # 2x3 over 3x3
        marker = by_type["NAMED_VALUE_INT"][0]
        assert (marker.name, marker.value, marker.time_boot_ms) == ("AVGS_CYC", 5, 5000)
    finally:
        _close_all(fsw, sim)


def test_invalid_commands_are_refused_and_counted() -> None:
    sim, fsw = _pair()
    try:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=196)
        bad = [
            # position setpoint, not a bias velocity
            mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0b110111111000, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0),
            # bias in a body frame
            mav.set_position_target_local_ned_encode(0, 1, 1, 8, BIAS_VELOCITY_TYPE_MASK, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0),
            mav.landing_target_encode(0, 0, 1, 0, 0, 0, 0, 0, 1, 2, 3, (1, 0, 0, 0), 3, 0),  # position not valid
            mav.gimbal_manager_set_pitchyaw_encode(1, 1, 0, 154, float("nan"), 0, 0, 0),
        ]
        port = sim.fsw_transport.local_address[1]  # type: ignore[index]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for m in bad:
                raw.sendto(m.pack(mav), ("127.0.0.1", port))
            raw.sendto(b"\xfd\x09garbage-that-is-not-mavlink", ("127.0.0.1", port))
            _until(lambda: (sim.pump(0.05), sim.stats.rx_invalid >= 4 and sim.stats.rx_bad >= 1)[1])
        assert sim.commands.bias_velocity is None and sim.commands.landing_target is None and sim.commands.gimbal is None
    finally:
        _close_all(fsw, sim)


def test_flight_software_decodes_any_conforming_vehicle() -> None:
    """A vehicle other than ours: vehicle-frame gimbal yaw, a short-range radar, bad values refused."""
    fsw = FswLink("udpin:127.0.0.1:0")
    port = fsw.transport.local_address[1]  # type: ignore[index]
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gimbal = mavlink2.MAVLink(None, srcSystem=1, srcComponent=154)
    body_q = quat_from_euler(0.0, 0.0, math.radians(30.0))
    # Nadir camera, image up along the nose: in the vehicle frame, gimbal pitch -90, yaw 0.
    g_vehicle = gimbal_q_from_camera_q(camera_q_from_pitch_yaw(-math.pi / 2, 0.0))
    packets = [
        ap.attitude_quaternion_encode(7000, *body_q, 0, 0, 0).pack(ap),
        ap.distance_sensor_encode(7000, 10, 4000, 1234, 3, 0, 25, 255).pack(ap),
        gimbal.gimbal_device_attitude_status_encode(
            0, 0, 7000, mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, g_vehicle, 0, 0, 0, 0).pack(gimbal),
        ap.local_position_ned_encode(7000, 1, 2, -12, 0, 0, 2.4).pack(ap),
        ap.local_position_ned_encode(7020, float("nan"), 2, -12, 0, 0, 2.4).pack(ap),
        ap.attitude_quaternion_encode(7020, 0, 0, 0, 0, 0, 0, 0).pack(ap),
        ap.distance_sensor_encode(7020, 10, 4000, 4001, 3, 0, 25, 255).pack(ap),  # out of range: no reading
    ]
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for pkt in packets:
                raw.sendto(pkt, ("127.0.0.1", port))
            _until(lambda: (fsw.poll(0.05), fsw.stats.rx_packets >= len(packets))[1])
        s = fsw.latest_state()
        assert s is not None and s.t_us == 7_000_000
        assert s.alt_agl_m == pytest.approx(12.34)
        assert s.gimbal_q_wxyz == pytest.approx(camera_q_from_pitch_yaw(-math.pi / 2, math.radians(30.0)), abs=1e-6)
        assert fsw.stats.rx_invalid == 2
        assert fsw.state_times().altitude.t_us == 7_000_000  # type: ignore[union-attr]
    finally:
        fsw.close()


def test_a_vehicle_link_that_fails_to_open_leaves_nothing_open(tmp_path: Path) -> None:
    with pytest.raises(LinkError, match="flight.tlog"):
        VehicleLink("udpin:127.0.0.1:0", "udpout:127.0.0.1:14550", tlog_path=tmp_path / "missing-dir" / "flight.tlog")
    with pytest.raises(LinkUrlError, match="nowhere"):
        VehicleLink("udpin:127.0.0.1:0", "nowhere")


# ---------------------------------------------------------------------------
# lockstep handshake


def test_cycle_marker_wait_times_out_and_matches() -> None:
    sim, fsw = _pair()
    try:
        t0 = time.monotonic()
        assert sim.wait_for_cycle_marker(1, 0.2) is False
        assert 0.19 <= time.monotonic() - t0 < 1.5
        assert sim.stats.extra["cycle_timeouts"] == 1

        sim.publish_state(_state(3_000_000), force=True)  # the boundary the flight software answers
        fsw.send(BiasVelocity(3_000_000, (0.5, 0.25)))
        fsw.send(CycleMarker(3, 3_000_000))
        idle_calls: list[int] = []
        assert sim.wait_for_cycle_marker(3, 2.0, on_idle=lambda: idle_calls.append(1))
        # A later cycle is not answered by an older marker; a late answer never counts forward.
        assert sim.wait_for_cycle_marker(4, 0.05) is False
        assert sim.wait_for_cycle_marker(None, 0.05, t_us=3_000_000)
        assert sim.wait_for_cycle_marker(None, 0.05, t_us=4_000_000) is False
        # What arrived while waiting is handed over by the next pump.
        got = [m for m in sim.pump() if not isinstance(m, Heartbeat)]
        assert got == [BiasVelocity(3_000_000, (0.5, 0.25)), CycleMarker(3, 3_000_000)]
        assert sim.stats.extra["cycle_timeouts"] == 3
    finally:
        _close_all(fsw, sim)


def test_lockstep_cycle_exchange_answers_every_cycle_whole() -> None:
    """Sim publishes at the boundary, the FSW answers with a full command set, the sim resumes: every
    cycle answered and every command in before its marker (the time it takes is `avgs bench`'s, not a test's)."""
    sim, fsw = _pair()
    try:
        samples = []
        got: list[object] = []
        for k in range(1, 61):
            t_us = k * 1_000_000
            t0 = time.perf_counter()
            sim.publish_state(_state(t_us), force=True)
            state = _fsw_wait_state(fsw, t_us)
            fsw.send(BiasVelocity(t_us, (0.5, -0.5)))
            fsw.send(LandingTarget(t_us, (1.0, 2.0, 0.0)))
            fsw.send(GimbalPitchYaw(-1.5, 0.0))
            fsw.send(StatusText(f"cycle {k}: site r1c1"))
            fsw.send(Scores(t_us, k, (3, 3), (1.0,) * 9, (1, 1)))
            fsw.send(CycleMarker(k, state.t_us))
            assert sim.wait_for_cycle_marker(k, 2.0)
            samples.append(time.perf_counter() - t0)
            answer = sim.pump()
            assert [type(m).__name__ for m in answer if not isinstance(m, (Heartbeat, StatusText))] == [
                "BiasVelocity", "LandingTarget", "GimbalPitchYaw", "Scores", "CycleMarker"]
            got.extend(answer)
        assert sum(isinstance(m, CycleMarker) for m in got) == 60
        median_ms = statistics.median(samples) * 1e3
        print(f"lockstep cycle exchange: median {median_ms:.3f} ms, max {max(samples) * 1e3:.3f} ms")
    finally:
        _close_all(fsw, sim)


# ---------------------------------------------------------------------------
# router, wire format, signing, telemetry log


def test_router_shows_both_components_to_a_ground_station(udp_listener: socket.socket) -> None:
    gcs_port = udp_listener.getsockname()[1]
    sim, fsw = _pair(f"udpout:127.0.0.1:{gcs_port}")
    try:
        sim.publish_state(_state(1_000_000, pos_ned_m=(1000.0, 2000.0, -500.0)), force=True, propellant_fraction=0.62)
        _fsw_wait_state(fsw, 1_000_000)
        fsw.send(StatusText("cycle 1: site r2c0"))
        fsw.send(Scores(1_000_000, 1, (3, 3), (0.5,) * 9, (2, 0)))
        fsw.send_heartbeat()
        _sim_collect(sim, lambda g: any(isinstance(m, Scores) for m in g))

        def seen_all(ms: list[Any]) -> bool:
            hb = {(m.get_srcSystem(), m.get_srcComponent()) for m in ms if m.get_type() == "HEARTBEAT"}
            types = {m.get_type() for m in ms}
            return {(1, 1), (1, 196), (1, 154), (1, 100)} <= hb and {"STATUSTEXT", "DEBUG_FLOAT_ARRAY", "NAMED_VALUE_FLOAT", "GLOBAL_POSITION_INT", "BATTERY_STATUS"} <= types

        msgs, raw = _gcs_packets(udp_listener, seen_all)
        hb = {(m.get_srcSystem(), m.get_srcComponent()): m for m in msgs if m.get_type() == "HEARTBEAT"}
        assert hb[(1, 196)].type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb[(1, 1)].type == mavlink2.MAV_TYPE_ROCKET and hb[(1, 1)].autopilot == mavlink2.MAV_AUTOPILOT_PX4
        assert hb[(1, 154)].type == mavlink2.MAV_TYPE_GIMBAL and hb[(1, 100)].type == mavlink2.MAV_TYPE_CAMERA
        st = next(m for m in msgs if m.get_type() == "STATUSTEXT")
        assert (st.text, st.severity, st.get_srcComponent()) == ("cycle 1: site r2c0", mavlink2.MAV_SEVERITY_INFO, 196)
        gp = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
        p = VehicleLinkParams()
        assert gp.lat / 1e7 == pytest.approx(p.origin_lat_deg + math.degrees(1000.0 / p.planet_radius_m), abs=1e-6)
        assert gp.lon / 1e7 == pytest.approx(
            p.origin_lon_deg + math.degrees(2000.0 / (p.planet_radius_m * math.cos(math.radians(p.origin_lat_deg)))), abs=1e-6)
        assert gp.relative_alt == 500_000
        assert next(m for m in msgs if m.get_type() == "BATTERY_STATUS").battery_remaining == 62
        assert all(d[0] == 0xFD for d in raw), "every datagram to the ground station is MAVLink 2"

        # Ground station -> flight software, and a camera information request answered by 1/100.
        gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        sim_addr = sim.gcs_transport.local_address  # type: ignore[union-attr]
        udp_listener.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), ("127.0.0.1", sim_addr[1]))
        req = gcs.command_long_encode(1, 100, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 259, 0, 0, 0, 0, 0, 0)
        udp_listener.sendto(req.pack(gcs), ("127.0.0.1", sim_addr[1]))
        seen: list[Any] = []
        _until(lambda: (sim.pump(0.02), seen.extend(fsw.poll(0.02)), any(isinstance(m, Heartbeat) and m.system_id == 255 for m in seen))[2])
        msgs, _ = _gcs_packets(udp_listener, lambda ms: any(m.get_type() == "CAMERA_INFORMATION" for m in ms))
        info = next(m for m in msgs if m.get_type() == "CAMERA_INFORMATION")
        assert info.get_srcComponent() == 100 and (info.resolution_h, info.resolution_v) == (300, 300)
        assert sim.stats.forwarded > 0
    finally:
        _close_all(fsw, sim)


def test_every_packet_is_mavlink2_both_ways() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.bind(("127.0.0.1", 0))
        raw.settimeout(2.0)
        port = raw.getsockname()[1]
        fsw = FswLink(f"udpout:127.0.0.1:{port}")
        try:
            fsw.send(StatusText("hello"))
            fsw.send(CycleMarker(1, 1000))
            datagrams = [raw.recvfrom(65535)[0] for _ in range(3)]
            assert [d[0] for d in datagrams] == [0xFD, 0xFD, 0xFD]
        finally:
            fsw.close()
        sim = VehicleLink(f"udpout:127.0.0.1:{port}", None)
        try:
            sim.publish_state(_state(1_000_000), force=True)
            datagrams = [raw.recvfrom(65535)[0] for _ in range(8)]
            assert all(d[0] == 0xFD for d in datagrams)
        finally:
            sim.close()


_MAVUTIL_FIRST = r"""
import socket, sys
from pymavlink import mavutil  # selects its MAVLink 1 'all' dialect process-wide
from avgs_fsw.link.mavlink import FswLink
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
raw.bind(("127.0.0.1", 0)); raw.settimeout(5)
link = FswLink("udpout:127.0.0.1:%d" % raw.getsockname()[1])
print(raw.recvfrom(1024)[0][0], mavutil.mavlink.WIRE_PROTOCOL_VERSION)
"""


def test_mavutil_in_the_same_process_does_not_change_the_wire() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAVLINK")}
    out = subprocess.run([sys.executable, "-c", _MAVUTIL_FIRST], capture_output=True, text=True, env=env, timeout=20, check=True)
    assert out.stdout.split() == ["253", "1.0"]


def test_signed_link_accepts_its_key_only(udp_listener: socket.socket, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path))
    sim, fsw = _pair(f"udpout:127.0.0.1:{udp_listener.getsockname()[1]}", signing_key=KEY, fsw_signing_key=KEY)
    try:
        sim.publish_state(_state(1_000_000), force=True)
        _fsw_wait_state(fsw, 1_000_000)
        fsw.send(CycleMarker(1, 1_000_000))
        assert sim.wait_for_cycle_marker(1, 2.0)
        _, raw = _gcs_packets(udp_listener, lambda ms: len(ms) > 5)
        assert all(d[0] == 0xFD and d[2] & mavlink2.MAVLINK_IFLAG_SIGNED for d in raw)
        assert fsw.stats.rx_bad == 0 and sim.stats.rx_bad == 0
    finally:
        _close_all(fsw, sim)

    port_holder = VehicleLink("udpin:127.0.0.1:0", None, signing_key=KEY)
    port = port_holder.fsw_transport.local_address[1]  # type: ignore[index]
    intruders = [FswLink(f"udpout:127.0.0.1:{port}", signing_key=bytes(32)), FswLink(f"udpout:127.0.0.1:{port}")]
    try:
        for i, f in enumerate(intruders):
            f.send(CycleMarker(10 + i, 0))
        _until(lambda: (port_holder.pump(0.05), port_holder.stats.rx_bad >= 4)[1])
        assert port_holder.last_cycle_marker is None
    finally:
        _close_all(port_holder, *intruders)

    lenient = VehicleLink("udpin:127.0.0.1:0", None, signing_key=KEY, allow_unsigned=True)
    port = lenient.fsw_transport.local_address[1]  # type: ignore[index]
    wrong_key = FswLink(f"udpout:127.0.0.1:{port}", signing_key=bytes(32))
    unsigned = FswLink(f"udpout:127.0.0.1:{port}")
    try:
        wrong_key.send(CycleMarker(50, 0))
        unsigned.send(CycleMarker(7, 0))
        assert lenient.wait_for_cycle_marker(7, 2.0)
        _until(lambda: (lenient.pump(0.05), lenient.stats.rx_bad >= 2)[1])
        assert lenient.last_cycle_marker == CycleMarker(7, 0)  # unsigned admitted, the wrong key never
    finally:
        _close_all(lenient, wrong_key, unsigned)


_READ_TLOG = r"""
import json, sys
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1])
rows = []
while True:
    m = log.recv_match()
    if m is None:
        break
    rows.append([m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m._timestamp, getattr(m, "time_boot_ms", None),
                 getattr(m, "name", None)])
print(json.dumps(rows))
"""


def test_tlog_is_readable_by_pymavlink(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"
    epoch_us = 1_700_000_000_000_000
    sim, fsw = _pair(tlog_path=tlog, unix_epoch_us=epoch_us)
    try:
        for k in range(1, 4):
            sim.publish_state(_state(k * 1_000_000), force=True)
            _fsw_wait_state(fsw, k * 1_000_000)
            fsw.send(StatusText(f"cycle {k}"))
            fsw.send(CycleMarker(k, k * 1_000_000))
            assert sim.wait_for_cycle_marker(k, 2.0)
        records = sim.stats.extra["tlog_records"]
    finally:
        _close_all(fsw, sim)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAVLINK")}
    out = subprocess.run([sys.executable, "-c", _READ_TLOG, str(tlog)], capture_output=True, text=True, env=env, timeout=20, check=True)
    rows = json.loads(out.stdout)
    assert len(rows) == records
    assert "BAD_DATA" not in {r[0] for r in rows}
    sources = {(r[1], r[2]) for r in rows if r[0] == "HEARTBEAT"}
    assert {(1, 1), (1, 196), (1, 154), (1, 100)} <= sources
    markers = [r for r in rows if r[0] == "NAMED_VALUE_INT" and r[5] == "AVGS_CYC"]
    assert [r[4] for r in markers] == [1000, 2000, 3000]
    # The log's clock is the flight's: epoch plus vehicle time.
    for r in rows:
        if r[0] == "LOCAL_POSITION_NED":
            assert r[3] == pytest.approx(epoch_us / 1e6 + r[4] / 1e3, abs=1e-5)
    # Times never go back (the two low bits are the link: 0 vehicle, 1 flight software, 2 ground station).
    stamps = [round(r[3] * 1e6) for r in rows]
    assert all(b & ~3 >= a & ~3 for a, b in zip(stamps, stamps[1:], strict=False))
    links = {s & 3 for s in stamps}
    assert links == {0, 1}


# ---------------------------------------------------------------------------
# other transports


def test_state_and_commands_over_a_serial_line(pty_link: Any) -> None:
    sim = VehicleLink(f"serial:{pty_link.a}:921600", None)
    fsw = FswLink(f"{pty_link.b}:921600")
    try:
        # A burst nobody reads for a while must arrive whole and in order.
        for i in range(1, 201):
            sim.publish_state(_state(i * 20_000))
        got = _fsw_wait_state(fsw, 200 * 20_000, timeout_s=5.0, sim=sim)
        assert got.pos_ned_m == pytest.approx((12.5, -40.25, -812.0), abs=1e-4)
        assert fsw.stats.rx_bad == 0
        for k in range(1, 4):
            t_us = 4_000_000 + k * 1_000_000
            sim.publish_state(_state(t_us), force=True)
            _fsw_wait_state(fsw, t_us)
            fsw.send(BiasVelocity(t_us, (float(k), -1.0)))
            fsw.send(StatusText("x" * 75))
            fsw.send(CycleMarker(k, t_us))
            assert sim.wait_for_cycle_marker(k, 3.0)
        cmds = [m for m in sim.pump() if not isinstance(m, Heartbeat)]
        assert [m for m in cmds if isinstance(m, BiasVelocity)] == [BiasVelocity(4_000_000 + k * 1_000_000, (float(k), -1.0)) for k in range(1, 4)]
        assert [m for m in cmds if isinstance(m, StatusText)] == [StatusText("x" * 75)] * 3
        assert sim.stats.rx_bad == 0
    finally:
        _close_all(fsw, sim)


def test_state_over_tcp() -> None:
    sim = VehicleLink("tcpin:127.0.0.1:0", None)
    port = sim.fsw_transport.local_address[1]  # type: ignore[index]
    fsw = FswLink(f"tcp:127.0.0.1:{port}")
    try:
        _until(lambda: any(isinstance(m, Heartbeat) for m in sim.pump(0.05)))
        sim.publish_state(_state(1_000_000), force=True)
        assert _fsw_wait_state(fsw, 1_000_000).alt_agl_m == pytest.approx(809.5, abs=1e-3)
        fsw.send(CycleMarker(1, 1_000_000))
        assert sim.wait_for_cycle_marker(1, 2.0)
    finally:
        _close_all(fsw, sim)


def test_the_link_filters_positions_when_given_a_filter() -> None:
    from avgs_fsw.core.navfilter import PositionFilter

    sim, fsw = _pair()
    try:
        fsw.position_filter = PositionFilter(2.0)
        first = _state(2_000_000, pos_ned_m=(10.0, 0.0, -800.0), vel_ned_mps=(0.0, 0.0, 0.0))
        assert sim.publish_state(first, force=True)
        assert _fsw_wait_state(fsw, first.t_us).pos_ned_m == pytest.approx((10.0, 0.0, -800.0), abs=1e-4)
        jump = _state(2_020_000, pos_ned_m=(12.0, 0.0, -800.0), vel_ned_mps=(0.0, 0.0, 0.0))
        assert sim.publish_state(jump, force=True)
        got = _fsw_wait_state(fsw, jump.t_us)
        # pulled by dt / tau = 0.01 of the 2 m jump, not taken whole; the velocity as it came
        assert got.pos_ned_m == pytest.approx((10.02, 0.0, -800.0), abs=1e-3)
        assert got.vel_ned_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    finally:
        _close_all(fsw, sim)


def test_the_executive_gives_the_link_the_guidance_s_position_filter() -> None:
    from avgs_fsw.camera.replay import ReplayCameraDriver
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.core.navfilter import PositionFilter
    from avgs_fsw.executive import Executive

    sim, fsw = _pair()
    try:
        Executive(fsw, ReplayCameraDriver(), GuidanceParams())
        assert fsw.position_filter is None  # off by default: the fixes as they come
        Executive(fsw, ReplayCameraDriver(), GuidanceParams(nav_filter_tau_s=3.0))
        assert isinstance(fsw.position_filter, PositionFilter) and fsw.position_filter.tau_s == 3.0
    finally:
        _close_all(fsw, sim)


def test_a_request_the_camera_can_never_serve_is_a_missing_scan_not_a_crash(tmp_path: Path) -> None:
    """Several rasters asked of a camera that reads one (the replay driver): the driver refuses the request;
    the cycle counts a missing scan and says why, and the flight software flies on."""
    import cv2
    import numpy as np

    from avgs_fsw.camera.replay import ReplayCameraDriver, ReplayOptions
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.core.scan import Raster, ScanRequest
    from avgs_fsw.executive import Executive

    cv2.imwrite(str(tmp_path / "frame.png"), np.full((300, 300), 128, np.uint8))
    camera = ReplayCameraDriver(ReplayOptions(path=str(tmp_path)))
    camera.open()
    sim, fsw = _pair()
    try:
        said: list[str] = []
        ex = Executive(fsw, camera, GuidanceParams())
        ex._say = lambda ev, severity=None: said.append(f"{ev.kind}: {ev.text}")  # type: ignore[method-assign]
        state = _state(3_000_000)
        assert sim.publish_state(state, force=True)
        _fsw_wait_state(fsw, state.t_us)
        req = ScanRequest(7, (0.0, 0.0), 0.2, extra_rasters=(Raster((0.05, 0.0), 0.01),))
        ex.state = dataclasses.replace(ex.state, outstanding=req, outstanding_t_us=2_000_000)
        ex._outstanding = req
        ex._cycle(3_000_000, 0)
        assert ex.stats.scans_missing == 1 and ex.stats.cycles == 1
        assert any(t.startswith("scan_rejected: camera cannot take request 7") for t in said), said
    finally:
        camera.close()
        _close_all(fsw, sim)


@pytest.mark.parametrize("gimbal", [True, False])
def test_a_vehicle_that_reports_no_gimbal_is_flown_as_a_fixed_camera(tmp_path: Path, gimbal: bool) -> None:
    """`guided` points a gimbal at each scan (the default), but only one the vehicle reports: a vehicle whose
    state carries no gimbal attitude gets no gimbal command, its scans are placed electronically for the
    body-fixed camera, and the flight software says so once."""
    import cv2
    import numpy as np

    from avgs_fsw.camera.replay import ReplayCameraDriver, ReplayOptions
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.executive import Executive

    cv2.imwrite(str(tmp_path / "frame.png"), np.full((300, 300), 128, np.uint8))
    camera = ReplayCameraDriver(ReplayOptions(path=str(tmp_path), match="order"))
    camera.open()
    sim, fsw = _pair()
    try:
        said: list[str] = []
        ex = Executive(fsw, camera, GuidanceParams(activation_alt_m=1000.0))
        assert ex.guidance.point_gimbal
        ex._say = lambda ev, severity=None: said.append(f"{ev.kind}: {ev.text}")  # type: ignore[method-assign]
        for k in range(1, 4):
            state = _state(k * 1_000_000, pos_ned_m=(0.0, 0.0, -800.0), vel_ned_mps=(0.0, 0.0, 40.0),
                           att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=800.0,
                           **({} if gimbal else {"gimbal_q_wxyz": None}))
            assert sim.publish_state(state, force=True)
            _fsw_wait_state(fsw, state.t_us)
            ex._cycle(state.t_us, 0)
            _until(lambda: sim.pump(0.02) is not None and (not gimbal or sim.commands.gimbal is not None))
        assert ex.stats.cycles == 3 and ex.state.outstanding is not None  # it scans either way
        if gimbal:
            assert sim.commands.gimbal is not None  # pointed at the scan
            assert not any(t.startswith("gimbal:") for t in said)
        else:
            sim.pump(0.2)
            assert sim.commands.gimbal is None  # nothing to point
            assert sum(t.startswith("gimbal: no gimbal attitude") for t in said) == 1, said
    finally:
        camera.close()
        _close_all(fsw, sim)
