"""The flight software's MAVLink adapter: the one module of `avgs_fsw` that imports pymavlink.

MAVLink 2 and the common dialect are fixed here, by importing the generated
`pymavlink.dialects.v20.common` module directly: no `mavutil`, no MAVLINK20
environment variable, no process-wide dialect switch. The module has two layers:

- the wire: link URLs, the transports (UDP, TCP, serial through termios), a
  `MavEndpoint` that frames, signs and counts packets, and `TlogWriter`. The
  simulator's vehicle endpoint uses this layer too, so both ends share one
  implementation of the framing;
- `FswLink`: the flight software's side (system 1, component 196, an onboard
  controller) that turns the vehicle's messages into a `VehicleState` and
  the guidance commands into MAVLink messages.

Message by message, `docs/icd-mavlink.md` is the contract.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import struct
import termios
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.navfilter import PositionFilter
from avgs_fsw.core.rotation import Quat, quat_multiply, quat_normalize, quat_to_euler
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import AvgsError
from avgs_fsw.link.messages import (
    MAX_SCORES,
    AltitudeAgl,
    Attitude,
    BiasVelocity,
    CycleMarker,
    GimbalAttitude,
    GimbalPitchYaw,
    Heartbeat,
    LandedState,
    LandingTarget,
    LinkStats,
    LocalPosition,
    Scores,
    Severity,
    StatusText,
    StatusTextAssembler,
    SystemTime,
    VehicleMessage,
    camera_q_from_gimbal_q,
    split_status_text,
)
from avgs_fsw.params import param

log = logging.getLogger(__name__)

MAVLINK = mavlink2
"""The generated MAVLink 2 common-dialect module every MAVLink user of the project shares."""

# Names of the AVGS values on the wire (MAVLink names are at most 10 characters).
CYCLE_MARKER_NAME = "AVGS_CYC"
SCORES_ARRAY_NAME = "AVGS_FOM"
SCORE_NAME_PREFIX = "FOM_"

BIAS_VELOCITY_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""SET_POSITION_TARGET_LOCAL_NED type_mask of a bias velocity: only vx and vy are used (3559)."""

GIMBAL_FLAGS_EARTH_YAW = (
    mavlink2.GIMBAL_MANAGER_FLAGS_ROLL_LOCK
    | mavlink2.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
    | mavlink2.GIMBAL_MANAGER_FLAGS_YAW_LOCK
    | mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
)
GIMBAL_FLAGS_VEHICLE_YAW = (
    mavlink2.GIMBAL_MANAGER_FLAGS_ROLL_LOCK
    | mavlink2.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
    | mavlink2.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
)

DEFAULT_BAUD = 115200
_UDP_MAX = 65535
_STREAM_OUT_MAX_BYTES = 1 << 20


class LinkError(AvgsError):
    """A MAVLink link cannot be opened or used."""


class LinkUrlError(LinkError, ValueError):
    """A MAVLink link URL cannot be understood; the message names it."""


# ---------------------------------------------------------------------------
# link URLs

LinkKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

URL_FORMS = (
    "udpin:HOST:PORT (listen; 'udp:' is the same), udpout:HOST:PORT (send), "
    "tcp:HOST:PORT (connect), tcpin:HOST:PORT (listen), serial:DEVICE[:BAUD] or /dev/DEVICE[:BAUD]"
)


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed link URL: a UDP or TCP endpoint, or a serial device and its baud rate."""

    kind: LinkKind
    text: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def _bad(url: str, why: str) -> LinkUrlError:
    return LinkUrlError(f"bad MAVLink URL {url!r}: {why}; expected {URL_FORMS}")


def _host_port(url: str, rest: str, *, allow_zero: bool) -> tuple[str, int]:
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise _bad(url, "missing HOST:PORT")
    if not port_text.isdigit():
        raise _bad(url, f"port {port_text!r} is not a number")
    port = int(port_text)
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise _bad(url, f"port {port} is outside {low}..65535")
    return host, port


def _serial(url: str, rest: str) -> LinkUrl:
    device, baud_text = rest, ""
    if "," in rest and not os.path.exists(rest):
        device, _, baud_text = rest.rpartition(",")
    else:
        head, sep, tail = rest.rpartition(":")
        if sep and tail.isdigit():
            device, baud_text = head, tail
    if not device:
        raise _bad(url, "missing serial device")
    if baud_text and not baud_text.isdigit():
        raise _bad(url, f"baud rate {baud_text!r} is not a number")
    baud = int(baud_text) if baud_text else DEFAULT_BAUD
    if not hasattr(termios, f"B{baud}"):
        raise _bad(url, f"baud rate {baud} is not one the serial driver supports")
    return LinkUrl("serial", url, device=device, baud=baud)


def parse_link_url(url: str) -> LinkUrl:
    """Parse and check a link URL; LinkUrlError names the URL and what is wrong."""
    if not isinstance(url, str) or not url.strip():
        raise _bad(str(url), "empty URL")
    text = url.strip()
    scheme, sep, rest = text.partition(":")
    if sep and scheme in ("udpin", "udp", "udpout", "tcp", "tcpin"):
        listen = scheme in ("udpin", "udp", "tcpin")
        host, port = _host_port(text, rest, allow_zero=listen)
        kind: LinkKind = {"udp": "udpin"}.get(scheme, scheme)  # type: ignore[assignment]
        return LinkUrl(kind, text, host=host, port=port)
    if sep and scheme == "serial":
        return _serial(text, rest)
    if text.startswith("/") or text.upper().startswith("COM"):
        return _serial(text, text)
    raise _bad(text, f"unknown link kind {scheme!r}" if sep else "no link kind")


# ---------------------------------------------------------------------------
# transports


class _StreamOut:
    """Bytes waiting to go out on a stream (TCP, serial); whole packets are dropped when full."""

    def __init__(self, max_bytes: int = _STREAM_OUT_MAX_BYTES) -> None:
        self._queue: deque[memoryview] = deque()
        self._bytes = 0
        self._max = max_bytes

    def push(self, data: bytes) -> bool:
        if self._bytes + len(data) > self._max:
            return False
        self._queue.append(memoryview(data))
        self._bytes += len(data)
        return True

    def drain(self, write: Callable[[memoryview], int]) -> None:
        while self._queue:
            head = self._queue[0]
            try:
                n = write(head)
            except (BlockingIOError, InterruptedError):
                return
            self._bytes -= n
            if n < len(head):
                self._queue[0] = head[n:]
                return
            self._queue.popleft()

    @property
    def pending(self) -> bool:
        return bool(self._queue)


class Transport:
    """A non-blocking byte or datagram channel: what a MAVLink endpoint reads and writes."""

    url: LinkUrl
    datagrams = False
    """True when each read is one whole datagram (UDP): a packet never spans two."""

    def fileno(self) -> int:
        raise NotImplementedError

    def read(self) -> list[bytes]:
        """Everything that has arrived (datagrams or stream chunks), without waiting."""
        raise NotImplementedError

    def write(self, data: bytes) -> bool:
        """Queue or send one packet; False when it was dropped."""
        raise NotImplementedError

    def flush(self) -> None:
        """Push out what a stream still holds."""

    def wants_write(self) -> bool:
        return False

    def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None


class UdpTransport(Transport):
    """UDP: `udpout` sends to HOST:PORT; `udpin` binds HOST:PORT and answers every sender seen."""

    datagrams = True

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peers: dict[tuple[str, int], None] = {}
        self._dest: tuple[str, int] | None = None
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            if url.kind == "udpin":
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((url.host, url.port))
            else:
                self._dest = (socket.gethostbyname(url.host), url.port)
                self._sock.bind(("0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot open MAVLink link {url.text!r}: {exc}") from exc
        self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            if self._dest is None and addr not in self._peers:
                self._peers[addr] = None
                log.info("%s: peer %s:%d", self.url.text, addr[0], addr[1])
            out.append(data)

    def write(self, data: bytes) -> bool:
        targets: Iterable[tuple[str, int]] = (self._dest,) if self._dest is not None else self._peers
        sent = False
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
                sent = True
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                log.debug("%s: send to %s failed: %s", self.url.text, addr, exc)
        return sent

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Where packets go: the destination of `udpout`, the senders seen by `udpin`."""
        return [self._dest] if self._dest is not None else list(self._peers)

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    """TCP: `tcp` connects to HOST:PORT; `tcpin` listens there and serves the latest client."""

    def __init__(self, url: LinkUrl, connect_timeout_s: float = 5.0) -> None:
        self.url = url
        self._out = _StreamOut()
        self._conn: socket.socket | None = None
        self._listener: socket.socket | None = None
        try:
            if url.kind == "tcpin":
                self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listener.bind((url.host, url.port))
                self._listener.listen(1)
                self._listener.setblocking(False)
            else:
                conn = socket.create_connection((url.host, url.port), timeout=connect_timeout_s)
                self._adopt(conn)
        except OSError as exc:
            self.close()
            raise LinkError(f"cannot open MAVLink link {url.text!r}: {exc}") from exc

    def _adopt(self, conn: socket.socket) -> None:
        if self._conn is not None:
            self._conn.close()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        self._out = _StreamOut()

    def fileno(self) -> int:
        if self._conn is not None:
            return self._conn.fileno()
        if self._listener is None:
            raise LinkError(f"MAVLink link {self.url.text!r}: the connection was closed by the other end")
        return self._listener.fileno()

    def _accept(self) -> None:
        if self._listener is None:
            return
        try:
            conn, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        log.info("%s: client %s:%d", self.url.text, addr[0], addr[1])
        self._adopt(conn)

    def read(self) -> list[bytes]:
        self._accept()
        out: list[bytes] = []
        while self._conn is not None:
            try:
                data = self._conn.recv(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.warning("%s: connection lost: %s", self.url.text, exc)
                data = b""
            if not data:
                self._conn.close()
                self._conn = None
                if self._listener is None:
                    raise LinkError(f"MAVLink link {self.url.text!r}: the connection was closed by the other end")
                break
            out.append(data)
        return out

    def write(self, data: bytes) -> bool:
        if self._conn is None:
            return False
        ok = self._out.push(data)
        self.flush()
        return ok

    def flush(self) -> None:
        if self._conn is not None:
            try:
                self._out.drain(self._conn.send)
            except OSError as exc:
                log.warning("%s: write failed: %s", self.url.text, exc)

    def wants_write(self) -> bool:
        return self._out.pending

    @property
    def local_address(self) -> tuple[str, int] | None:
        sock = self._listener or self._conn
        if sock is None:
            return None
        host, port = sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        for sock in (self._conn, self._listener):
            if sock is not None:
                sock.close()
        self._conn = None
        self._listener = None


class SerialTransport(Transport):
    """A serial line (or a pseudo-terminal) in raw mode, 8N1, no flow control."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._out = _StreamOut()
        try:
            self._fd = os.open(url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"cannot open MAVLink link {url.text!r}: {exc.strerror}") from exc
        try:
            set_raw_serial(self._fd, url.baud)
        except (termios.error, OSError) as exc:
            os.close(self._fd)
            raise LinkError(f"cannot open MAVLink link {url.text!r}: not a serial line ({exc})") from exc
        self._closed = False

    def fileno(self) -> int:
        return self._fd

    def read(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            try:
                data = os.read(self._fd, _UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                if exc.errno == errno.EIO:  # the other end of a pseudo-terminal is gone
                    return out
                raise
            if not data:
                return out
            out.append(data)

    def write(self, data: bytes) -> bool:
        ok = self._out.push(data)
        self.flush()
        return ok

    def flush(self) -> None:
        try:
            self._out.drain(lambda buf: os.write(self._fd, buf))
        except OSError as exc:
            log.warning("%s: write failed: %s", self.url.text, exc)

    def wants_write(self) -> bool:
        return self._out.pending

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            os.close(self._fd)


def set_raw_serial(fd: int, baud: int) -> None:
    """Put a serial line (or pseudo-terminal) in raw 8N1 mode at `baud`, reads not blocking."""
    speed = getattr(termios, f"B{baud}")
    attrs = termios.tcgetattr(fd)
    attrs[0] = 0  # iflag: no break, parity, strip, CR/NL or XON/XOFF processing
    attrs[1] = 0  # oflag: no output processing
    attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
    attrs[3] = 0  # lflag: no echo, canonical mode, signals or extensions
    attrs[4] = speed
    attrs[5] = speed
    attrs[6][termios.VMIN] = 0
    attrs[6][termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def open_transport(url: str | LinkUrl) -> Transport:
    """Open the transport a link URL names."""
    parsed = parse_link_url(url) if isinstance(url, str) else url
    if parsed.kind in ("udpin", "udpout"):
        return UdpTransport(parsed)
    if parsed.kind in ("tcp", "tcpin"):
        return TcpTransport(parsed)
    return SerialTransport(parsed)


# ---------------------------------------------------------------------------
# telemetry log


class TlogWriter:
    """Writes a telemetry log as pymavlink and MAVProxy read it.

    Each record is an 8-byte big-endian UNIX time in microseconds followed by
    the raw packet. The two low bits of the time carry a link number (as
    MAVProxy does); times never go backwards.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        try:
            self._file = open(self.path, "wb", buffering=1 << 16)  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LinkError(f"cannot write the telemetry log {self.path!r}: {exc.strerror}") from exc
        self._last_us = 0
        self.count = 0

    def write(self, packet: bytes, t_unix_us: int, link: int = 0) -> None:
        t = max(int(t_unix_us) & ~3, self._last_us & ~3)
        self._last_us = t
        self._file.write(struct.pack(">Q", t | (link & 3)))
        self._file.write(packet)
        self.count += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------
# endpoint: framing, signing, counting


def _signing_time_10us(wall_clock: Callable[[], float]) -> int:
    """MAVLink signing time: 10 microsecond units since 2015-01-01 UTC."""
    return max(0, int((wall_clock() - 1420070400.0) * 100_000))


class _FanOut:
    """The file-like object a pymavlink sender writes packed packets to."""

    def __init__(self, sink: Callable[[bytes], None]) -> None:
        self._sink = sink

    def write(self, buf: bytes) -> None:
        self._sink(bytes(buf))


class Sender:
    """One MAVLink component's outgoing side: its ids, sequence numbers and signature."""

    def __init__(
        self,
        system_id: int,
        component_id: int,
        sink: Callable[[bytes], None],
        *,
        signing_key: bytes | None = None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.mav = mavlink2.MAVLink(_FanOut(sink), srcSystem=system_id, srcComponent=component_id)
        self._wall_clock = wall_clock
        if signing_key is not None:
            _check_key(signing_key)
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = _signing_time_10us(wall_clock)

    def send(self, msg: Any) -> None:
        if self.mav.signing.sign_outgoing:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, _signing_time_10us(self._wall_clock))
        self.mav.send(msg)


def _check_key(key: bytes) -> None:
    if not isinstance(key, (bytes, bytearray)) or len(key) != 32:
        raise LinkError("a MAVLink signing key is 32 bytes")


class _UnsignedOnly:
    """allow_unsigned_callback that admits unsigned packets but never a bad signature.

    pymavlink calls the callback for both; a bad signature bumps badsig_count
    just before the call, which is how the two are told apart.
    """

    def __init__(self) -> None:
        self._badsig = 0

    def __call__(self, mav: Any, msg_id: int) -> bool:
        if mav.signing.badsig_count != self._badsig:
            self._badsig = mav.signing.badsig_count
            return False
        return True


class MavEndpoint:
    """One link: a transport, a MAVLink 2 parser (with optional signature checks) and counters."""

    def __init__(
        self,
        url: str | LinkUrl,
        *,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
    ) -> None:
        if signing_key is not None:
            _check_key(signing_key)
        self.transport = open_transport(url)
        self.url = self.transport.url
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        if signing_key is not None:
            self.parser.signing.secret_key = signing_key
            self.parser.signing.timestamp = _signing_time_10us(time.time)
            if allow_unsigned:
                self.parser.signing.allow_unsigned_callback = _UnsignedOnly()
        self.rx_packets = 0
        self.rx_bad = 0
        self.tx_packets = 0
        self.tx_dropped = 0

    def fileno(self) -> int:
        return self.transport.fileno()

    def receive(self) -> list[Any]:
        """Parse what has arrived: valid pymavlink messages (bad packets are only counted)."""
        out: list[Any] = []
        for chunk in self.transport.read():
            msgs = self.parser.parse_buffer(chunk) or []
            if self.transport.datagrams and self.parser.buf_len() > 0:
                self._reset_parser()  # a truncated packet at the end of a datagram: never completed
                self.rx_bad += 1
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.rx_bad += 1
                    log.debug("%s: bad packet: %s", self.url.text, getattr(msg, "reason", ""))
                    continue
                self.rx_packets += 1
                out.append(msg)
        return out

    def _reset_parser(self) -> None:
        self.parser.buf = bytearray()
        self.parser.buf_index = 0
        self.parser.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def write(self, packet: bytes) -> None:
        if self.transport.write(packet):
            self.tx_packets += 1
        else:
            self.tx_dropped += 1

    def close(self) -> None:
        self.transport.close()


def wait_readable(endpoints: Sequence[MavEndpoint], timeout_s: float) -> bool:
    """Wait up to `timeout_s` for any endpoint to have input (streams also flush meanwhile)."""
    if timeout_s < 0:
        timeout_s = 0.0
    rlist = [e.fileno() for e in endpoints]
    wlist = [e.fileno() for e in endpoints if e.transport.wants_write()]
    try:
        readable, writable, _ = select.select(rlist, wlist, [], timeout_s)
    except InterruptedError:
        return False
    for e in endpoints:
        if e.transport.wants_write():
            e.transport.flush()
    return bool(readable)


def time_boot_ms(t_us: int) -> int:
    """MAVLink time_boot_ms (uint32) of a vehicle time in microseconds."""
    return (max(0, int(t_us)) // 1000) & 0xFFFFFFFF


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        return raw.decode("ascii", errors="replace")
    return str(raw)


# ---------------------------------------------------------------------------
# the flight software's link


@dataclass(frozen=True, slots=True)
class FswLinkParams:
    """Identities and rates of the flight software on the MAVLink link."""

    system_id: int = param(1, min=1, max=255, doc="MAVLink system id: the lander's (the AVGS is a component of it)")
    component_id: int = param(196, min=1, max=255, doc="MAVLink component id (196: MAV_COMP_ID_OBSTACLE_AVOIDANCE)")
    vehicle_component_id: int = param(1, min=1, max=255, doc="the autopilot's component id")
    gimbal_component_id: int = param(154, min=0, max=255, doc="the gimbal device's component id (0: any)")
    heartbeat_period_s: float = param(1.0, unit="s", min=0.1, max=10.0, doc="HEARTBEAT period, vehicle time (wall time before the vehicle is heard)")
    named_scores: bool = param(True, doc="also send each score as NAMED_VALUE_FLOAT FOM_ij for ground-station plots")


@dataclass(frozen=True, slots=True)
class FieldTime:
    """When a part of the state was last updated: vehicle time of the value and local arrival time."""

    t_us: int
    rx_s: float


@dataclass(frozen=True, slots=True)
class StateTimes:
    """Per-field update times of the assembled state, to judge staleness field by field."""

    position: FieldTime | None = None
    attitude: FieldTime | None = None
    altitude: FieldTime | None = None
    gimbal: FieldTime | None = None
    landed: FieldTime | None = None
    vehicle_heartbeat: FieldTime | None = None


@dataclass(slots=True)
class _Assembly:
    position: LocalPosition | None = None
    attitude: Attitude | None = None
    altitude: AltitudeAgl | None = None
    gimbal: GimbalAttitude | None = None
    landed: LandedState | None = None
    times: dict[str, FieldTime] = field(default_factory=dict)


class FswLink:
    """The flight software's MAVLink link to its vehicle.

    `poll` reads what has arrived (waiting at most `timeout_s`) and returns it
    as typed messages; `latest_state` assembles the newest vehicle state;
    the `send_*` methods put the guidance commands on the wire. HEARTBEATs go
    out by themselves from `poll`. `clock` is the local monotonic clock used
    for arrival times and for heartbeats before vehicle time is known.
    """

    def __init__(
        self,
        url: str,
        *,
        params: FswLinkParams | None = None,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.params = params or FswLinkParams()
        self._clock = clock
        self._endpoint = MavEndpoint(url, signing_key=signing_key, allow_unsigned=allow_unsigned)
        self._sender = Sender(
            self.params.system_id,
            self.params.component_id,
            self._endpoint.write,
            signing_key=signing_key,
            wall_clock=wall_clock,
        )
        self._mav = self._sender.mav
        self._assembly = _Assembly()
        self.position_filter: PositionFilter | None = None
        """Applied to every position fix as it arrives (the executive sets it from the guidance)."""
        self._state_cache: VehicleState | None = None
        self._state_dirty = False
        self._vehicle_t_us: int | None = None
        self._texts = StatusTextAssembler()
        self._text_id = 0
        self._rx_invalid = 0
        self._rx_ignored = 0
        self._last_hb_t_us: int | None = None
        self._last_hb_rx_s = -math.inf
        self._closed = False
        self.send_heartbeat()

    # -- receiving -----------------------------------------------------------

    def poll(self, timeout_s: float = 0.0) -> list[VehicleMessage]:
        """What has arrived, as typed messages; waits up to `timeout_s` if nothing has.

        Also pushes out what a stream link (TCP, serial) still holds to send.
        """
        if self._endpoint.transport.wants_write():
            self._endpoint.transport.flush()
        out = self._read()
        if not out and timeout_s > 0:
            deadline = self._clock() + timeout_s
            while not out:
                remaining = deadline - self._clock()
                if remaining <= 0:
                    break
                if wait_readable([self._endpoint], remaining):
                    out = self._read()
        self._maybe_heartbeat()
        return out

    def _read(self) -> list[VehicleMessage]:
        out: list[VehicleMessage] = []
        now = self._clock()
        for msg in self._endpoint.receive():
            typed = self._decode(msg, now)
            if typed is not None:
                out.append(typed)
        return out

    def _from_vehicle(self, msg: Any) -> bool:
        return bool(msg.get_srcSystem() == self.params.system_id)

    def _note_time(self, t_us: int) -> None:
        if self._vehicle_t_us is None or t_us > self._vehicle_t_us:
            self._vehicle_t_us = t_us

    def _set(self, name: str, value: Any, t_us: int, now: float) -> None:
        setattr(self._assembly, name, value)
        self._assembly.times[name] = FieldTime(t_us, now)
        self._state_dirty = True

    def _decode(self, msg: Any, now: float) -> VehicleMessage | None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.params.system_id, self.params.component_id):
            return None  # our own packets, echoed back by a router
        if kind == "HEARTBEAT":
            hb = Heartbeat(src[0], src[1], msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status)
            if src == (self.params.system_id, self.params.vehicle_component_id):
                self._assembly.times["vehicle_heartbeat"] = FieldTime(self._vehicle_t_us or 0, now)
            return hb
        if kind == "STATUSTEXT":
            text = self._texts.add(src, msg.id, msg.chunk_seq, _name(msg.text))
            return StatusText(text, Severity(min(max(msg.severity, 0), 7))) if text is not None else None
        if not self._from_vehicle(msg):
            self._rx_ignored += 1
            return None
        if kind == "LOCAL_POSITION_NED":
            if not _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                self._rx_invalid += 1
                return None
            t_us = msg.time_boot_ms * 1000
            pos, vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
            if self.position_filter is not None:
                pos = self.position_filter.update(t_us, pos, vel)
            lp = LocalPosition(t_us, pos, vel)
            self._note_time(t_us)
            self._set("position", lp, t_us, now)
            return lp
        if kind == "ATTITUDE_QUATERNION":
            q = (msg.q1, msg.q2, msg.q3, msg.q4)
            if not _finite(*q) or sum(c * c for c in q) < 1e-6:
                self._rx_invalid += 1
                return None
            t_us = msg.time_boot_ms * 1000
            rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            att = Attitude(t_us, quat_normalize(q), rates if _finite(*rates) else (0.0, 0.0, 0.0))
            self._note_time(t_us)
            self._set("attitude", att, t_us, now)
            return att
        if kind == "ALTITUDE":
            t_us = int(msg.time_usec)
            if not _finite(msg.altitude_terrain) or msg.altitude_terrain <= -1000.0:
                return None
            alt = AltitudeAgl(t_us, float(msg.altitude_terrain))
            self._note_time(t_us)
            self._set("altitude", alt, t_us, now)
            return alt
        if kind == "DISTANCE_SENSOR":
            if msg.orientation != mavlink2.MAV_SENSOR_ROTATION_PITCH_270:
                return None
            if not msg.min_distance <= msg.current_distance <= msg.max_distance:
                return None
            t_us = msg.time_boot_ms * 1000
            alt = AltitudeAgl(t_us, msg.current_distance / 100.0)
            self._note_time(t_us)
            if self._assembly.altitude is None or self._assembly.altitude.t_us < t_us:
                self._set("altitude", alt, t_us, now)
            return alt
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            if self.params.gimbal_component_id and src[1] not in (self.params.gimbal_component_id, self.params.vehicle_component_id):
                return None
            gq = tuple(msg.q)
            if len(gq) != 4 or not _finite(*gq) or sum(c * c for c in gq) < 1e-6:
                self._rx_invalid += 1
                return None
            gimbal_q: Quat = quat_normalize((gq[0], gq[1], gq[2], gq[3]))
            earth = bool(msg.flags & (mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME | mavlink2.GIMBAL_DEVICE_FLAGS_YAW_LOCK))
            if msg.flags & mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
                earth = False
            if not earth:
                if self._assembly.attitude is None:
                    return None
                _, _, yaw = quat_to_euler(self._assembly.attitude.att_q_wxyz)
                gimbal_q = quat_normalize(quat_multiply((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), gimbal_q))
            t_us = msg.time_boot_ms * 1000
            ga = GimbalAttitude(t_us, camera_q_from_gimbal_q(gimbal_q))
            self._note_time(t_us)
            self._set("gimbal", ga, t_us, now)
            return ga
        if kind == "EXTENDED_SYS_STATE":
            ls = LandedState(msg.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND)
            self._set("landed", ls, self._vehicle_t_us or 0, now)
            return ls
        if kind == "SYSTEM_TIME":
            t_us = msg.time_boot_ms * 1000
            self._note_time(t_us)
            return SystemTime(t_us, int(msg.time_unix_usec))
        self._rx_ignored += 1
        return None

    def latest_state(self) -> VehicleState | None:
        """The newest vehicle state (its time is the position's), once position and attitude are in."""
        if self._state_dirty:
            a = self._assembly
            if a.position is None or a.attitude is None:
                return None
            self._state_cache = VehicleState(
                t_us=a.position.t_us,
                pos_ned_m=a.position.pos_ned_m,
                vel_ned_mps=a.position.vel_ned_mps,
                att_q_wxyz=a.attitude.att_q_wxyz,
                alt_agl_m=a.altitude.alt_agl_m if a.altitude is not None else None,
                landed=a.landed.landed if a.landed is not None else False,
                gimbal_q_wxyz=a.gimbal.camera_q_wxyz if a.gimbal is not None else None,
            )
            self._state_dirty = False
        return self._state_cache

    def state_times(self) -> StateTimes:
        """Vehicle and arrival times of each part of the state (None: never received)."""
        t = self._assembly.times
        return StateTimes(
            position=t.get("position"),
            attitude=t.get("attitude"),
            altitude=t.get("altitude"),
            gimbal=t.get("gimbal"),
            landed=t.get("landed"),
            vehicle_heartbeat=t.get("vehicle_heartbeat"),
        )

    @property
    def vehicle_time_us(self) -> int | None:
        """The newest vehicle time any vehicle message carried."""
        return self._vehicle_t_us

    @property
    def stats(self) -> LinkStats:
        e = self._endpoint
        return LinkStats(
            rx_packets=e.rx_packets,
            rx_bad=e.rx_bad,
            rx_invalid=self._rx_invalid,
            tx_packets=e.tx_packets,
            tx_dropped=e.tx_dropped,
            extra={"rx_ignored": self._rx_ignored},
        )

    @property
    def transport(self) -> Transport:
        return self._endpoint.transport

    # -- sending -------------------------------------------------------------

    def _maybe_heartbeat(self) -> None:
        period_s = self.params.heartbeat_period_s
        vt = self._vehicle_t_us
        due_vehicle = vt is not None and (self._last_hb_t_us is None or vt - self._last_hb_t_us >= period_s * 1e6)
        due_wall = self._clock() - self._last_hb_rx_s >= period_s
        if due_vehicle or due_wall:
            self.send_heartbeat()

    def send_heartbeat(self) -> None:
        """HEARTBEAT as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot)."""
        self._sender.send(
            self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )
        self._last_hb_t_us = self._vehicle_t_us
        self._last_hb_rx_s = self._clock()

    def send(self, message: BiasVelocity | LandingTarget | GimbalPitchYaw | StatusText | Scores | CycleMarker) -> None:
        """Send any of the command types (dispatch on the type)."""
        if isinstance(message, BiasVelocity):
            self.send_bias_velocity(message)
        elif isinstance(message, LandingTarget):
            self.send_landing_target(message)
        elif isinstance(message, GimbalPitchYaw):
            self.send_gimbal_pitch_yaw(message)
        elif isinstance(message, StatusText):
            self.send_status_text(message.text, message.severity)
        elif isinstance(message, Scores):
            self.send_scores(message)
        elif isinstance(message, CycleMarker):
            self.send_cycle_marker(message)
        else:
            raise TypeError(f"cannot send {type(message).__name__} over MAVLink")

    def send_bias_velocity(self, cmd: BiasVelocity) -> None:
        """SET_POSITION_TARGET_LOCAL_NED carrying the horizontal bias (vx, vy only)."""
        vn, ve = cmd.vel_ne_mps
        if not _finite(vn, ve):
            raise ValueError(f"bias velocity must be finite, got {cmd.vel_ne_mps}")
        self._sender.send(
            self._mav.set_position_target_local_ned_encode(
                time_boot_ms(cmd.t_us),
                self.params.system_id,
                self.params.vehicle_component_id,
                mavlink2.MAV_FRAME_LOCAL_NED,
                BIAS_VELOCITY_TYPE_MASK,
                0.0, 0.0, 0.0,
                vn, ve, 0.0,
                0.0, 0.0, 0.0,
                0.0, 0.0,
            )
        )

    def send_landing_target(self, target: LandingTarget) -> None:
        """LANDING_TARGET with position_valid=1 and x, y, z in MAV_FRAME_LOCAL_NED."""
        x, y, z = target.pos_ned_m
        if not _finite(x, y, z):
            raise ValueError(f"landing target must be finite, got {target.pos_ned_m}")
        distance = 0.0
        state = self.latest_state()
        if state is not None:
            px, py, pz = state.pos_ned_m
            distance = math.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2)
        self._sender.send(
            self._mav.landing_target_encode(
                max(0, int(target.t_us)),
                target.target_num,
                mavlink2.MAV_FRAME_LOCAL_NED,
                0.0, 0.0, distance, 0.0, 0.0,
                x, y, z,
                (1.0, 0.0, 0.0, 0.0),
                mavlink2.LANDING_TARGET_TYPE_VISION_OTHER,
                1,
            )
        )

    def send_gimbal_pitch_yaw(self, cmd: GimbalPitchYaw) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW to the gimbal manager (the autopilot)."""
        if not _finite(cmd.pitch_rad, cmd.yaw_rad):
            raise ValueError(f"gimbal pitch and yaw must be finite, got {cmd.pitch_rad}, {cmd.yaw_rad}")
        nan = float("nan")
        self._sender.send(
            self._mav.gimbal_manager_set_pitchyaw_encode(
                self.params.system_id,
                self.params.vehicle_component_id,
                GIMBAL_FLAGS_EARTH_YAW if cmd.yaw_in_earth_frame else GIMBAL_FLAGS_VEHICLE_YAW,
                self.params.gimbal_component_id,
                cmd.pitch_rad,
                cmd.yaw_rad,
                nan if cmd.pitch_rate_radps is None else cmd.pitch_rate_radps,
                nan if cmd.yaw_rate_radps is None else cmd.yaw_rate_radps,
            )
        )

    def send_status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        """STATUSTEXT; a text over 50 characters goes out in chunks sharing one id."""
        chunks = split_status_text(text)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
        for seq, chunk in enumerate(chunks):
            self._sender.send(self._mav.statustext_encode(int(severity), chunk.encode("ascii"), text_id, seq))

    def send_scores(self, scores: Scores) -> None:
        """DEBUG_FLOAT_ARRAY "AVGS_FOM" (and NAMED_VALUE_FLOAT FOM_ij when enabled)."""
        rows, cols = scores.grid
        nan = float("nan")
        crow, ccol = (float(scores.choice[0]), float(scores.choice[1])) if scores.choice is not None else (nan, nan)
        data = [float(rows), float(cols), crow, ccol, *(float(v) for v in scores.fom)]
        data += [0.0] * (4 + MAX_SCORES - len(data))
        self._sender.send(
            self._mav.debug_float_array_encode(
                max(0, int(scores.t_us)), SCORES_ARRAY_NAME.encode(), scores.cycle & 0xFFFF, data
            )
        )
        if self.params.named_scores and rows <= 10 and cols <= 10:
            ms = time_boot_ms(scores.t_us)
            for i in range(rows):
                for j in range(cols):
                    name = f"{SCORE_NAME_PREFIX}{i}{j}".encode()
                    self._sender.send(self._mav.named_value_float_encode(ms, name, float(scores.fom[i * cols + j])))

    def send_cycle_marker(self, marker: CycleMarker) -> None:
        """NAMED_VALUE_INT "AVGS_CYC": the last message of the answer to one cycle."""
        self._sender.send(
            self._mav.named_value_int_encode(time_boot_ms(marker.t_us), CYCLE_MARKER_NAME.encode(), int(marker.cycle))
        )
        self._endpoint.transport.flush()

    # -- life ----------------------------------------------------------------

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._endpoint.transport.flush()
            self._endpoint.close()

    def __enter__(self) -> FswLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
