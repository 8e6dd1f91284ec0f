"""The landing loop with real processes on loopback: `avgs sim` and `avgs fsw`, MAVLink and Zenoh.

Landings are flown by `run_sil` (or by starting the two programs here, for the
serial line and the faults) on paper-digital with a coarser surface (0.25 m),
which builds in about a second and keeps every feature. Flights a test reads
are flown once per module and shared. A separate listener process stands in
for the ground station; the faults are made from outside the programs: the
simulator killed or frozen, a rogue camera server, and a proxy on the MAVLink
link that stops the position messages while everything else flows.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.camera.wire import FRAME_FORMAT_VERSION, encode_frame
from avgs_fsw.core.scan import ScanRequest
from avgs_fsw.link.messages import BiasVelocity, LandingTarget, Scores
from avgs_fsw.params import parse_overrides
from hil.procs import free_port
from hil.sil import SilOptions, run_sil
from sim_bridge.camera_server import CameraServer, CameraServerOptions, RampRenderer, synthetic_info
from sim_bridge.lander import (
    Lander,
    LanderParams,
    flat_ground,
    navigate,
    state_on_contour,
    to_vehicle_state,
)
from sim_bridge.link import VehicleLink
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.cache import cached_surface, cached_unsafe

pytestmark = pytest.mark.timeout(90)

SCENARIO = "paper-digital"
REF_SEED = 1
SEEDS = (0, 1, 2, 3, 4)
"""The seeds of the guided-against-unguided comparison (the full Monte Carlo is a campaign's job)."""

SUMMARY_KEYS = ("scenario", "seed", "mode", "verdict", "reasons", "touchdown", "propellant_used_kg", "cycles",
                "missed_cycles", "sim_time_s", "wall_time_s")
TOUCHDOWN_KEYS = ("x_m", "y_m", "vertical_speed_mps", "horizontal_speed_mps", "slope_deg", "max_obstacle_m")


@pytest.fixture(scope="module", autouse=True)
def _surface_cache(avgs_cache_dir: Path) -> Iterator[None]:
    """The programs run_sil starts inherit the session's surface cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
        yield


# ---------------------------------------------------------------------------
# helpers


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The records of a JSON-lines file (a torn last line is skipped)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll `cond` until true; AssertionError naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


# ---------------------------------------------------------------------------
# flights flown once per module


@dataclass(frozen=True)
class Flight:
    """One landing's run directory and summary."""

    out: Path
    summary: dict[str, Any]

    def events(self) -> list[dict[str, Any]]:
        return read_jsonl(self.out / "events.jsonl")

    def sim(self) -> dict[str, Any]:
        record: dict[str, Any] = json.loads((self.out / "sim.json").read_text())
        return record

    def cycles(self) -> list[dict[str, Any]]:
        return [e for e in self.events() if e.get("kind") == "cycle"]

    def decisions(self) -> list[dict[str, Any]]:
        return self.events_of("decision")

    def events_of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events() if e.get("kind") == "event" and e.get("event") == kind]


class Flights:
    """Landings by `run_sil`, each flown at most once; several at a time (each is two processes)."""

    def __init__(self, root: Path, overrides: tuple[str, ...]) -> None:
        self.root = root
        self.overrides = overrides
        self._done: dict[tuple[int, str, str], Flight] = {}
        self._lock = threading.Lock()

    def fly(self, seed: int, mode: str = "guided", *, gcs_url: str | None = None, tag: str = "",
            save_scans: bool = False) -> Flight:
        key = (seed, mode, tag)
        with self._lock:
            if key in self._done:
                return self._done[key]
        out = self.root / f"s{seed}-{mode}{tag}"
        summary = run_sil(SilOptions(scenario=SCENARIO, seed=seed, mode=mode, out=out, gcs_url=gcs_url,
                                     overrides=self.overrides, timeout_s=120.0, plots=False,
                                     save_scans=save_scans))
        flight = Flight(out, summary)
        with self._lock:
            self._done[key] = flight
        return flight

    def fly_many(self, keys: Sequence[tuple[int, str]], parallel: int = 2) -> list[Flight]:
        with ThreadPoolExecutor(parallel) as pool:
            return list(pool.map(lambda k: self.fly(*k), keys))


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory, sil_overrides: tuple[str, ...]) -> Flights:
    return Flights(tmp_path_factory.mktemp("flights"), sil_overrides)


@pytest.fixture(scope="module")
def reference(flights: Flights, gcs_listener: Any) -> tuple[Flight, dict[str, Any]]:
    """The guided landing on the reference seed, watched by a ground-station process: (flight, what it heard)."""
    listener = gcs_listener()
    try:
        flight = flights.fly(REF_SEED, "guided", gcs_url=listener.url, tag="-gcs", save_scans=True)
    finally:
        heard = listener.finish()
    return flight, heard


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


_READ_TLOG = r"""
import collections, json, sys
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1])
counts = collections.Counter()
while True:
    m = log.recv_match()
    if m is None:
        break
    counts[f"{m.get_srcSystem()}/{m.get_srcComponent()}/{m.get_type()}"] += 1
print(json.dumps(counts))
"""


def _tlog_counts(path: Path) -> dict[str, int]:
    """Packets per source and type, as pymavlink's mavutil reads the log (in a process of its own)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAVLINK")}
    done = subprocess.run([sys.executable, "-c", _READ_TLOG, str(path)], capture_output=True, text=True,
                          env=env, timeout=60, check=True)
    counts: dict[str, int] = json.loads(done.stdout)
    return counts


# ---------------------------------------------------------------------------
# a landing end to end


@pytest.mark.timeout(150)
def test_guided_lockstep_landing_end_to_end(reference: tuple[Flight, dict[str, Any]]) -> None:
    flight, _ = reference
    s = flight.summary
    assert set(SUMMARY_KEYS) <= set(s)
    assert (s["scenario"], s["seed"], s["mode"]) == (SCENARIO, REF_SEED, "guided")
    assert s["failure"] is None
    assert s["verdict"] in ("safe", "unsafe")
    assert isinstance(s["reasons"], list) and all(isinstance(r, str) for r in s["reasons"])
    assert (s["verdict"] == "safe") == (not s["reasons"])
    td = s["touchdown"]
    assert set(TOUCHDOWN_KEYS) <= set(td) and all(_finite(td[k]) for k in TOUCHDOWN_KEYS)
    sim = flight.sim()
    assert sim["end"] == "touchdown"
    (n0, e0), (ni, nj), spacing = sim["surface"]["origin_ne_m"], sim["surface"]["shape"], sim["surface"]["spacing_m"]
    assert n0 < td["x_m"] < n0 + (ni - 1) * spacing and e0 < td["y_m"] < e0 + (nj - 1) * spacing
    assert 0.0 < td["vertical_speed_mps"] < 5.0 and td["horizontal_speed_mps"] < 2.0
    assert 10.0 < s["propellant_used_kg"] < 100.0
    assert 25.0 < s["sim_time_s"] < 60.0
    assert s["missed_cycles"] == 0
    assert abs(s["cycles"] - s["sim_time_s"]) <= 3  # one cycle per second of vehicle time
    assert 0.0 < s["wall_time_s"] < s["sim_time_s"]  # lockstep runs faster than the descent

    events = flight.events()
    assert events[0]["kind"] == "start" and events[-1]["kind"] == "stop"
    stop = events[-1]
    cycles = flight.cycles()
    decisions = flight.decisions()
    assert stop["cycles"] == len(cycles) == s["fsw_cycles"]
    assert stop["mode"] == "landed" and stop["missed_cycles"] == 0 and stop["link_losses"] == 0
    assert stop["frames_refused"] == 0 and stop["scans_rejected"] == 0 and stop["stale_cycles"] == 0
    assert len(decisions) >= 10 and len(decisions) == s["decisions"]
    assert stop["decisions"] == len(decisions) + len(flight.events_of("site_refused"))  # scans scored
    for d in decisions:
        assert len(d["data"]["foms"]) == 9 and all(_finite(v) for v in d["data"]["foms"])
    steered = [c for c in cycles if c["commands"]["bias_vel_ne_mps"] not in (None, [0.0, 0.0])]
    assert len(steered) >= 5, "a guided landing steers"
    assert any(c["commands"]["landing_target_ne_m"] is not None for c in cycles)
    latencies = [c["latency_ms"] for c in cycles if c["scan_frame"] is not None]
    assert len(latencies) >= len(decisions) and all(0.0 < v < 1000.0 for v in latencies)

    scans = sorted((flight.out / "scans").glob("scan_*.npz"))
    assert len(scans) == sim["frames_served"] >= len(decisions)
    with np.load(scans[0]) as z:
        assert z["subframes"].shape == (3, 3, 100, 100) and np.isfinite(z["subframes"]).all()
    asked = set()
    for p in scans:
        with np.load(p) as z:
            asked.add(int(z["request_id"]))
    assert {d["data"]["request_id"] for d in decisions} <= asked

    counts = _tlog_counts(flight.out / "flight.tlog")
    assert not any(k.endswith("/BAD_DATA") for k in counts)
    assert counts.get("1/1/HEARTBEAT", 0) >= 20 and counts.get("1/196/HEARTBEAT", 0) >= 20
    assert counts.get("1/1/LOCAL_POSITION_NED", 0) >= 10 * s["cycles"]
    assert counts.get("1/196/SET_POSITION_TARGET_LOCAL_NED", 0) >= len(steered)
    assert counts.get("1/196/LANDING_TARGET", 0) >= 1
    assert counts.get("1/196/DEBUG_FLOAT_ARRAY", 0) >= len(decisions)
    assert counts.get("1/196/NAMED_VALUE_INT", 0) >= stop["cycles"]  # the end-of-cycle markers


_LAST_HEARTBEATS = r"""
import json, sys
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1])
last = {}
while True:
    m = log.recv_match(type="HEARTBEAT")
    if m is None:
        break
    last[f"{m.get_srcSystem()}/{m.get_srcComponent()}"] = m.system_status
print(json.dumps(last))
"""


@pytest.mark.timeout(150)
def test_the_landing_ends_with_both_programs_saying_they_power_off(reference: tuple[Flight, dict[str, Any]]) -> None:
    # The vehicle says MAV_STATE_POWEROFF once it has the last cycle's answer, so the flight software
    # stops waiting to answer again at once; it says so too, and the simulator stops routing for it then
    # (the flight software's fixed 0.3 s wait and the simulator's 0.2 s would end the other way round).
    flight, _ = reference
    assert flight.sim()["fsw_powered_off"] is True
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAVLINK")}
    done = subprocess.run([sys.executable, "-c", _LAST_HEARTBEATS, str(flight.out / "flight.tlog")],
                          capture_output=True, text=True, env=env, timeout=60, check=True)
    last = json.loads(done.stdout)
    assert last["1/1"] == last["1/196"] == mavlink2.MAV_STATE_POWEROFF
    assert flight.events()[-1]["kind"] == "stop" and flight.events()[-1]["mode"] == "landed"


@pytest.mark.timeout(150)
def test_ground_station_process_sees_both_components_the_decisions_and_the_scores(
        reference: tuple[Flight, dict[str, Any]]) -> None:
    flight, heard = reference
    assert heard["bad"] == 0 and heard["datagrams"] > 1000
    assert heard["heartbeats"].get("1/1", 0) >= 20, heard["heartbeats"]
    assert heard["heartbeats"].get("1/196", 0) >= 20, heard["heartbeats"]
    texts = [t["text"] for t in heard["statustext"] if t["src"] == [1, 196]]
    decisions = flight.decisions()
    missing = [d["text"] for d in decisions if f"AVGS {d['text']}" not in texts]
    assert not missing, f"decisions the ground station did not get: {missing}"
    assert any(t.startswith("touchdown ") for t in (x["text"] for x in heard["statustext"] if x["src"] == [1, 1]))
    arrays = [a for a in heard["fom_arrays"] if a["src"] == [1, 196]]
    assert len(arrays) >= len(decisions)
    by_time = {a["time_usec"]: a["data"] for a in arrays}
    for d in decisions:
        data = by_time[d["t_us"]]
        assert data[:2] == [3.0, 3.0]
        assert data[4:13] == pytest.approx(d["data"]["foms"], rel=1e-6)
        assert [int(data[2]), int(data[3])] == list(d["data"]["index"])
    names = {f"FOM_{i}{j}" for i in range(3) for j in range(3)}
    assert names <= set(heard["fom_named"]) and min(heard["fom_named"][n] for n in names) >= len(decisions)


@pytest.mark.timeout(150)
def test_same_seed_lands_on_the_same_point_and_unguided_differs(
        reference: tuple[Flight, dict[str, Any]], flights: Flights) -> None:
    first, _ = reference  # with the ground-station link, which must not change the flight
    again, unguided = flights.fly_many([(REF_SEED, "guided"), (REF_SEED, "unguided")])
    assert again.summary["touchdown"] == first.summary["touchdown"]  # the same floats, bit for bit
    assert again.summary["propellant_used_kg"] == first.summary["propellant_used_kg"]
    assert again.summary["cycles"] == first.summary["cycles"]

    def choices(f: Flight) -> list[tuple[int, Any]]:
        return [(c["cycle"], c["commands"]["chosen_index"]) for c in f.cycles()]

    def sites(f: Flight) -> list[tuple[int, list[int], float, float, list[float]]]:
        return [(d["t_us"], d["data"]["index"], d["data"]["site_n_m"], d["data"]["site_e_m"], d["data"]["foms"])
                for d in f.decisions()]

    assert any(c is not None for _, c in choices(first))
    assert choices(again) == choices(first)
    assert sites(again) == sites(first)
    assert again.sim()["trajectory"]["rows"] == first.sim()["trajectory"]["rows"]

    assert unguided.sim()["start"] == first.sim()["start"]
    tg, tu = first.summary["touchdown"], unguided.summary["touchdown"]
    assert math.hypot(tg["x_m"] - tu["x_m"], tg["y_m"] - tu["y_m"]) > 1.0
    cmds = [c["commands"] for c in unguided.cycles()]
    assert all(c["bias_vel_ne_mps"] is None and c["landing_target_ne_m"] is None for c in cmds)
    assert unguided.decisions(), "unguided still observes and decides, it only does not steer"
    counts = _tlog_counts(unguided.out / "flight.tlog")
    assert counts.get("1/196/HEARTBEAT", 0) >= 20
    assert "1/196/SET_POSITION_TARGET_LOCAL_NED" not in counts and "1/196/LANDING_TARGET" not in counts


def _local_safe_fraction(flight: Flight, overrides: Sequence[str], half_width_m: float = 5.0) -> float:
    """The safe fraction (hazard truth) of the square of half-width `half_width_m` about the touchdown point."""
    sc = load_scenario(SCENARIO, parse_overrides(overrides))
    sim = flight.sim()
    seed = int(sim["surface"].get("seed", sim["seed"]))
    surface = cached_surface(sc.surface_preset, sc.surface_params, seed)
    assert list(surface.shape) == sim["surface"]["shape"]
    unsafe = cached_unsafe(surface, sc.surface_preset, sc.surface_params, seed, sc.hazard)
    td = flight.summary["touchdown"]
    i0, j0 = surface.to_index(td["x_m"] - half_width_m, td["y_m"] - half_width_m)
    i1, j1 = surface.to_index(td["x_m"] + half_width_m, td["y_m"] + half_width_m)
    block = np.asarray(unsafe[max(math.ceil(i0), 0):math.floor(i1) + 1, max(math.ceil(j0), 0):math.floor(j1) + 1])
    return float(1.0 - np.count_nonzero(block) / block.size)


@pytest.mark.timeout(300)
def test_guided_lands_on_safer_ground_than_unguided_over_a_handful_of_seeds(flights: Flights) -> None:
    got = flights.fly_many([(s, m) for s in SEEDS for m in ("guided", "unguided")])
    guided, unguided = got[0::2], got[1::2]
    rows: list[dict[str, Any]] = []
    for seed, g, u in zip(SEEDS, guided, unguided, strict=True):
        assert g.summary["failure"] is None and u.summary["failure"] is None
        assert g.summary["decisions"] >= 10, f"seed {seed}: the guided landing hardly decided"
        rows.append({"seed": seed,
                     "guided": (g.summary["verdict"], g.summary["touchdown"]["max_obstacle_m"],
                                g.summary["touchdown"]["slope_deg"], _local_safe_fraction(g, flights.overrides)),
                     "unguided": (u.summary["verdict"], u.summary["touchdown"]["max_obstacle_m"],
                                  u.summary["touchdown"]["slope_deg"], _local_safe_fraction(u, flights.overrides))})
    safe_g = sum(r["guided"][0] == "safe" for r in rows)
    safe_u = sum(r["unguided"][0] == "safe" for r in rows)
    local_g = float(np.mean([r["guided"][3] for r in rows]))
    local_u = float(np.mean([r["unguided"][3] for r in rows]))
    report = json.dumps({"safe": [safe_g, safe_u], "local_safe_fraction_5m": [local_g, local_u], "rows": rows})
    # The guidance picks the least textured subframe of each scan, down to the last ones (about 10 m
    # across): from the same starts it lands where more of the ground about the touchdown point is safe
    # (hazard truth over a 10 m square). Whether the footpads then meet one of the 22 cm rocks is close
    # to chance on this surface, so over five seeds the safe counts only must not be clearly worse.
    assert local_g > local_u, report
    assert safe_g >= safe_u - 1, report


# ---------------------------------------------------------------------------
# MAVLink over a serial line


@pytest.mark.timeout(150)
def test_landing_over_a_serial_line(pty_link: Any, landing_programs: Any, flights: Flights,
                                    tmp_path: Path) -> None:
    progs = landing_programs
    zp = free_port(socket.SOCK_STREAM)
    config = progs.write_config(tmp_path)
    sim = progs.start_sim(tmp_path, mavlink=f"serial:{pty_link.a}:921600", zenoh_port=zp, seed=REF_SEED)
    fsw = progs.start_fsw(tmp_path, mavlink=f"serial:{pty_link.b}:921600", zenoh_port=zp, config=config)
    assert progs.wait(sim, 120) == 0, sim.tail()
    assert progs.wait(fsw, 20) == 0, fsw.tail()
    record = json.loads((tmp_path / "sim.json").read_text())
    assert record["end"] == "touchdown" and record["missed_cycles"] == 0
    stop = read_jsonl(tmp_path / "events.jsonl")[-1]
    assert stop["kind"] == "stop" and stop["mode"] == "landed" and stop["decisions"] >= 10
    # Lockstep does not care how the bytes travel: the same landing as over UDP.
    udp = flights.fly(REF_SEED, "guided")
    assert record["touchdown"] == udp.summary["touchdown"]
    events = read_jsonl(tmp_path / "events.jsonl")
    assert [e for e in events if e.get("event") == "decision"] == udp.decisions()
    counts = _tlog_counts(tmp_path / "flight.tlog")
    assert counts.get("1/196/HEARTBEAT", 0) >= 20 and counts.get("1/196/SET_POSITION_TARGET_LOCAL_NED", 0) >= 5


# ---------------------------------------------------------------------------
# faults


def _decode_all(parser: Any, data: bytes) -> list[Any]:
    return [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


@pytest.mark.timeout(90)
@pytest.mark.parametrize("how", ["killed", "frozen"])
def test_simulator_stops_mid_descent(how: str, landing_programs: Any, tmp_path: Path) -> None:
    progs = landing_programs
    port, zp = free_port(), free_port(socket.SOCK_STREAM)
    config = progs.write_config(tmp_path, executive={"link_timeout_s": 1.0})
    sim = progs.start_sim(tmp_path, mavlink=f"udpin:127.0.0.1:{port}", zenoh_port=zp, seed=2)
    fsw = progs.start_fsw(tmp_path, mavlink=f"udpout:127.0.0.1:{port}", zenoh_port=zp, config=config)
    events_path = tmp_path / "events.jsonl"

    def decided(n: int) -> bool:
        return sum(1 for e in read_jsonl(events_path) if e.get("event") == "decision") >= n

    capture: socket.socket | None = None
    sent: list[Any] = []  # what the flight software sent to the killed simulator's port
    try:
        wait_until(lambda: decided(3) or sim.poll() is not None, 60.0, "three decisions")
        assert sim.poll() is None, sim.tail()
        os.killpg(sim.pid, signal.SIGKILL if how == "killed" else signal.SIGSTOP)
        if how == "killed":
            sim.popen.wait(timeout=10.0)
            # The simulator's port is free again: listen there to see what the flight software still sends.
            capture = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            capture.bind(("127.0.0.1", port))
            capture.setblocking(False)
        wait_until(lambda: any(e.get("event") == "link" for e in read_jsonl(events_path)), 20.0,
                   "the flight software to report the lost link")
        time.sleep(0.3)
        assert fsw.poll() is None, "the flight software keeps running without its vehicle"
        os.killpg(fsw.pid, signal.SIGTERM)
        assert progs.wait(fsw, 15.0) == 0, fsw.tail()
        if capture is not None:
            parser = mavlink2.MAVLink(None)
            with contextlib.suppress(BlockingIOError):
                while True:
                    sent += _decode_all(parser, capture.recv(65535))
    finally:
        if capture is not None:
            capture.close()
        if how == "frozen":
            with contextlib.suppress(ProcessLookupError):
                os.killpg(sim.pid, signal.SIGKILL)

    events = read_jsonl(events_path)
    lost = next(i for i, e in enumerate(events) if e.get("event") == "link")
    assert events[lost]["text"].startswith("vehicle link lost")
    after = events[lost + 1:]
    assert any(e.get("event") == "fallback" and "no vehicle state" in e["text"] for e in after)
    # in FALLBACK from the lost link on (or already: a kill during the cycle's scan query can make that
    # cycle fall back for its late scan first)
    states = [e for e in events[:lost] if e.get("event") == "state"]
    assert (any(e.get("event") == "state" and e["data"]["new"] == "fallback" for e in after)
            or (states and states[-1]["data"]["new"] == "fallback"))
    assert not any(e.get("event") == "decision" for e in after)
    stop = events[-1]
    assert stop["kind"] == "stop" and stop["link_losses"] == 1 and stop["mode"] == "fallback"
    assert stop["fallbacks"] >= 1
    # from the first fallback on, every cycle commands a zero bias (or none) and no landing target
    first_fb = next(i for i, e in enumerate(events) if e.get("event") == "fallback")
    for e in events[first_fb:]:
        if e.get("kind") == "cycle":
            b = e["commands"]["bias_vel_ne_mps"]
            assert b is None or tuple(b) == (0.0, 0.0), e
            assert e["commands"]["landing_target_ne_m"] is None, e

    if how == "killed":
        texts = [bytes(m.text).decode() if isinstance(m.text, bytes) else m.text
                 for m in sent if m.get_type() == "STATUSTEXT"]
        assert any("vehicle link lost" in t for t in texts), texts
        # The socket is bound after the kill: the first bias heard (with its landing target) may still be
        # the plan of a cycle that ran on good data just before. From the lost link on nothing steers: no
        # bias (a vehicle that hears nothing flies its last plan out), no landing target.
        lost_at = next(i for i, m in enumerate(sent) if m.get_type() == "STATUSTEXT"
                       and "vehicle link lost" in (bytes(m.text).decode() if isinstance(m.text, bytes) else m.text))
        kinds = [m.get_type() for m in sent[lost_at:]]
        assert "SET_POSITION_TARGET_LOCAL_NED" not in kinds and "LANDING_TARGET" not in kinds, kinds
        assert "HEARTBEAT" in [m.get_type() for m in sent]


class RogueCamera(CameraServer):
    """A camera server whose frames are wrong in turn: format version, length, raster size, exposure time."""

    KINDS = ("version", "truncated", "raster", "late")

    def __init__(self, listen: str) -> None:
        info = synthetic_info()
        super().__init__(RampRenderer(info), info, CameraServerOptions(vehicle="lander1", listen=(listen,)))
        self.served: list[str] = []

    def render_frame(self, request: ScanRequest) -> bytes:
        kind = self.KINDS[len(self.served) % len(self.KINDS)]
        self.served.append(kind)
        if kind == "raster":
            lines, elements = request.samples
            asked = dataclasses.replace(request, samples=(lines // 2, elements // 2))
        else:
            asked = request
        scan = self.render(asked)
        adjusted = scan.request.center_tan != asked.center_tan or scan.request.half_width_tan != asked.half_width_tan
        scan = dataclasses.replace(scan, frame_counter=len(self.served))
        if kind == "late":
            scan = dataclasses.replace(scan, t_exposure_us=request.t_request_us - 10_000_000)
        data = encode_frame(scan, stream_id=self.stream_id, placement_adjusted=adjusted)
        if kind == "version":
            data = data[:4] + struct.pack("<H", FRAME_FORMAT_VERSION + 1) + data[6:]
        elif kind == "truncated":
            data = data[:-4096]
        return data


def _descent_states(alt_m: float = 900.0) -> Lander:
    """A calm lander on the descent contour over flat ground (no wind): what the test process flies."""
    params = LanderParams()
    params = dataclasses.replace(params, wind=dataclasses.replace(
        params.wind, steady_ne_mps=(0.0, 0.0), gust_sigma_mps=0.0, gust_sigma_vertical_mps=0.0))
    return Lander(params, flat_ground(0.0), None, state=state_on_contour(alt_m, params=params))


def _fly_cycles(link: VehicleLink, lander: Lander, cycles: int) -> list[Any]:
    """Lockstep from the test process: the state at each boundary, then wait for the cycle's marker."""
    got: list[Any] = []
    for k in range(cycles):
        lander.advance_to(float(k))
        vs = to_vehicle_state(navigate(lander.state, lander.params, lander.height_at))
        vs = dataclasses.replace(vs, t_us=k * 1_000_000)
        link.publish_state(vs, force=True)
        assert link.wait_for_cycle_marker(k, 10.0, t_us=vs.t_us), f"no answer to cycle {k}"
        got += link.pump(0.0)
    return got + link.pump(0.05)


@pytest.mark.timeout(90)
def test_bad_frames_are_refused_counted_and_never_steer(landing_programs: Any, tmp_path: Path) -> None:
    progs = landing_programs
    zp = free_port(socket.SOCK_STREAM)
    camera = RogueCamera(f"tcp/127.0.0.1:{zp}")
    camera.start(threaded=True)
    link = VehicleLink("udpin:127.0.0.1:0", None)
    try:
        port = link.fsw_transport.local_address[1]  # type: ignore[index]
        fsw = progs.start_fsw(tmp_path, mavlink=f"udpout:127.0.0.1:{port}", zenoh_port=zp,
                              config=progs.write_config(tmp_path))
        deadline = time.monotonic() + 60.0
        while link.fsw_heartbeat is None:
            link.pump(0.05)
            assert fsw.poll() is None, fsw.tail()
            assert time.monotonic() < deadline, "no heartbeat from the flight software"
        got = _fly_cycles(link, _descent_states(), 16)
        os.killpg(fsw.pid, signal.SIGTERM)
        assert progs.wait(fsw, 15.0) == 0, fsw.tail()
    finally:
        link.close()
        camera.stop()

    assert set(camera.served) == set(RogueCamera.KINDS), camera.served
    events = read_jsonl(tmp_path / "events.jsonl")
    rejected = [e for e in events if e.get("event") == "scan_rejected"]
    by_camera = [e["text"] for e in rejected if e["data"].get("by") == "camera"]
    by_guidance = [e["text"] for e in rejected if e["data"].get("by") != "camera"]
    assert any("version" in t for t in by_camera), by_camera
    assert any("length" in t or "bytes" in t for t in by_camera), by_camera
    assert any("grid" in t for t in by_camera), by_camera
    assert any("stale" in t for t in by_camera), by_camera  # exposed before its request: the driver refuses it
    stop = events[-1]
    assert stop["kind"] == "stop"
    assert stop["frames_refused"] == len(by_camera) >= 3
    assert stop["scans_rejected"] == len(by_guidance)  # the camera refuses the late frame before the guidance sees it
    assert stop["decisions"] == 0 and stop["stale_cycles"] == 0
    assert not any(e.get("event") == "decision" for e in events)
    # Nothing steered on them: no landing target, no bias but zero, no scores.
    assert not [m for m in got if isinstance(m, (LandingTarget, Scores))]
    biases = [m.vel_ne_mps for m in got if isinstance(m, BiasVelocity)]
    assert all(b == (0.0, 0.0) for b in biases), biases
    for c in (e for e in events if e.get("kind") == "cycle"):
        assert c["commands"]["chosen_index"] is None and c["commands"]["landing_target_ne_m"] is None
        assert c["commands"]["bias_vel_ne_mps"] in (None, [0.0, 0.0])


class PositionDropProxy:
    """Forwards MAVLink between the flight software and the simulator, minus LOCAL_POSITION_NED from a time on.

    The vehicle's other messages (attitude, altitude, system time) go on
    carrying vehicle time, as when navigation stops updating the position.
    What the flight software sends is decoded and kept.
    """

    def __init__(self, sim_port: int, drop_from_ms: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        for s in (self.front, self.back):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
            s.setblocking(False)
        self.sim = ("127.0.0.1", sim_port)
        self.drop_from_ms = drop_from_ms
        self.dropped = 0
        self.commands: list[Any] = []
        self._fsw: tuple[str, int] | None = None
        self._up = mavlink2.MAVLink(None)
        self._down = mavlink2.MAVLink(None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="position-drop-proxy", daemon=True)

    @property
    def port(self) -> int:
        return int(self.front.getsockname()[1])

    def __enter__(self) -> PositionDropProxy:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.front.close()
        self.back.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.back], [], [], 0.05)
            if self.front in readable:
                self._pass_up()
            if self.back in readable:
                self._pass_down()

    def _pass_up(self) -> None:
        while True:
            try:
                data, self._fsw = self.front.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for m in _decode_all(self._up, data):
                if m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "LANDING_TARGET"):
                    self.commands.append(m)
            with contextlib.suppress(OSError):
                self.back.sendto(data, self.sim)

    def _pass_down(self) -> None:
        while True:
            try:
                data = self.back.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            msgs = _decode_all(self._down, data)
            if any(m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= self.drop_from_ms for m in msgs):
                self.dropped += 1
                continue
            if self._fsw is not None:
                with contextlib.suppress(OSError):
                    self.front.sendto(data, self._fsw)


@pytest.mark.timeout(120)
def test_stale_vehicle_state_never_steers(landing_programs: Any, tmp_path: Path) -> None:
    progs = landing_programs
    drop_s = 20  # vehicle time; the guidance decides from 10 s on (below 1000 m)
    sim_port, zp = free_port(), free_port(socket.SOCK_STREAM)
    # The simulator waits up to its lockstep timeout (1 s) for a cycle the flight software cannot run
    # without a position; a link timeout above that keeps the link up through the wait, so the first
    # fallback is for the stale state and not for a silent link.
    config = progs.write_config(tmp_path, executive={"link_timeout_s": 3.0})
    with PositionDropProxy(sim_port, drop_s * 1000) as proxy:
        sim = progs.start_sim(tmp_path, mavlink=f"udpin:127.0.0.1:{sim_port}", zenoh_port=zp, seed=3,
                              sets=["run.lockstep_timeout_s=1.0"])
        fsw = progs.start_fsw(tmp_path, mavlink=f"udpout:127.0.0.1:{proxy.port}", zenoh_port=zp, config=config)
        assert progs.wait(sim, 100.0) == 0, sim.tail()
        wait_until(lambda: any(e.get("event") == "link" for e in read_jsonl(tmp_path / "events.jsonl")), 20.0,
                   "the flight software to see the simulator gone")
        os.killpg(fsw.pid, signal.SIGTERM)
        assert progs.wait(fsw, 15.0) == 0, fsw.tail()
    assert proxy.dropped > 100

    t_drop_us = drop_s * 1_000_000
    events = read_jsonl(tmp_path / "events.jsonl")
    decisions = [e for e in events if e.get("event") == "decision"]
    assert sum(e["t_us"] < t_drop_us for e in decisions) >= 3, "it was steering before"
    assert not [e for e in decisions if e["t_us"] >= t_drop_us]
    stale = [e for e in events if e.get("event") == "fallback" and e["t_us"] >= t_drop_us]
    assert stale and "old" in stale[0]["text"] and "timeout" in stale[0]["text"], stale
    late = [e for e in events if e.get("kind") == "cycle" and e["t_us"] >= t_drop_us]
    assert len(late) >= 10, "cycles go on with vehicle time"
    for c in late:
        assert c["mode"] == "fallback"
        assert c["commands"]["bias_vel_ne_mps"] in (None, [0.0, 0.0])
        assert c["commands"]["landing_target_ne_m"] is None and c["commands"]["chosen_index"] is None
    stop = events[-1]
    assert stop["kind"] == "stop" and stop["stale_cycles"] == len(late)

    # On the wire: steering before the drop, none after.
    bias = [(m.time_boot_ms, m.vx, m.vy) for m in proxy.commands if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert any(t < drop_s * 1000 and (vx, vy) != (0.0, 0.0) for t, vx, vy in bias)
    after = [(vx, vy) for t, vx, vy in bias if t >= drop_s * 1000]
    assert after and all(b == (0.0, 0.0) for b in after), after
    targets = [m.time_usec for m in proxy.commands if m.get_type() == "LANDING_TARGET"]
    assert targets and not [t for t in targets if t >= t_drop_us]
    record = json.loads((tmp_path / "sim.json").read_text())
    # the stale cycle runs after stale_grace_s (0.5 s), inside the simulator's 1 s wait: none missed, unless
    # the machine is too loaded for that
    assert record["end"] == "touchdown" and record["missed_cycles"] <= 2
