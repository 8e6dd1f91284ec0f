"""Hostile traffic for the two wires: what an attacker on the same network can send, seeded.

`HostileTraffic` makes datagrams: random bytes, and framed MAVLink 2 packets
with a valid CRC and a random or extreme payload for any message id of the
common dialect, claiming any identity (the vehicle's or the flight
software's among them), optionally with a forged signature. `blast` sends
them to a UDP address at a bounded rate for a bounded time. `RogueCamera`
is a Zenoh session that answers scan queries with garbage, truncated, huge,
NaN, old or foreign frames, or asks the camera for scans of its own.

`fuzz_landing` flies a lockstep software-in-the-loop landing while the
simulator's vehicle port and its ground-station link are fuzzed and a rogue
camera sits on the Zenoh mesh, and compares it with the same landing
undisturbed: the test suite runs it small, `avgs fuzz` large
(docs/security.md has the figures).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import socket
import struct
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hil.procs import free_port

log = logging.getLogger(__name__)

#: Message ids the two ends decode: every framed packet is one of these more often than not.
DECODED_IDS = tuple(sorted({
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE, mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink2.MAVLINK_MSG_ID_LANDING_TARGET, mavlink2.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
    mavlink2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT,
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, mavlink2.MAVLINK_MSG_ID_COMMAND_LONG,
    mavlink2.MAVLINK_MSG_ID_COMMAND_INT, mavlink2.MAVLINK_MSG_ID_TIMESYNC,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink2.MAVLINK_MSG_ID_PARAM_SET, mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    mavlink2.MAVLINK_MSG_ID_PING, mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
}))
ALL_IDS = tuple(sorted(mavlink2.mavlink_map))

#: Identities worth claiming: the vehicle's components, the flight software, a ground station, strangers.
TRUSTED_IDENTITIES = ((1, 1), (1, 154), (1, 100), (1, 196))
OTHER_IDENTITIES = ((255, 190), (77, 190), (1, 0), (0, 0), (245, 1))

_FLOAT_EXTREMES = (math.nan, math.inf, -math.inf, 1e38, -1e38, 2.0**63, 0.0, -0.0, 1e-45)
_INT_EXTREMES = (b"\xff", b"\x7f", b"\x80", b"\x00")


@dataclass
class TrafficCounts:
    """What a blast sent."""

    datagrams: int = 0
    random_bytes: int = 0
    framed: int = 0
    by_id: dict[int, int] = field(default_factory=dict)


class HostileTraffic:
    """Seeded hostile datagrams: random bytes and framed MAVLink 2 packets with valid CRCs."""

    def __init__(self, rng: np.random.Generator, *, identities: Sequence[tuple[int, int]] = (),
                 forge_signatures: bool = True) -> None:
        self.rng = rng
        self.identities = tuple(identities) or TRUSTED_IDENTITIES + OTHER_IDENTITIES
        self.forge_signatures = forge_signatures
        self._seq = 0

    def random_datagram(self, max_len: int = 280) -> bytes:
        """Random bytes; one in four starts with the MAVLink 2 magic so that the parser goes further."""
        n = int(self.rng.integers(1, max_len + 1))
        data = bytearray(self.rng.bytes(n))
        if self.rng.random() < 0.25:
            data[0] = mavlink2.PROTOCOL_MARKER_V2
        return bytes(data)

    def payload(self, msg_id: int) -> bytes:
        """A payload for `msg_id` of its full length: random bytes, or fields at extreme values."""
        cls = mavlink2.mavlink_map[msg_id]
        size = int(cls.unpacker.size)
        kind = self.rng.integers(0, 3)
        if kind == 0:
            return bytes(self.rng.bytes(size))
        if kind == 1:  # every 4-byte slot an extreme float, the rest extreme bytes
            out = bytearray()
            while len(out) + 4 <= size:
                out += struct.pack("<f", float(self.rng.choice(np.array(_FLOAT_EXTREMES))))
            while len(out) < size:
                out += _INT_EXTREMES[int(self.rng.integers(0, len(_INT_EXTREMES)))]
            return bytes(out[:size])
        fill = _INT_EXTREMES[int(self.rng.integers(0, len(_INT_EXTREMES)))]
        return fill * size

    def framed(self, msg_id: int | None = None, identity: tuple[int, int] | None = None) -> bytes:
        """One MAVLink 2 packet with a valid CRC (and, now and then, a forged signature)."""
        if msg_id is None:
            pool = DECODED_IDS if self.rng.random() < 0.7 else ALL_IDS
            msg_id = int(pool[int(self.rng.integers(0, len(pool)))])
        if identity is None:
            identity = self.identities[int(self.rng.integers(0, len(self.identities)))]
        cls = mavlink2.mavlink_map[msg_id]
        payload = self.payload(msg_id)
        if self.rng.random() < 0.5:  # MAVLink 2 trims trailing zeros; a shorter payload is legal too
            payload = payload[:int(self.rng.integers(1, len(payload) + 1))]
        signed = self.forge_signatures and self.rng.random() < 0.2
        self._seq = (self._seq + 1) & 0xFF
        header = struct.pack("<BBBBBBBHB", mavlink2.PROTOCOL_MARKER_V2, len(payload),
                             mavlink2.MAVLINK_IFLAG_SIGNED if signed else 0, 0, self._seq,
                             identity[0] & 0xFF, identity[1] & 0xFF, msg_id & 0xFFFF, msg_id >> 16)
        crc = mavlink2.x25crc(header[1:] + payload)
        crc.accumulate(struct.pack("B", cls.crc_extra))
        packet = header + payload + struct.pack("<H", crc.crc)
        if signed:  # link id, a plausible timestamp, a random signature
            stamp = int((time.time() - 1420070400.0) * 100_000) + int(self.rng.integers(-10**6, 10**6))
            packet += struct.pack("<B", int(self.rng.integers(0, 256))) + max(stamp, 0).to_bytes(6, "little")
            packet += self.rng.bytes(6)
        return packet

    def mixed(self, n_framed: int, n_random_bytes: int) -> Iterator[tuple[str, bytes]]:
        """`n_framed` framed packets and random datagrams adding up to `n_random_bytes` bytes, shuffled."""
        kinds = ["framed"] * n_framed
        randoms: list[bytes] = []
        total = 0
        while total < n_random_bytes:
            d = self.random_datagram()
            randoms.append(d[: n_random_bytes - total])
            total += len(randoms[-1])
        kinds += ["random"] * len(randoms)
        order = self.rng.permutation(len(kinds))
        it = iter(randoms)
        for i in order:
            if kinds[i] == "framed":
                yield "framed", self.framed()
            else:
                yield "random", next(it)


def blast(sock: socket.socket, address: tuple[str, int] | None, traffic: Iterator[tuple[str, bytes]], *,
          rate_per_s: float = 5000.0, max_s: float = 120.0, stop: threading.Event | None = None) -> TrafficCounts:
    """Send `traffic` from `sock` (to `address`, or to where it is connected) at most `rate_per_s`."""
    counts = TrafficCounts()
    t0 = time.monotonic()
    for kind, data in traffic:
        if stop is not None and stop.is_set():
            break
        now = time.monotonic()
        if now - t0 > max_s:
            break
        ahead = counts.datagrams / rate_per_s - (now - t0)
        if ahead > 0:
            time.sleep(ahead)
        try:
            if address is None:
                sock.send(data)
            else:
                sock.sendto(data, address)
        except OSError:  # a port that is gone answers with ICMP; keep going
            pass
        counts.datagrams += 1
        if kind == "framed":
            counts.framed += 1
            msg_id = data[7] | data[8] << 8 | data[9] << 16
            counts.by_id[msg_id] = counts.by_id.get(msg_id, 0) + 1
        else:
            counts.random_bytes += len(data)
    return counts


# --------------------------------------------------------------------------- the Zenoh side


ROGUE_REPLIES = ("garbage", "truncated", "huge", "nan", "old", "foreign", "error")


class RogueCamera:
    """A Zenoh session on the camera's mesh that answers scan queries it should not, or asks its own.

    `replies` cycles through the kinds of bad answer (`ROGUE_REPLIES`); the
    huge one is `huge_bytes` long. `ask(n)` sends `n` scan queries of its own
    to the genuine server (foreign queries).
    """

    def __init__(self, vehicle: str, *, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 replies: Sequence[str] = ROGUE_REPLIES, huge_bytes: int = 50 << 20, answer: bool = True) -> None:
        import zenoh

        from avgs_fsw.camera.zenoh_driver import camera_keys, zenoh_config

        self.keys = camera_keys(vehicle)
        self.replies = tuple(replies)
        self.huge_bytes = huge_bytes
        self.sent: dict[str, int] = {}
        self.asked = 0
        self._i = 0
        self._lock = threading.Lock()
        self.session = zenoh.open(zenoh_config(connect=connect, listen=listen))
        self._queryable = self.session.declare_queryable(self.keys.scan, self._answer) if answer else None

    def _answer(self, query: Any) -> None:
        with self._lock:
            kind = self.replies[self._i % len(self.replies)]
            self._i += 1
            self.sent[kind] = self.sent.get(kind, 0) + 1
        try:
            if kind == "error":
                query.reply_err("rogue error")
                return
            query.reply(self.keys.scan, self._payload(kind, query))
        except Exception as exc:  # noqa: BLE001 - a rogue that fails to answer is still a rogue
            log.debug("rogue reply %s failed: %s", kind, exc)
        finally:
            query.drop()

    def _payload(self, kind: str, query: Any) -> bytes:
        from avgs_fsw.camera import wire
        from avgs_fsw.core.scan import Scan, ScanRequest

        rng = np.random.default_rng(self._i)
        if kind == "garbage":
            return bytes(rng.bytes(int(rng.integers(1, 4096))))
        if kind == "huge":
            return wire.FRAME_MAGIC + b"\x00" * (self.huge_bytes - 4)
        raw = bytes(query.payload.to_bytes()) if query.payload is not None else b""
        try:
            asked = wire.read_request(raw)
        except Exception:  # noqa: BLE001 - an undecodable query: answer garbage
            return bytes(rng.bytes(64))
        request: ScanRequest = asked.request
        nonce = asked.nonce  # the rogue sees the query, so it can echo its nonce
        rows, cols = request.grid
        lines, elements = request.samples
        samples = np.full((rows, cols, lines, elements), 0.5, dtype=np.float32)  # perfectly smooth ground
        t_exp = request.t_request_us
        if kind == "nan":
            samples[...] = np.nan
        if kind == "old":
            request = replace(request, t_request_us=request.t_request_us - 1_000_000)
            t_exp -= 1_000_000
        scan = Scan(request=request, frame_counter=10**9 + self._i, t_exposure_us=t_exp, subframes=samples)
        data = wire.encode_frame(scan, stream_id=0xBAD0 + self._i, nonce=nonce)
        if kind == "truncated":
            return data[: len(data) // 2]
        return data

    def ask(self, n: int, timeout_s: float = 0.5) -> int:
        """Send `n` scan queries of its own (a valid request each); how many frames came back."""
        from avgs_fsw.camera import wire
        from avgs_fsw.core.scan import ScanRequest

        got = 0
        for i in range(n):
            req = ScanRequest(request_id=10**6 + i, center_tan=(0.0, 0.0), half_width_tan=0.05,
                              t_request_us=0)
            payload = wire.encode_request(req, nonce=int.from_bytes(os.urandom(8), "little"))
            for reply in self.session.get(self.keys.scan, payload=payload, timeout=timeout_s):
                if reply.ok is not None:
                    got += 1
            self.asked += 1
        return got

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if self._queryable is not None:
                self._queryable.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


# --------------------------------------------------------------------------- a fuzzed landing


@dataclass(frozen=True, slots=True)
class FuzzPlan:
    """How much hostile traffic a fuzzed landing gets, per endpoint."""

    framed: int = 10_000
    random_bytes: int = 100_000
    rate_per_s: float = 5000.0
    rogue_queries: int = 20
    rogue_replies: bool = True
    seed: int = 0


def fuzz_landing(out: Path, *, scenario: str = "paper-digital", seed: int = 0, mode: str = "guided",
                 plan: FuzzPlan = FuzzPlan(), signing_key_file: Path | None = None,
                 overrides: Sequence[str] = (), reference: bool = True,
                 timeout_s: float = 600.0) -> dict[str, Any]:
    """A lockstep landing under hostile traffic, and (with `reference`) the same landing undisturbed.

    Two UDP endpoints are fuzzed while the landing flies: the simulator's
    vehicle port (the fuzzer is a stranger on the network) and its
    ground-station link (the fuzzer is the ground station). A rogue camera
    connected to the flight software's Zenoh mesh answers its scan queries with
    bad frames, and asks the genuine camera for scans of its own. Returns
    what was sent, both summaries and whether the touchdown is identical.
    """
    from hil.sil import SilOptions, run_sil

    out.mkdir(parents=True, exist_ok=True)
    base = SilOptions(scenario=scenario, seed=seed, mode=mode, lockstep=True, plots=False, save_scans=False,
                      overrides=tuple(overrides), timeout_s=timeout_s, signing_key_file=signing_key_file)
    result: dict[str, Any] = {"plan": {"framed": plan.framed, "random_bytes": plan.random_bytes,
                                       "rate_per_s": plan.rate_per_s, "rogue_queries": plan.rogue_queries,
                                       "seed": plan.seed},
                              "signing": signing_key_file is not None or bool(os.environ.get("AVGS_SIGNING_KEY"))}
    if reference:
        ref = run_sil(replace(base, out=out / "reference", gcs_url=None))
        result["reference"] = _brief(ref)
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    gcs_port = gcs_sock.getsockname()[1]
    rogue_port = free_port(kind=socket.SOCK_STREAM)
    rogue = RogueCamera("lander1", listen=[f"tcp/127.0.0.1:{rogue_port}"], answer=plan.rogue_replies)
    stop = threading.Event()
    sent: dict[str, Any] = {}
    threads: list[threading.Thread] = []

    def on_start(ports: dict[str, Any]) -> None:
        events = Path(ports["run_dir"]) / "events.jsonl"

        def attack() -> None:
            deadline = time.monotonic() + timeout_s
            while not stop.is_set() and time.monotonic() < deadline:  # the link up: the first cycle run
                with contextlib.suppress(OSError):
                    if b'"kind":"cycle"' in events.read_bytes():
                        break
                time.sleep(0.02)
            rng = np.random.default_rng(plan.seed)
            vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vehicle.bind(("127.0.0.1", 0))
            targets = (("vehicle_port", vehicle, ("127.0.0.1", int(ports["mavlink_port"]))),
                       ("gcs_link", gcs_sock, None))
            workers = []
            for name, sock, addr in targets:
                traffic = HostileTraffic(np.random.default_rng(rng.integers(1 << 62)))

                def go(name: str = name, sock: socket.socket = sock, addr: Any = addr,
                       traffic: HostileTraffic = traffic) -> None:
                    if addr is None:  # the ground station answers where the simulator's link sends from
                        addr = _first_sender(sock, stop)
                        if addr is None:
                            return
                    sent[name] = asdict(blast(sock, addr, traffic.mixed(plan.framed, plan.random_bytes),
                                              rate_per_s=plan.rate_per_s, max_s=timeout_s, stop=stop))
                t = threading.Thread(target=go, daemon=True)
                t.start()
                workers.append(t)
            if plan.rogue_queries:  # a stranger connected to the camera server asks for scans of its own
                asker = RogueCamera("lander1", connect=[str(ports["zenoh_endpoint"])], answer=False)
                try:
                    time.sleep(0.2)  # its link to the server up
                    sent["rogue_queries"] = plan.rogue_queries
                    sent["rogue_frames_got"] = asker.ask(plan.rogue_queries)
                finally:
                    asker.close()
            for t in workers:
                t.join()
            vehicle.close()

        t = threading.Thread(target=attack, daemon=True)
        t.start()
        threads.append(t)

    try:
        fuzzed = run_sil(replace(base, out=out / "fuzzed", gcs_url=f"udpout:127.0.0.1:{gcs_port}",
                                 camera_connect=(f"tcp/127.0.0.1:{rogue_port}",)), on_start=on_start)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=10.0)
        rogue.close()
        gcs_sock.close()
    sent["rogue_replies"] = dict(rogue.sent)
    result["sent"] = sent
    result["fuzzed"] = _brief(fuzzed)
    if reference:
        result["identical"] = result["reference"]["touchdown"] == result["fuzzed"]["touchdown"]
    (out / "fuzz.json").write_text(json.dumps(result, indent=1, default=str))
    return result


def _brief(summary: dict[str, Any]) -> dict[str, Any]:
    td = summary.get("touchdown") or {}
    return {"verdict": summary.get("verdict"), "touchdown": [td.get("x_m"), td.get("y_m")],
            "cycles": summary.get("cycles"), "missed_cycles": summary.get("missed_cycles"),
            "fsw_cycles": summary.get("fsw_cycles"), "failure": summary.get("failure"),
            "wall_time_s": summary.get("wall_time_s"), "integrity": summary.get("integrity")}


def _first_sender(sock: socket.socket, stop: threading.Event) -> tuple[str, int] | None:
    """The address of the first datagram `sock` receives (where the simulator's ground-station link is)."""
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            _, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        except OSError:
            return None
        sock.settimeout(None)
        return (str(addr[0]), int(addr[1]))
    return None



# --------------------------------------------------------------------------- straight at the links


def fuzz_links(datagrams: int, *, framed_fraction: float = 0.5, seed: int = 0, signed: bool = False,
               rate_per_s: float = 50_000.0, progress: bool = False) -> dict[str, Any]:
    """`datagrams` hostile datagrams at a flight-software endpoint and at a vehicle endpoint, each with its
    genuine peer talking to it meanwhile; what each decoded, refused, raised, and whether the genuine
    traffic still came through. Both endpoints listen (`udpin`) so that the fuzzer can reach them.
    """
    from avgs_fsw.core.vehicle import VehicleState
    from avgs_fsw.link.mavlink import FswLink
    from sim_bridge.link.mavlink_vehicle import VehicleLink

    key = os.urandom(32) if signed else None
    fsw_target = FswLink("udpin:127.0.0.1:0", signing_key=key)
    fsw_port = fsw_target.transport.local_address[1]  # type: ignore[index]
    its_vehicle = VehicleLink(f"udpout:127.0.0.1:{fsw_port}", None, signing_key=key)
    vehicle_target = VehicleLink("udpin:127.0.0.1:0", None, signing_key=key)
    vehicle_port = vehicle_target.fsw_transport.local_address[1]  # type: ignore[index]
    its_fsw = FswLink(f"udpout:127.0.0.1:{vehicle_port}", signing_key=key)
    stop = threading.Event()
    errors: dict[str, list[str]] = {"flight_software": [], "vehicle": []}
    genuine = {"flight_software_states": 0, "vehicle_heartbeats": 0}

    def run_fsw_side() -> None:
        t_us = 0
        while not stop.is_set():
            t_us += 20_000
            state = VehicleState(t_us=t_us, pos_ned_m=(0.0, 0.0, -500.0), vel_ned_mps=(0.0, 0.0, 10.0),
                                 att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=500.0)
            try:
                its_vehicle.publish_state(state, force=True)
                its_vehicle.pump(0.0)
                before = fsw_target.latest_state()
                fsw_target.poll(0.02)
                after = fsw_target.latest_state()
                if after is not None and after is not before:
                    genuine["flight_software_states"] += 1
            except Exception as exc:  # noqa: BLE001 - what the fuzz is for: count, never stop
                errors["flight_software"].append(f"{type(exc).__name__}: {exc}")
                if len(errors["flight_software"]) > 100:
                    return

    def run_vehicle_side() -> None:
        t_us = 0
        while not stop.is_set():
            t_us += 20_000
            try:
                its_fsw.poll(0.0)
                got = vehicle_target.pump(0.02)
                genuine["vehicle_heartbeats"] += sum(1 for m in got if type(m).__name__ == "Heartbeat")
            except Exception as exc:  # noqa: BLE001
                errors["vehicle"].append(f"{type(exc).__name__}: {exc}")
                if len(errors["vehicle"]) > 100:
                    return

    threads = [threading.Thread(target=run_fsw_side, daemon=True),
               threading.Thread(target=run_vehicle_side, daemon=True)]
    for t in threads:
        t.start()
    rng = np.random.default_rng(seed)
    sent: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        for name, port in (("flight_software", fsw_port), ("vehicle", vehicle_port)):
            traffic = HostileTraffic(np.random.default_rng(rng.integers(1 << 62)))
            n_framed = int(round(datagrams * framed_fraction))
            stream = _datagram_stream(traffic, n_framed, datagrams - n_framed)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=datagrams, desc=f"fuzz {name}", unit="dgram", file=__import__("sys").stderr)
            counts = blast(sock, ("127.0.0.1", port), _counting(stream, bar), rate_per_s=rate_per_s,
                           max_s=3600.0)
            if bar is not None:
                bar.close()
            sock.close()
            sent[name] = {"datagrams": counts.datagrams, "framed": counts.framed,
                          "random_bytes": counts.random_bytes, "message_ids": len(counts.by_id)}
        time.sleep(0.5)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=10.0)
    wall = time.perf_counter() - t0
    result = {
        "signed": signed, "wall_s": wall, "sent": sent, "exceptions": {k: len(v) for k, v in errors.items()},
        "first_exceptions": {k: v[:3] for k, v in errors.items()}, "genuine": genuine,
        "flight_software": {"stats": asdict(fsw_target.stats), "integrity": fsw_target.integrity()},
        "vehicle": {"stats": asdict(vehicle_target.stats), "integrity": vehicle_target.integrity()},
    }
    for link in (fsw_target, its_fsw):
        link.close()
    for vlink in (its_vehicle, vehicle_target):
        vlink.close()
    return result


def _datagram_stream(traffic: HostileTraffic, n_framed: int, n_random: int) -> Iterator[tuple[str, bytes]]:
    """`n_framed` framed packets and `n_random` random datagrams, interleaved by the traffic's generator."""
    left = {"framed": n_framed, "random": n_random}
    while left["framed"] or left["random"]:
        total = left["framed"] + left["random"]
        kind = "framed" if traffic.rng.random() * total < left["framed"] else "random"
        left[kind] -= 1
        yield kind, traffic.framed() if kind == "framed" else traffic.random_datagram()


def _counting(stream: Iterator[tuple[str, bytes]], bar: Any) -> Iterator[tuple[str, bytes]]:
    for i, item in enumerate(stream):
        if bar is not None and i % 1000 == 999:
            bar.update(1000)
        yield item
