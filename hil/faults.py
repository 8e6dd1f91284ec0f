"""Faults on the real wires: a datagram relay between the two programs and a proxy on the camera's Zenoh path.

`FaultSpec` is what `avgs sil --fault SPEC` and `avgs campaign --faults SPEC`
take: comma-separated `key=value` (`parse_fault_spec`; every key below, its
unit and range in `FAULT_KEYS`). The faults act on the code path a flight
would use, not on mocks:

- `DatagramRelay` sits on the MAVLink link: the flight software sends to the
  relay, the relay to the simulator, and back. It drops (`loss`, or
  `loss_up` / `loss_down` one way), delays (`delay_ms`, `jitter_ms`),
  duplicates (`duplicate`), swaps adjacent datagrams (`reorder`), and blacks
  the link out both ways (`blackout_s` from when the vehicle reports
  `blackout_alt_m` above the ground, or from vehicle time `blackout_t_s`). It
  reads the vehicle's ALTITUDE and LOCAL_POSITION_NED on the way to know the
  altitude and vehicle time, and calls back when the altitudes that trigger
  the process faults (`kill_fsw_alt_m`, `stall_sim_alt_m`) are crossed.
- `ScanProxy` sits on the camera's Zenoh path: the flight software's camera
  connects to it and it forwards each query to the simulator's camera server,
  dropping (`scan_loss`) or delaying (`scan_delay_ms`) the answer.

Every random decision is seeded (`seed`) and, for loss, duplication and scan
loss, made from the datagram's content (message id, payload and how many
times that content was seen), not from arrival order or the wall clock: a
lockstep landing with those faults is the same every time. Delay, jitter,
reordering and the process faults act in wall time, so they are
reproducible only in distribution (docs/reliability.md).
"""

from __future__ import annotations

import hashlib
import heapq
import logging
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from hil.errors import UsageError
from hil.procs import free_port

log = logging.getLogger(__name__)

_MAVLINK2_MAGIC = 0xFD


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """The faults of one run (all off by default)."""

    loss: float = 0.0
    loss_up: float | None = None
    loss_down: float | None = None
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    blackout_s: float = 0.0
    blackout_alt_m: float | None = None
    blackout_t_s: float | None = None
    kill_fsw_alt_m: float | None = None
    restart_after_s: float | None = None
    stall_sim_alt_m: float | None = None
    stall_s: float = 0.0
    scan_loss: float = 0.0
    scan_delay_ms: float = 0.0
    seed: int = 0

    @property
    def up_loss(self) -> float:
        """Fraction of flight software -> vehicle datagrams dropped."""
        return self.loss if self.loss_up is None else self.loss_up

    @property
    def down_loss(self) -> float:
        """Fraction of vehicle -> flight software datagrams dropped."""
        return self.loss if self.loss_down is None else self.loss_down

    @property
    def needs_relay(self) -> bool:
        return any((self.up_loss, self.down_loss, self.delay_ms, self.jitter_ms, self.duplicate, self.reorder,
                    self.blackout_s, self.kill_fsw_alt_m is not None, self.stall_sim_alt_m is not None))

    @property
    def needs_proxy(self) -> bool:
        return bool(self.scan_loss or self.scan_delay_ms)

    @property
    def any(self) -> bool:
        return self.needs_relay or self.needs_proxy

    @property
    def lockstep_reproducible(self) -> bool:
        """Whether a lockstep landing with these faults is the same every time (no wall-time fault)."""
        return not (self.delay_ms or self.jitter_ms or self.reorder or self.kill_fsw_alt_m is not None
                    or self.stall_sim_alt_m is not None or self.scan_delay_ms)

    def to_text(self) -> str:
        """The spec back as `key=value,...` (only what differs from no fault)."""
        default = FaultSpec()
        return ",".join(f"{f.name}={getattr(self, f.name):g}" if isinstance(getattr(self, f.name), float)
                        else f"{f.name}={getattr(self, f.name)}"
                        for f in fields(self) if getattr(self, f.name) != getattr(default, f.name))

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


#: key -> (unit, low, high, what it does)
FAULT_KEYS: dict[str, tuple[str, float, float, str]] = {
    "loss": ("fraction", 0.0, 1.0, "datagrams dropped each way"),
    "loss_up": ("fraction", 0.0, 1.0, "flight software -> vehicle datagrams dropped (over loss)"),
    "loss_down": ("fraction", 0.0, 1.0, "vehicle -> flight software datagrams dropped (over loss)"),
    "delay_ms": ("ms", 0.0, 10_000.0, "every datagram held this long (wall time)"),
    "jitter_ms": ("ms", 0.0, 10_000.0, "plus a uniform random extra delay up to this"),
    "duplicate": ("fraction", 0.0, 1.0, "datagrams sent twice"),
    "reorder": ("fraction", 0.0, 1.0, "datagrams held back behind the next one"),
    "blackout_s": ("s", 0.0, 600.0, "nothing passes either way for this long (vehicle time)"),
    "blackout_alt_m": ("m", 0.0, 100_000.0, "the blackout starts when the vehicle is this high above the ground"),
    "blackout_t_s": ("s", 0.0, 100_000.0, "or at this vehicle time"),
    "kill_fsw_alt_m": ("m", 0.0, 100_000.0, "kill -9 the flight software at this height"),
    "restart_after_s": ("s", 0.0, 600.0, "start it again this long after the kill (wall time)"),
    "stall_sim_alt_m": ("m", 0.0, 100_000.0, "stop the simulator (SIGSTOP) at this height ..."),
    "stall_s": ("s", 0.0, 600.0, "... for this long (wall time), then SIGCONT"),
    "scan_loss": ("fraction", 0.0, 1.0, "camera scans whose answer is dropped"),
    "scan_delay_ms": ("ms", 0.0, 60_000.0, "camera answers held this long"),
    "seed": ("", 0.0, float(2**63 - 1), "seed of every random decision"),
}


def parse_fault_spec(text: str | None, *, where: str = "--fault") -> FaultSpec:
    """A FaultSpec from `key=value,...`; UsageError names the bad key or value and the allowed range."""
    if text is None or not text.strip() or text.strip().lower() == "none":
        return FaultSpec()
    values: dict[str, Any] = {}
    for piece in text.split(","):
        piece = piece.strip()
        if not piece:
            continue
        key, sep, raw = piece.partition("=")
        key = key.strip()
        if not sep:
            raise UsageError(f"{where} {text!r}: {piece!r} is not key=value (keys: {', '.join(FAULT_KEYS)})")
        if key not in FAULT_KEYS:
            raise UsageError(f"{where}: unknown key {key!r} (keys: {', '.join(FAULT_KEYS)})")
        if key in values:
            raise UsageError(f"{where}: {key} given twice")
        unit, low, high, _ = FAULT_KEYS[key]
        try:
            value = float(raw)
        except ValueError:
            raise UsageError(f"{where}: {key}={raw!r} is not a number") from None
        if not math.isfinite(value) or not low <= value <= high:
            raise UsageError(f"{where}: {key}={raw} is outside {low:g}..{high:g}{' ' + unit if unit else ''}")
        values[key] = int(value) if key == "seed" else value
    spec = FaultSpec(**values)
    if spec.blackout_s and spec.blackout_alt_m is None and spec.blackout_t_s is None:
        raise UsageError(f"{where}: blackout_s needs blackout_alt_m or blackout_t_s (when it starts)")
    if (spec.blackout_alt_m is not None or spec.blackout_t_s is not None) and not spec.blackout_s:
        raise UsageError(f"{where}: blackout_alt_m / blackout_t_s need blackout_s (how long)")
    if spec.restart_after_s is not None and spec.kill_fsw_alt_m is None:
        raise UsageError(f"{where}: restart_after_s needs kill_fsw_alt_m")
    if spec.stall_sim_alt_m is not None and not spec.stall_s:
        raise UsageError(f"{where}: stall_sim_alt_m needs stall_s (how long)")
    return spec


# --------------------------------------------------------------------------- a campaign's faults


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """The faults of a campaign: a FaultSpec per run, values given as `low:high` drawn per run.

    `avgs campaign --faults "kill_fsw_alt_m=150:600,restart_after_s=1"`
    kills the flight software of run i at a height drawn uniformly from
    150-600 m, the same for every mode of the run (a paired comparison), from
    the run's seed. Every random decision of run i is seeded with its seed
    unless the plan gives `seed`.
    """

    text: str
    fixed: tuple[tuple[str, float], ...] = ()
    ranges: tuple[tuple[str, float, float], ...] = ()

    @property
    def any(self) -> bool:
        return bool(self.fixed or self.ranges)

    def for_run(self, run_seed: int) -> FaultSpec:
        values: dict[str, Any] = dict(self.fixed)
        for key, low, high in self.ranges:
            values[key] = low + (high - low) * _uniform(run_seed, "plan", key)
        if "seed" not in values:
            values["seed"] = int(run_seed)
        else:
            values["seed"] = int(values["seed"])
        return FaultSpec(**values)

    @property
    def upper(self) -> FaultSpec:
        """The plan with every range at its high end: what any run's faults need (a relay, a proxy)."""
        values: dict[str, Any] = dict(self.fixed)
        values.update({key: high for key, _, high in self.ranges})
        values["seed"] = int(values.get("seed", 0))
        return FaultSpec(**values)


def parse_fault_plan(text: str | None, *, where: str = "--faults") -> FaultPlan:
    """A FaultPlan from `key=value,...` where a value may be `low:high`; UsageError names what is wrong."""
    if text is None or not text.strip() or text.strip().lower() == "none":
        return FaultPlan("")
    fixed: list[tuple[str, float]] = []
    ranges: list[tuple[str, float, float]] = []
    plain: list[str] = []
    for piece in text.split(","):
        piece = piece.strip()
        if not piece:
            continue
        key, sep, raw = piece.partition("=")
        key = key.strip()
        low_s, colon, high_s = raw.partition(":")
        if not (sep and colon):
            plain.append(piece)
            continue
        if key not in FAULT_KEYS:
            raise UsageError(f"{where}: unknown key {key!r} (keys: {', '.join(FAULT_KEYS)})")
        if key == "seed":
            raise UsageError(f"{where}: seed takes one value, not a range")
        unit, lo_ok, hi_ok, _ = FAULT_KEYS[key]
        try:
            low, high = float(low_s), float(high_s)
        except ValueError:
            raise UsageError(f"{where}: {key}={raw!r} is not a number or low:high") from None
        for v in (low, high):
            if not math.isfinite(v) or not lo_ok <= v <= hi_ok:
                raise UsageError(f"{where}: {key}={raw} is outside {lo_ok:g}..{hi_ok:g}{' ' + unit if unit else ''}")
        if high < low:
            raise UsageError(f"{where}: {key}={raw}: the range's low end is above its high end")
        ranges.append((key, low, high))
    # the plain keys, checked as a spec; every range's key must be valid alongside them (its low end stands in)
    spec = parse_fault_spec(",".join(plain + [f"{k}={lo:g}" for k, lo, _ in ranges]), where=where)
    range_keys = {k for k, _, _ in ranges}
    default = FaultSpec()
    for f in fields(FaultSpec):
        v = getattr(spec, f.name)
        if f.name not in range_keys and v != getattr(default, f.name):
            fixed.append((f.name, v))
    return FaultPlan(text.strip(), tuple(fixed), tuple(ranges))


# --------------------------------------------------------------------------- the MAVLink relay


def _uniform(seed: int, *parts: bytes | int | str) -> float:
    """A number in [0, 1) fixed by the seed and the parts: the same datagram content, the same decision."""
    h = hashlib.blake2b(digest_size=8, key=struct.pack("<Q", seed & (2**64 - 1)))
    for p in parts:
        h.update(p if isinstance(p, bytes) else str(p).encode())
        h.update(b"\x00")
    return int.from_bytes(h.digest(), "little") / 2.0**64


def _content(data: bytes) -> tuple[int, bytes]:
    """Message id and payload of a MAVLink 2 datagram (sequence number and signature left out); else the bytes."""
    if len(data) >= 12 and data[0] == _MAVLINK2_MAGIC:
        n = data[1]
        msg_id = data[7] | data[8] << 8 | data[9] << 16
        return msg_id, bytes(data[10:10 + n])
    return -1, bytes(data)


@dataclass
class DirectionStats:
    """What the relay did to one direction's datagrams."""

    received: int = 0
    forwarded: int = 0
    lost: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0


@dataclass
class RelayStats:
    up: DirectionStats = field(default_factory=DirectionStats)
    """flight software -> vehicle"""
    down: DirectionStats = field(default_factory=DirectionStats)
    """vehicle -> flight software"""
    blackouts: list[dict[str, float]] = field(default_factory=list)
    triggers: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"up": asdict(self.up), "down": asdict(self.down), "blackouts": list(self.blackouts),
                "triggers": list(self.triggers)}


AltitudeHook = Callable[[str, float, float], None]
"""Called once per trigger: (trigger name, altitude m, vehicle time s)."""


class DatagramRelay:
    """A UDP relay between the flight software and the vehicle's `udpin` port, applying a FaultSpec.

    The flight software sends to `fsw_port`; the relay sends on to the vehicle
    at `vehicle_address` from a socket of its own and back to whoever sent to
    `fsw_port`. `on_trigger` is called from the relay's thread when the
    vehicle first reports a height at or below `kill_fsw_alt_m` ("kill_fsw")
    or `stall_sim_alt_m` ("stall_sim").
    """

    def __init__(self, vehicle_address: tuple[str, int], spec: FaultSpec, *,
                 on_trigger: AltitudeHook | None = None, host: str = "127.0.0.1") -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.spec = spec
        self.stats = RelayStats()
        self.on_trigger = on_trigger
        self._fsw_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._fsw_sock.bind((host, 0))
        self._veh_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._veh_sock.bind((host, 0))
        self._veh_sock.connect(vehicle_address)
        for s in (self._fsw_sock, self._veh_sock):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.setblocking(False)
        self._fsw_addr: tuple[str, int] | None = None
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._seen: dict[tuple[str, int, bytes], int] = {}
        self._held: dict[str, bytes | None] = {"up": None, "down": None}
        self._held_since: dict[str, float] = {"up": 0.0, "down": 0.0}
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._n = 0
        self._jitter_i = 0
        self.alt_m: float | None = None
        self.t_s: float | None = None
        self._blackout: tuple[float, float] | None = None
        self._fired: set[str] = set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fault-relay", daemon=True)

    @property
    def fsw_port(self) -> int:
        """Where the flight software sends (its `udpout` port)."""
        return int(self._fsw_sock.getsockname()[1])

    def reset(self, spec: FaultSpec, on_trigger: AltitudeHook | None = None) -> None:
        """A new run through the same relay: its faults, fresh counters, no blackout, no trigger fired."""
        with self._lock:
            self.spec = spec
            self.on_trigger = on_trigger
            self.stats = RelayStats()
            self._seen.clear()
            self._held = {"up": None, "down": None}
            self._queue.clear()
            self.alt_m = self.t_s = None
            self._blackout = None
            self._fired.clear()
            self._fsw_addr = None

    def start(self) -> DatagramRelay:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._fsw_sock.close()
        self._veh_sock.close()

    def __enter__(self) -> DatagramRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        socks = [self._fsw_sock, self._veh_sock]
        while not self._stop.is_set():
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            if any(self._held.values()):
                timeout = min(timeout, 0.005)
            try:
                readable, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            with self._lock:
                for sock in readable:
                    while True:
                        try:
                            data, addr = sock.recvfrom(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:  # ICMP from a peer that is gone: keep relaying
                            break
                        if sock is self._fsw_sock:
                            self._fsw_addr = (str(addr[0]), int(addr[1]))
                            self._datagram("up", data)
                        else:
                            self._watch(data)
                            self._datagram("down", data)
                self._release_due()

    def _watch(self, data: bytes) -> None:
        """Altitude and vehicle time from the vehicle's messages, and the triggers they cross."""
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a relay never stops on what it carries
            msgs = []
        for m in msgs:
            kind = m.get_type()
            if kind == "ALTITUDE" and math.isfinite(m.altitude_terrain) and m.altitude_terrain > -1000:
                self.alt_m = float(m.altitude_terrain)
                self.t_s = m.time_usec / 1e6
            elif kind == "LOCAL_POSITION_NED":
                self.t_s = m.time_boot_ms / 1e3
        if self.alt_m is None or self.t_s is None:
            return
        s = self.spec
        if s.blackout_s and self._blackout is None:
            start = ((s.blackout_alt_m is not None and self.alt_m <= s.blackout_alt_m)
                     or (s.blackout_t_s is not None and self.t_s >= s.blackout_t_s))
            if start:
                self._blackout = (self.t_s, self.t_s + s.blackout_s)
                self.stats.blackouts.append({"start_t_s": self.t_s, "end_t_s": self.t_s + s.blackout_s,
                                             "alt_m": self.alt_m})
                log.info("fault: blackout from %.1f s (%.0f m) for %.1f s", self.t_s, self.alt_m, s.blackout_s)
        for name, alt in (("kill_fsw", s.kill_fsw_alt_m), ("stall_sim", s.stall_sim_alt_m)):
            if alt is not None and name not in self._fired and self.alt_m <= alt:
                self._fired.add(name)
                self.stats.triggers.append({"fault": name, "alt_m": self.alt_m, "t_s": self.t_s,
                                            "wall": time.time()})
                if self.on_trigger is not None:
                    try:
                        self.on_trigger(name, self.alt_m, self.t_s)
                    except Exception as exc:  # noqa: BLE001 - report, keep relaying
                        log.warning("fault trigger %s failed: %s", name, exc)

    def _in_blackout(self) -> bool:
        b = self._blackout
        return b is not None and self.t_s is not None and b[0] <= self.t_s < b[1]

    def _datagram(self, way: str, data: bytes) -> None:
        st = self.stats.up if way == "up" else self.stats.down
        st.received += 1
        if self._in_blackout():
            st.blacked_out += 1
            return
        msg_id, payload = _content(data)
        key = (way, msg_id, payload)
        k = self._seen.get(key, 0)
        self._seen[key] = k + 1
        if len(self._seen) > 200_000:
            self._seen.clear()
        s = self.spec
        loss = s.up_loss if way == "up" else s.down_loss
        if loss and _uniform(s.seed, way, "loss", msg_id, payload, k) < loss:
            st.lost += 1
            return
        copies = 2 if s.duplicate and _uniform(s.seed, way, "dup", msg_id, payload, k) < s.duplicate else 1
        if copies == 2:
            st.duplicated += 1
        for _ in range(copies):
            if s.reorder and self._held[way] is None and _uniform(s.seed, way, "reorder", msg_id, payload, k) < s.reorder:
                self._held[way] = data
                self._held_since[way] = time.monotonic()
                st.reordered += 1
                continue
            self._schedule(way, data)
            held = self._held[way]
            if held is not None:  # the one held back goes after the one that overtook it
                self._held[way] = None
                self._schedule(way, held)

    def _schedule(self, way: str, data: bytes) -> None:
        s = self.spec
        delay_s = s.delay_ms / 1e3
        if s.jitter_ms:
            self._jitter_i += 1
            delay_s += _uniform(s.seed, "jitter", self._jitter_i) * s.jitter_ms / 1e3
        if delay_s <= 0:
            self._send(way, data)
            return
        self._n += 1
        heapq.heappush(self._queue, (time.monotonic() + delay_s, self._n, way, data))

    def _release_due(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, way, data = heapq.heappop(self._queue)
            self._send(way, data)
        for way in ("up", "down"):  # nothing came to overtake a held datagram: let it go
            held = self._held[way]
            if held is not None and now - self._held_since[way] > 0.02:
                self._held[way] = None
                self._schedule(way, held)

    def _send(self, way: str, data: bytes) -> None:
        st = self.stats.up if way == "up" else self.stats.down
        try:
            if way == "up":
                self._veh_sock.send(data)
            elif self._fsw_addr is not None:
                self._fsw_sock.sendto(data, self._fsw_addr)
            else:
                return
            st.forwarded += 1
        except OSError:
            pass


# --------------------------------------------------------------------------- the camera proxy


@dataclass
class ProxyStats:
    queries: int = 0
    forwarded: int = 0
    lost: int = 0
    delayed: int = 0
    no_answer: int = 0


class ScanProxy:
    """A Zenoh peer between the flight software's camera and the simulator's camera server.

    It listens on `listen` for the flight software and connects to the
    server's endpoint; its queryables (scan and info, remote queries only)
    forward each query to the server and its answers back, dropping a scan's
    answer with probability `scan_loss` (decided from the request's content)
    or holding it `scan_delay_ms`.
    """

    def reset(self, spec: FaultSpec) -> None:
        """A new run through the same proxy: its faults and fresh counters."""
        self.spec = spec
        self.stats = ProxyStats()

    def __init__(self, vehicle: str, server_endpoint: str, listen: str, spec: FaultSpec,
                 timeout_s: float = 10.0) -> None:
        import zenoh

        from avgs_fsw.camera.zenoh_driver import camera_keys, zenoh_config

        self.spec = spec
        self.stats = ProxyStats()
        self.timeout_s = timeout_s
        self.keys = camera_keys(vehicle)
        self._zenoh = zenoh
        self.session = zenoh.open(zenoh_config(connect=[server_endpoint], listen=[listen]))
        remote = zenoh.Locality.REMOTE
        self._entities = [
            self.session.declare_queryable(self.keys.scan, self._scan, allowed_origin=remote),
            self.session.declare_queryable(self.keys.info, self._info, allowed_origin=remote),
        ]

    def _forward(self, query: Any, key: str) -> list[Any]:
        payload = query.payload.to_bytes() if query.payload is not None else None
        replies = []
        for reply in self.session.get(key, payload=payload, timeout=self.timeout_s,
                                      consolidation=self._zenoh.ConsolidationMode.NONE):
            replies.append(reply)
        return replies

    def _answer(self, query: Any, key: str, replies: list[Any]) -> None:
        for reply in replies:
            if reply.ok is not None:
                query.reply(key, reply.ok.payload.to_bytes())
            elif reply.err is not None:
                query.reply_err(reply.err.payload.to_bytes())

    def _info(self, query: Any) -> None:
        try:
            self._answer(query, self.keys.info, self._forward(query, self.keys.info))
        except Exception as exc:  # noqa: BLE001
            log.debug("scan proxy: info failed: %s", exc)
        finally:
            query.drop()

    def _scan(self, query: Any) -> None:
        self.stats.queries += 1
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            replies = self._forward(query, self.keys.scan)
            if not replies:
                self.stats.no_answer += 1
                return
            s = self.spec
            # the request without its nonce: the same scan asked again in another run, the same decision
            content = raw[:-8] if len(raw) >= 8 else raw
            if s.scan_loss and _uniform(s.seed, "scan", content) < s.scan_loss:
                self.stats.lost += 1
                return
            if s.scan_delay_ms:
                self.stats.delayed += 1
                time.sleep(s.scan_delay_ms / 1e3)
            self._answer(query, self.keys.scan, replies)
            self.stats.forwarded += 1
        except Exception as exc:  # noqa: BLE001
            log.debug("scan proxy: scan failed: %s", exc)
        finally:
            query.drop()

    def close(self) -> None:
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


# --------------------------------------------------------------------------- a run's faults, wired


class FaultInjector:
    """A run's faults between the two programs: the relay and the proxy it needs, and the process faults.

    Start it before the flight software (it gives the URL and the camera
    endpoint the flight software must use), give it the hooks that kill and
    restart the flight software and stop and continue the simulator, and read
    `record()` at the end (what was done, when, and how often).
    """

    def __init__(self, spec: FaultSpec, *, vehicle_port: int, zenoh_endpoint: str, vehicle_id: str = "lander1",
                 proxy_port: int | None = None) -> None:
        self.spec = spec
        self.events: list[dict[str, Any]] = []
        self.kill_fsw: Callable[[], None] | None = None
        self.restart_fsw: Callable[[], None] | None = None
        self.stop_sim: Callable[[], None] | None = None
        self.continue_sim: Callable[[], None] | None = None
        self._timers: list[threading.Timer] = []
        self._lock = threading.Lock()
        self._vehicle_port = vehicle_port
        self._zenoh_endpoint = zenoh_endpoint
        self.relay = (DatagramRelay(("127.0.0.1", vehicle_port), spec, on_trigger=self._trigger)
                      if spec.needs_relay else None)
        self.proxy: ScanProxy | None = None
        self._proxy_endpoint = zenoh_endpoint
        if spec.needs_proxy:
            port = proxy_port or free_port(kind=socket.SOCK_STREAM)
            self._proxy_endpoint = f"tcp/127.0.0.1:{port}"
            self.proxy = ScanProxy(vehicle_id, zenoh_endpoint, self._proxy_endpoint, spec)

    @property
    def fsw_mavlink_url(self) -> str:
        """Where the flight software sends: the relay, or the vehicle itself."""
        port = self.relay.fsw_port if self.relay is not None else self._vehicle_port
        return f"udpout:127.0.0.1:{port}"

    @property
    def fsw_camera_endpoint(self) -> str:
        """Where the flight software's camera connects: the proxy, or the camera server itself."""
        return self._proxy_endpoint

    def start(self) -> FaultInjector:
        if self.relay is not None:
            self.relay.start()
        return self

    def _note(self, kind: str, **data: Any) -> None:
        with self._lock:
            self.events.append({"fault": kind, "wall": time.time(), **data})
        log.info("fault: %s %s", kind, data)

    def _later(self, delay_s: float, fn: Callable[[], None]) -> None:
        t = threading.Timer(delay_s, fn)
        t.daemon = True
        self._timers.append(t)
        t.start()

    def _trigger(self, name: str, alt_m: float, t_s: float) -> None:
        s = self.spec
        if name == "kill_fsw" and self.kill_fsw is not None:
            self.kill_fsw()
            self._note("kill_fsw", alt_m=alt_m, t_s=t_s)
            if s.restart_after_s is not None and self.restart_fsw is not None:
                restart = self.restart_fsw

                def again() -> None:
                    restart()
                    self._note("restart_fsw", after_s=s.restart_after_s)

                self._later(s.restart_after_s, again)
        elif name == "stall_sim" and self.stop_sim is not None:
            self.stop_sim()
            self._note("stall_sim", alt_m=alt_m, t_s=t_s, for_s=s.stall_s)
            if self.continue_sim is not None:
                resume = self.continue_sim

                def go_on() -> None:
                    resume()
                    self._note("continue_sim")

                self._later(s.stall_s, go_on)

    def stop(self) -> None:
        for t in self._timers:
            t.cancel()
        if self.relay is not None:
            self.relay.stop()
        if self.proxy is not None:
            self.proxy.close()

    def record(self) -> dict[str, Any]:
        """The faults of the run as asked and as done (what a run directory and a campaign row keep)."""
        out: dict[str, Any] = {"spec": self.spec.to_text(), "lockstep_reproducible": self.spec.lockstep_reproducible,
                               "events": list(self.events)}
        if self.relay is not None:
            out["relay"] = self.relay.stats.to_json()
        if self.proxy is not None:
            out["scans"] = asdict(self.proxy.stats)
        return out

    def __enter__(self) -> FaultInjector:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()



# --------------------------------------------------------------------------- what the events say


#: Guidance modes of a cycle that flies a decision of the guidance (a site chosen and steered to).
GUIDED_MODES = frozenset({"track", "locked"})


def fault_outcomes(events: list[dict[str, Any]], state_timeout_s: float = 0.5) -> dict[str, Any]:
    """What a faulted run's flight-software events say: restarts, how soon each was guided again, stale steering.

    - `restarts`: lives of the flight software after the first (a `start` record each);
    - `resume_cycles`: for each restart, the count of its cycles up to and
      including its first guided decision (a cycle in a guided mode with a
      landing target); None when it never got there;
    - `stale_steering`: cycles that commanded a non-zero bias on a state whose
      oldest part was older than `state_timeout_s` at the cycle's boundary.
    """
    lives: list[list[dict[str, Any]]] = []
    for e in events:
        if e.get("kind") == "start":
            lives.append([])
        elif e.get("kind") == "cycle" and lives:
            lives[-1].append(e)
    resume: list[int | None] = []
    for cycles in lives[1:]:
        first = next((n for n, c in enumerate(cycles, 1)
                      if c.get("mode") in GUIDED_MODES and (c.get("commands") or {}).get("landing_target_ne_m")),
                     None)
        resume.append(first)
    stale = 0
    for cycles in lives:
        for c in cycles:
            bias = (c.get("commands") or {}).get("bias_vel_ne_mps")
            age = c.get("state_age_ms")
            if bias and any(bias) and age is not None and age > state_timeout_s * 1e3:
                stale += 1
    return {"restarts": max(0, len(lives) - 1), "resume_cycles": resume, "stale_steering": stale}
