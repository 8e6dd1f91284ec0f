"""Real ground stations watch a real landing: MAVSDK-Python in-process, MAVProxy as a program of its own.

Each test flies a SIL landing (`hil.sil.run_sil`: the simulator and the flight
software as separate processes) whose ground-station link points at the
client. What is asserted is what the client itself reports: discovery, the
flight mode by name, health, home, the AVGS texts, both components'
parameters, and a PARAM_SET from an unauthorised ground station refused.

MAVSDK is in the test extra. MAVProxy pulls GUI packages and lives in its
own environment: `AVGS_MAVPROXY` names its `mavproxy.py` (else one on PATH);
without it the MAVProxy test is skipped with the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

from avgs_fsw.link.param_table import GUIDANCE_PARAM_SPECS
from hil.sil import SilOptions, run_sil
from sim_bridge.link.mavlink_vehicle import VehicleLinkParams
from sim_bridge.link.vehicle_params import VEHICLE_PARAM_SPECS

FAST_SURFACE = ("surface.spacing_m=0.25",)
SEED = 1


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def sil_env(monkeypatch: pytest.MonkeyPatch, avgs_cache_dir: Path) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    monkeypatch.delenv("AVGS_SIGNING_KEY", raising=False)
    monkeypatch.delenv("AVGS_GCS_SIGNING_KEY", raising=False)


class _Landing:
    """`run_sil` on a thread: the summary, or the exception it raised."""

    def __init__(self, opts: SilOptions) -> None:
        self.summary: dict[str, Any] | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(opts,), name="sil", daemon=True)

    def _run(self, opts: SilOptions) -> None:
        try:
            self.summary = run_sil(opts)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def start(self) -> None:
        self._thread.start()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def join(self, timeout_s: float) -> dict[str, Any]:
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the landing did not end"
        if self.error is not None:
            raise self.error
        assert self.summary is not None
        return self.summary


def _decisions(run_dir: Path) -> list[str]:
    texts = []
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e.get("kind") == "event" and e.get("event") == "decision":
            texts.append(f"AVGS {e['text']}")
    return texts


# ---------------------------------------------------------------------------
# MAVSDK


async def _collect(stream: AsyncIterator[Any], into: list[Any]) -> None:
    async for item in stream:
        into.append(item)


@pytest.mark.timeout(400)
def test_mavsdk_sees_a_landing_with_named_modes_health_home_texts_and_parameters(
        sil_env: None, tmp_path: Path) -> None:
    mavsdk = pytest.importorskip("mavsdk.asyncio", reason="MAVSDK-Python (the test extra) is not installed")
    from mavsdk.asyncio.plugins.param import ParamAsync, ProtocolVersion
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    port = _free_udp_port()
    run_dir = tmp_path / "run"
    # Real time: the landing lasts as long as the flight (about 40 s), so that every question MAVSDK asks is
    # answered while the vehicle is there (a MAVSDK call whose vehicle goes away may never return).
    landing = _Landing(SilOptions(seed=SEED, overrides=FAST_SURFACE, out=run_dir, gcs_url=f"udpout:127.0.0.1:{port}",
                                  lockstep=False, plots=False, save_scans=False))
    seen: dict[str, list[Any]] = {"modes": [], "health": [], "home": [], "texts": [], "landed": [], "battery": []}
    got: dict[str, Any] = {}

    async def watch() -> None:
        drone = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            await drone.add_any_connection(f"udpin://127.0.0.1:{port}")  # listening before the vehicle starts
            landing.start()
            system = await drone.first_autopilot(timeout_s=60.0)
            assert system is not None, "MAVSDK found no autopilot"
            got["system_id"] = await system.get_system_id()
            tel = TelemetryAsync(system)
            tasks = [asyncio.create_task(_collect(stream, seen[key])) for key, stream in (
                ("modes", tel.subscribe_flight_mode()), ("health", tel.subscribe_health()),
                ("home", tel.subscribe_home()), ("texts", tel.subscribe_status_text()),
                ("landed", tel.subscribe_landed_state()), ("battery", tel.subscribe_battery()))]
            params = ParamAsync(system)
            got["vehicle_params"] = await asyncio.wait_for(params.get_all_params(), 30.0)
            with contextlib.suppress(Exception):  # MAVSDK 4.1 reports UNKNOWN here but has selected it
                await asyncio.wait_for(params.select_component(196, ProtocolVersion.V1), 10.0)
            got["avgs_params"] = await asyncio.wait_for(params.get_all_params(), 30.0)
            try:
                await asyncio.wait_for(params.set_param_float("AVGS_LOCK_ALT", 20.0), 30.0)
                got["set"] = "accepted"
            except Exception as exc:  # noqa: BLE001 - its text is the assertion
                got["set"] = str(exc)
            got["components"] = await system.component_ids()
            got["in_flight_when_asked"] = not landing.done
            while not landing.done:
                await asyncio.sleep(0.1)
            await asyncio.sleep(0.2)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        finally:
            drone.destroy()

    asyncio.run(asyncio.wait_for(watch(), 300.0))
    summary = landing.join(60.0)
    assert got["in_flight_when_asked"]
    assert summary["verdict"] in ("safe", "unsafe") and summary["missed_cycles"] == 0

    # discovery: the lander's system, its autopilot and the AVGS component
    assert got["system_id"] == 1
    assert {1, 196} <= set(got["components"])

    # the flight mode by name: the descent phases as PX4's modes, never UNKNOWN
    modes = set(seen["modes"])
    assert FlightMode.UNKNOWN not in modes, modes
    assert {FlightMode.OFFBOARD, FlightMode.LAND} <= modes, modes
    assert modes <= {FlightMode.READY, FlightMode.MISSION, FlightMode.OFFBOARD, FlightMode.LAND}
    landed = set(seen["landed"])
    assert {LandedState.LANDING, LandedState.ON_GROUND} <= landed, landed

    # health true where it is true: IMU, local position (Doppler radar), home, pre-flight checks; no GNSS on Mars
    assert seen["health"], "no health"
    h = seen["health"][-1]
    assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
    assert h.is_local_position_ok and h.is_home_position_ok and h.is_armable
    assert not h.is_global_position_ok and not h.is_magnetometer_calibration_ok

    # home: the local origin on the datum
    p = VehicleLinkParams()
    assert seen["home"], "no home"
    home = seen["home"][-1]
    assert home.latitude_deg == pytest.approx(p.origin_lat_deg, abs=1e-6)
    assert home.longitude_deg == pytest.approx(p.origin_lon_deg, abs=1e-6)

    # the propellant gauge, never the 65.535 V of an unknown voltage
    assert seen["battery"]
    assert all(0.0 <= b.remaining_percent <= 100.0 and b.voltage_v != pytest.approx(65.535) for b in seen["battery"])

    # every AVGS decision of the flight reached MAVSDK
    texts = {t.text for t in seen["texts"]}
    decisions = _decisions(run_dir)
    assert len(decisions) >= 10
    missing = [d for d in decisions if d[:50] not in {t[:50] for t in texts}]
    assert not missing, missing[:3]

    # both components' parameters, with the values the flight used
    vehicle = {q.name: q.value for q in got["vehicle_params"].int_params + got["vehicle_params"].float_params}
    assert set(vehicle) == {s.name for s in VEHICLE_PARAM_SPECS}
    assert vehicle["SIM_TELEM_HZ"] == pytest.approx(p.telemetry_rate_hz) and vehicle["SIM_FSW_COMPID"] == 196
    avgs = {q.name: q.value for q in got["avgs_params"].int_params + got["avgs_params"].float_params}
    assert set(avgs) == {s.name for s in GUIDANCE_PARAM_SPECS}
    assert avgs["AVGS_GRID_ROWS"] == 3 and avgs["AVGS_STEER"] == 1
    fsw_toml = (run_dir / "fsw.toml").read_text()
    assert f"lock_alt_m = {avgs['AVGS_LOCK_ALT']!r}" in fsw_toml or avgs["AVGS_LOCK_ALT"] == pytest.approx(15.0)

    # an unsigned ground station may read but not set: refused, counted, and the landing is its own
    assert "PERMISSION_DENIED" in got["set"], got["set"]
    fsw_refused = summary["integrity"]["flight_software"]["link"]["refused"]
    assert fsw_refused.get("param_unauthorised", 0) >= 1, fsw_refused


# ---------------------------------------------------------------------------
# what a ground station does changes no landing; an authorised set does, from the next cycle


class _NosyGroundStation:
    """A ground station that asks everything it may, over and over: lists, reads, pings, intervals, missions, FTP."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.005)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent = 0
        self.heard = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nosy-gcs", daemon=True)

    def _requests(self) -> list[bytes]:
        from pymavlink.dialects.v20 import common as mavlink2

        m = self.mav
        rm = mavlink2.MAV_CMD_REQUEST_MESSAGE
        header = bytes(12)
        return [bytes(x.pack(m)) for x in (
            m.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4),
            m.param_request_list_encode(1, 0), m.param_request_read_encode(1, 196, b"AVGS_LOCK_ALT", -1),
            m.param_request_read_encode(1, 1, b"", 0), m.ping_encode(int(time.time() * 1e6), self.sent & 0xFFFF, 0, 0),
            m.command_long_encode(1, 1, rm, 0, 242, 0, 0, 0, 0, 0, 0), m.command_long_encode(1, 196, rm, 0, 148, 0, 0, 0, 0, 0, 0),
            m.command_long_encode(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 20_000, 0, 0, 0, 0, 0),
            m.command_long_encode(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 1000, 0, 0, 0, 0, 0),
            m.command_int_encode(1, 0, 0, mavlink2.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0),
            m.mission_request_list_encode(1, 1, 0), m.file_transfer_protocol_encode(0, 1, 1, list(header.ljust(251, b"\0"))),
            m.timesync_encode(0, int(time.time() * 1e9)))]

    def _run(self) -> None:
        vehicle: tuple[str, int] | None = None
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                _, vehicle = self.sock.recvfrom(65535)
                self.heard += 1
            except TimeoutError:
                pass
            if vehicle is not None and time.monotonic() >= next_s:  # every request, 100 times a second
                next_s = time.monotonic() + 0.01
                for packet in self._requests():
                    self.sock.sendto(packet, vehicle)
                    self.sent += 1

    def __enter__(self) -> _NosyGroundStation:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()


@pytest.mark.timeout(300)
def test_a_ground_station_asking_everything_changes_no_lockstep_landing(sil_env: None, tmp_path: Path) -> None:
    quiet = run_sil(SilOptions(seed=SEED, overrides=FAST_SURFACE, out=tmp_path / "quiet", gcs_url=None,
                               plots=False, save_scans=False))
    port = _free_udp_port()
    with _NosyGroundStation(port) as gcs:
        nosy = run_sil(SilOptions(seed=SEED, overrides=FAST_SURFACE, out=tmp_path / "nosy",
                                  gcs_url=f"udpout:127.0.0.1:{port}", plots=False, save_scans=False))
    assert gcs.sent >= 1000 and gcs.heard >= 1000  # it asked all through the landing, and was answered
    assert nosy["touchdown"] == quiet["touchdown"]  # the same floats, bit for bit
    assert nosy["cycles"] == quiet["cycles"] and nosy["propellant_used_kg"] == quiet["propellant_used_kg"]
    assert not nosy["integrity"]["disturbed"], nosy["integrity"]["disturbances"]  # nothing it asked was refused


def test_a_signed_ground_station_sets_a_guidance_parameter_through_the_router_from_the_next_cycle(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    from avgs_fsw.camera.replay import ReplayCameraDriver
    from avgs_fsw.core.guidance import GuidanceParams
    from avgs_fsw.core.vehicle import VehicleState
    from avgs_fsw.executive import Executive
    from avgs_fsw.link.mavlink import FswLink
    from sim_bridge.link.mavlink_vehicle import VehicleLink

    monkeypatch.setenv("AVGS_STATE_DIR", str(tmp_path / "state"))
    key, gcs_key = bytes(range(32)), bytes(range(40, 72))
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    sim = VehicleLink("udpin:127.0.0.1:0", f"udpout:127.0.0.1:{gcs_sock.getsockname()[1]}",
                      signing_key=key, gcs_signing_key=gcs_key)
    fsw_port = sim.fsw_transport.local_address[1]  # type: ignore[index]
    fsw = FswLink(f"udpout:127.0.0.1:{fsw_port}", signing_key=key)
    execu = Executive(fsw, ReplayCameraDriver(), GuidanceParams(hysteresis_margin=0.0))  # a value the test then changes
    try:
        def state(t_us: int) -> VehicleState:
            return VehicleState(t_us=t_us, pos_ned_m=(0.0, 0.0, -800.0), vel_ned_mps=(0.0, 0.0, 40.0),
                                att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=800.0, landed=False)

        def until(cond: Any) -> None:
            deadline = time.monotonic() + 10.0
            while not cond():
                sim.pump(0.005)
                execu.spin_once()
                assert time.monotonic() < deadline, "not in time"

        until(lambda: sim.fsw_heartbeat is not None)
        sim.publish_state(state(500_000), force=True)
        gcs_addr = sim.gcs_transport.local_address  # type: ignore[union-attr]
        for signed in (False, True):  # unsigned: refused by the keyed ground-station link, never passed on
            m = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            if signed:
                m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = gcs_key, True, 0
                m.signing.timestamp = int((time.time() - 1420070400.0) * 100_000)
            gcs_sock.sendto(m.param_set_encode(1, 196, b"AVGS_HYST", 0.25, 9).pack(m), gcs_addr)  # type: ignore[arg-type]
        table = fsw.param_table
        assert table is not None
        until(lambda: table.params.hysteresis_margin == 0.25)
        assert sim.integrity()["gcs_link"]["refused"] == {"unsigned": 1} and fsw.refused() == {}
        assert execu.guidance.hysteresis_margin == 0.0  # not in the middle of a cycle ...
        sim.publish_state(state(1_000_000), force=True)
        until(lambda: execu.stats.cycles >= 1)
        assert execu.guidance.hysteresis_margin == 0.25  # ... from the next one
        assert fsw.guidance_mode != 0  # the heartbeat now names the guidance mode
    finally:
        fsw.close()
        sim.close()
        gcs_sock.close()


# ---------------------------------------------------------------------------
# MAVProxy


def _mavproxy() -> str | None:
    path = os.environ.get("AVGS_MAVPROXY") or shutil.which("mavproxy.py")
    return path if path and Path(path).exists() else None


class _Console:
    """MAVProxy's console output, read on a thread; commands written to its input."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines)

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, needle: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.text():
                return True
            time.sleep(0.1)
        return False


@contextlib.contextmanager
def _mavproxy_on(port: int, cwd: Path) -> Iterator[_Console]:
    exe = _mavproxy()
    assert exe is not None
    proc = subprocess.Popen([exe, f"--master=udpin:127.0.0.1:{port}", "--source-system=255"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=cwd, start_new_session=True)
    try:
        yield _Console(proc)
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.mark.timeout(400)
@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy is not installed: it needs its own environment (GUI "
                                                "packages); set AVGS_MAVPROXY to its mavproxy.py")
def test_mavproxy_prints_the_mode_by_name_the_parameters_and_the_decisions(sil_env: None, tmp_path: Path) -> None:
    port = _free_udp_port()
    run_dir = tmp_path / "run"
    (tmp_path / "mavproxy").mkdir()
    with _mavproxy_on(port, tmp_path / "mavproxy") as console:
        # real time: a landing as long as the flight, so that MAVProxy announces every mode
        landing = _Landing(SilOptions(seed=SEED, overrides=FAST_SURFACE, out=run_dir, lockstep=False,
                                      gcs_url=f"udpout:127.0.0.1:{port}", plots=False, save_scans=False))
        landing.start()
        assert console.wait_for("online system 1", 60.0), console.text()[-2000:]
        assert console.wait_for(f"Received {len(VEHICLE_PARAM_SPECS)} parameters", 30.0), console.text()[-2000:]
        console.send("param show SIM_*")
        assert console.wait_for("SIM_TELEM_HZ", 10.0)
        console.send("vehicle 1:196")
        console.send("param fetch")
        assert console.wait_for(f"Received {len(GUIDANCE_PARAM_SPECS)} parameters", 30.0), console.text()[-2000:]
        console.send("param show AVGS_LOCK_ALT")
        assert console.wait_for("AVGS_LOCK_ALT", 10.0)
        console.send("vehicle 1:1")
        summary = landing.join(300.0)
        console.wait_for("DISARMED", 10.0)
        out = console.text()
    (tmp_path / "mavproxy.txt").write_text(out)  # what MAVProxy printed, for a reader of the test's directory
    assert summary["verdict"] in ("safe", "unsafe")
    assert "Mode OFFBOARD" in out and "Mode LAND" in out, out[-3000:]
    assert "Mode(0x" not in out and "UNKNOWN" not in out
    assert "fence breach" not in out
    assert "timed out" not in out  # every PARAM and FTP request was answered (FTP with a NAK: no files here)
    printed = {line.split("AP: ", 1)[1] for line in out.splitlines() if "AP: " in line}
    decisions = _decisions(run_dir)
    assert len(decisions) >= 10
    missing = [d for d in decisions if d not in printed]
    assert not missing, missing[:3]
    assert any(line.startswith("touchdown ") for line in printed)
