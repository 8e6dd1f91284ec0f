"""The flight software's MAVLink adapter: the one module of `avgs_fsw` that speaks MAVLink to the vehicle.

MAVLink 2 and the common dialect are fixed here, by importing the generated
`pymavlink.dialects.v20.common` module directly: no `mavutil`, no MAVLINK20
environment variable, no process-wide dialect switch. The module has two layers:

- the wire: link URLs, the transports (UDP, TCP, serial through termios), a
  `MavEndpoint` that frames, signs (`avgs_fsw.link.signing`) and counts
  packets, and `TlogWriter`. The simulator's vehicle endpoint uses this layer
  too, so both ends share one implementation of the framing;
- `FswLink`: the flight software's side (system 1, component 196, an onboard
  controller) that turns the vehicle's messages into a `VehicleState` and
  the guidance commands into MAVLink messages, announces the guidance mode in
  its HEARTBEAT, and answers ground stations' requests to its component
  (the PARAM protocol over the guidance's parameters, commands, ping, FTP:
  `avgs_fsw.link.services`).

The network is not trusted. A `udpout` link reads only its destination's
datagrams; a `udpin` link answers only peers that sent a valid HEARTBEAT
(capped in number, forgotten after a silence); a `tcpin` link keeps its
client. `FswLink` checks every field of every message before it reaches the
state (identity, range, enumeration, vehicle time, plausibility) and counts
what it refuses by reason (`integrity()`).

Message by message, `docs/icd-mavlink.md` is the contract.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import math
import os
import select
import socket
import struct
import termios
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.navfilter import PositionFilter
from avgs_fsw.core.rotation import Quat, quat_multiply, quat_normalize, quat_to_euler
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.link import LinkError as LinkError  # the link's error family, re-exported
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
from avgs_fsw.link.modes import AvgsMode, avgs_heartbeat_status
from avgs_fsw.link.param_table import ParamTable, SetRefusal
from avgs_fsw.link.services import (
    COMMAND_KINDS,
    PARAM_KINDS,
    Command,
    ParamService,
    TextLimiter,
    answer_ping,
    command_of,
    is_ftp_request,
    is_ping_request,
    refuse_ftp,
    requested_message_id,
    send_ack,
    send_autopilot_version,
)
from avgs_fsw.link.signing import (
    SigningError,
    SigningState,
    check_key,
    is_signed,
    signing_time_10us,
)
from avgs_fsw.params import param

log = logging.getLogger(__name__)

MAVLINK = mavlink2
"""The generated MAVLink 2 common-dialect module every MAVLink user of the project shares."""

# Names of the AVGS values on the wire (MAVLink names are at most 10 characters).
CYCLE_MARKER_NAME = "AVGS_CYC"
REFUSED_COUNT_NAME = "AVGS_RFSD"
"""NAMED_VALUE_INT: how many inbound packets the flight software has refused so far."""
LINK_LOSS_NAME = "AVGS_LOSS"
"""NAMED_VALUE_FLOAT of the flight software, each cycle: the vehicle's packets lost on the link (a fraction)."""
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
BIAS_DECAY_TYPE_MASK = BIAS_VELOCITY_TYPE_MASK & ~(mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                                                   | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE)
"""The type_mask of a bias with its decay: vx, vy and the feed-forward afx, afy (3367)."""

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
UDP_READ_MAX = 4096
"""Datagrams one read takes from a UDP socket: under a flood the work of a poll stays bounded."""
_UDP_MAX = 65535
_STREAM_OUT_MAX_BYTES = 1 << 20

# What a vehicle message may carry (beyond these it is refused as out of range).
MAX_POSITION_M = 1.0e6
MAX_SPEED_MPS = 2000.0
MIN_ALT_M = -1000.0
MAX_ALT_M = 1.0e5
QUAT_NORM_TOLERANCE = 0.1
MAX_VEHICLE_TIME_US = 0xFFFFFFFF * 1000
"""The newest vehicle time a message may carry: what time_boot_ms (uint32 milliseconds) can say."""

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
_UINT64_MAX = (1 << 64) - 1
_MAX_FOREIGN_SENDERS = 64
_SIGNING_MISMATCH_PACKETS = 5
_SIGNING_MISMATCH_S = 2.0

Address = tuple[str, int]


def _enum_values(name: str) -> frozenset[int]:
    """The values of a MAVLink enumeration of the common dialect (without its ENUM_END marker)."""
    return frozenset(v for v, e in mavlink2.enums[name].items() if not e.name.endswith("_ENUM_END"))


LANDED_STATES = _enum_values("MAV_LANDED_STATE")
VTOL_STATES = _enum_values("MAV_VTOL_STATE")
SENSOR_ORIENTATIONS = _enum_values("MAV_SENSOR_ORIENTATION")


def clamp_int32(value: int) -> int:
    """The nearest value a MAVLink int32_t field can carry."""
    return min(max(int(value), INT32_MIN), INT32_MAX)


def _uint64(value: int) -> int:
    return min(max(int(value), 0), _UINT64_MAX)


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
    peers_refused = 0
    """Peers turned away: beyond the cap of a `udpin` link, a second client of a `tcpin` link."""

    def fileno(self) -> int:
        raise NotImplementedError

    def read(self) -> list[bytes]:
        """Everything that has arrived (datagrams or stream chunks), without waiting."""
        raise NotImplementedError

    def read_from(self) -> list[tuple[bytes, Address | None]]:
        """What `read` gives, each with the address it came from (None on a stream)."""
        return [(data, None) for data in self.read()]

    def admit(self, addr: Address) -> bool:
        """Make `addr` a destination (it sent a valid HEARTBEAT); False if it is turned away."""
        return True

    def touch(self, addr: Address) -> None:
        """`addr` sent a valid packet: an admitted peer stays admitted."""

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
    """UDP: `udpout` sends to HOST:PORT and reads only its replies; `udpin` binds HOST:PORT and answers admitted peers.

    A `udpout` socket is bound to 127.0.0.1 when the destination is on the
    loopback (else to every interface) and connected to the destination, so
    the kernel hands it only the destination's datagrams. A `udpin` link
    reads every sender but sends only to the peers admitted by `admit` (the
    endpoint admits a sender once it has sent a valid HEARTBEAT): at most
    `max_peers` of them, each forgotten after `peer_timeout_s` (local clock)
    without a valid packet.
    """

    datagrams = True

    def __init__(
        self,
        url: LinkUrl,
        *,
        peer_timeout_s: float = 10.0,
        max_peers: int = 8,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url
        self._clock = clock
        self._peer_timeout_s = float(peer_timeout_s)
        self._max_peers = int(max_peers)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peers: dict[Address, float] = {}
        self._turned_away: OrderedDict[Address, None] = OrderedDict()
        self._dest: Address | None = None
        self.peers_refused = 0
        self.foreign_datagrams = 0
        """Datagrams a `udpout` socket read from somewhere other than its destination (dropped)."""
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            if url.kind == "udpin":
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((url.host, url.port))
            else:
                self._dest = (socket.gethostbyname(url.host), url.port)
                loopback = ipaddress.ip_address(self._dest[0]).is_loopback
                self._sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))
                self._sock.connect(self._dest)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot open MAVLink link {url.text!r}: {exc}") from exc
        self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> list[bytes]:
        return [data for data, _ in self.read_from()]

    def read_from(self) -> list[tuple[bytes, Address | None]]:
        out: list[tuple[bytes, Address | None]] = []
        while len(out) < UDP_READ_MAX:  # under a flood, the rest waits in the socket for the next poll
            try:
                data, addr = self._sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            source = (str(addr[0]), int(addr[1]))
            if self._dest is not None and source != self._dest:
                self.foreign_datagrams += 1  # queued before connect(): not the destination's
                continue
            out.append((data, source))
        return out

    def _expire(self, now: float) -> None:
        for addr, last_s in list(self._peers.items()):
            if now - last_s > self._peer_timeout_s:
                del self._peers[addr]
                log.info("%s: peer %s:%d silent for %.0f s: dropped", self.url.text, addr[0], addr[1], now - last_s)

    def admit(self, addr: Address) -> bool:
        if self._dest is not None:
            return addr == self._dest
        now = self._clock()
        self._expire(now)
        if addr in self._peers:
            self._peers[addr] = now
            return True
        if len(self._peers) >= self._max_peers:
            if addr not in self._turned_away:
                self.peers_refused += 1
                self._turned_away[addr] = None
                if len(self._turned_away) > 256:
                    self._turned_away.popitem(last=False)
                log.warning("%s: peer %s:%d turned away: %d peers already", self.url.text, addr[0], addr[1],
                            len(self._peers))
            return False
        self._peers[addr] = now
        self._turned_away.pop(addr, None)
        log.info("%s: peer %s:%d", self.url.text, addr[0], addr[1])
        return True

    def touch(self, addr: Address) -> None:
        if addr in self._peers:
            self._peers[addr] = self._clock()

    def write(self, data: bytes) -> bool:
        if self._dest is not None:
            try:
                self._sock.send(data)
                return True
            except (BlockingIOError, InterruptedError):
                return False
            except OSError as exc:
                log.debug("%s: send failed: %s", self.url.text, exc)
                return False
        self._expire(self._clock())
        sent = False
        for addr in self._peers:
            try:
                self._sock.sendto(data, addr)
                sent = True
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                log.debug("%s: send to %s failed: %s", self.url.text, addr, exc)
        return sent

    @property
    def peers(self) -> list[Address]:
        """Where packets go: the destination of `udpout`, the admitted peers of `udpin`."""
        if self._dest is not None:
            return [self._dest]
        self._expire(self._clock())
        return list(self._peers)

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    """TCP: `tcp` connects to HOST:PORT; `tcpin` listens there and serves one client while it stays connected.

    A second client of a `tcpin` link is closed at once and counted
    (`peers_refused`); the next one is served once the first has gone.
    """

    def __init__(self, url: LinkUrl, connect_timeout_s: float = 5.0) -> None:
        self.url = url
        self._out = _StreamOut()
        self._conn: socket.socket | None = None
        self._listener: socket.socket | None = None
        self.peers_refused = 0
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
        while self._listener is not None:
            try:
                conn, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("%s: accept failed: %s", self.url.text, exc)
                return
            if self._conn is not None:
                self.peers_refused += 1
                log.warning("%s: client %s:%d refused: serving another", self.url.text, addr[0], addr[1])
                conn.close()
                continue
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
        if self._conn is None:
            self._accept()  # the client has gone: one waiting is served now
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



def open_transport(
    url: str | LinkUrl,
    *,
    peer_timeout_s: float = 10.0,
    max_peers: int = 8,
    clock: Callable[[], float] = time.monotonic,
) -> Transport:
    """Open the transport a link URL names (the peer limits apply to `udpin`)."""
    parsed = parse_link_url(url) if isinstance(url, str) else url
    if parsed.kind in ("udpin", "udpout"):
        return UdpTransport(parsed, peer_timeout_s=peer_timeout_s, max_peers=max_peers, clock=clock)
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

    def __init__(self, path: str | os.PathLike[str], *, flush_period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = os.fspath(path)
        try:
            self._file = open(self.path, "wb", buffering=1 << 16)  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LinkError(f"cannot write the telemetry log {self.path!r}: {exc.strerror}") from exc
        self._last_us = 0
        self.count = 0
        self._clock = clock
        self._flush_period_s = flush_period_s
        self._flushed_s = clock()

    def write(self, packet: bytes, t_unix_us: int, link: int = 0) -> None:
        """One record; what is buffered reaches the file at least every `flush_period_s` (a kill loses at most that)."""
        t = max(int(t_unix_us) & ~3, self._last_us & ~3)
        self._last_us = t
        self._file.write(struct.pack(">Q", t | (link & 3)))
        self._file.write(packet)
        self.count += 1
        now = self._clock()
        if now - self._flushed_s >= self._flush_period_s:
            self._file.flush()
            self._flushed_s = now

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
    return signing_time_10us(wall_clock())


class _FanOut:
    """The file-like object a pymavlink sender writes packed packets to."""

    def __init__(self, sink: Callable[[bytes], None]) -> None:
        self._sink = sink

    def write(self, buf: bytes) -> None:
        self._sink(bytes(buf))


class Sender:
    """One MAVLink component's outgoing side: its ids, sequence numbers and signature.

    With `signer` (an endpoint's `SigningState`) every packet is signed with
    its key and the endpoint's next timestamp, so the components sharing an
    endpoint share one timestamp that never goes back, across restarts too.
    `signing_key` alone signs with a timestamp from `wall_clock`.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        sink: Callable[[bytes], None],
        *,
        signing_key: bytes | None = None,
        wall_clock: Callable[[], float] = time.time,
        signer: SigningState | None = None,
    ) -> None:
        self.mav = mavlink2.MAVLink(_FanOut(sink), srcSystem=system_id, srcComponent=component_id)
        self._wall_clock = wall_clock
        self._signer = signer
        key = signer.key if signer is not None else signing_key
        if key is not None:
            self.mav.signing.secret_key = check_key(key)
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = _signing_time_10us(wall_clock)

    def send(self, msg: Any) -> None:
        if self._signer is not None:
            self.mav.signing.timestamp = self._signer.next_timestamp()
        elif self.mav.signing.sign_outgoing:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, _signing_time_10us(self._wall_clock))
        self.mav.send(msg)


def _check_key(key: bytes) -> None:
    check_key(key)


class SequenceGaps:
    """Link quality from MAVLink sequence numbers: packets received and lost, per sending component.

    Each component numbers its packets 0..255 on a link; a jump of n > 1 is
    n - 1 packets lost on the way. A number at most `_SEQ_REORDER_WINDOW`
    behind the last is a late (reordered) or duplicated packet: counted as
    such, not as a gap. Only the other end's components are counted (a
    ground station's packets passed on by the vehicle have their own path).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, resync_s: float = 1.0) -> None:
        self._last: dict[tuple[int, int], tuple[int, float]] = {}
        self._clock = clock
        self.resync_s = resync_s
        self.received = 0
        self.lost = 0
        self.late = 0
        self.silences = 0

    def note(self, source: tuple[int, int], seq: int) -> None:
        """One packet of `source` numbered `seq`.

        After a silence of more than `resync_s` (local clock) the numbering is
        taken up again without counting a gap: a sender that restarted numbers
        from 0, and a gap over a long outage is ambiguous modulo 256 (the
        silence is counted instead).
        """
        self.received += 1
        now = self._clock()
        prev = self._last.get(source)
        if prev is None or now - prev[1] > self.resync_s:
            if prev is not None:
                self.silences += 1
            self._last[source] = (seq, now)
            return
        last = prev[0]
        step = (seq - last) & 0xFF
        if step == 0 or step > 256 - _SEQ_REORDER_WINDOW:
            self.late += 1  # a duplicate, or one that an earlier-numbered packet overtook
            self._last[source] = (last, now)
            return
        self.lost += step - 1
        self._last[source] = (seq, now)

    @property
    def loss_fraction(self) -> float | None:
        """Lost over lost + received (None before two packets)."""
        total = self.lost + self.received
        return self.lost / total if total > 1 else None

    def to_json(self) -> dict[str, Any]:
        return {"received": self.received, "lost": self.lost, "late": self.late, "silences": self.silences,
                "loss_fraction": self.loss_fraction}


_SEQ_REORDER_WINDOW = 32


SIGNING_REASONS = ("unsigned", "bad_signature", "replayed")
"""Why a keyed endpoint refuses a packet."""


class MavEndpoint:
    """One link: a transport, a MAVLink 2 parser, signature checks and counters.

    With a key every packet must be signed with it (or may be unsigned when
    `allow_unsigned`), with a timestamp newer than the newest accepted on its
    stream, also in a previous run (`SigningState`, file named by
    `signing_role`). What is refused is counted by reason in `refused`
    (`bad_frame`, `decode_error`, `unsigned`, `bad_signature`, `replayed`).

    `peer` (set by the owner) says which sources are the other end: a
    `udpin` link admits an address once a valid HEARTBEAT from the peer came
    from it, and `check_signing` raises when the peer's packets are all
    refused for their signature (the two ends do not share a key).
    """

    def __init__(
        self,
        url: str | LinkUrl,
        *,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        signing_role: str = "link",
        peer_timeout_s: float = 10.0,
        max_peers: int = 8,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        key = check_key(signing_key) if signing_key is not None else None
        self._clock = clock
        self.signing: SigningState | None = (
            SigningState(key, signing_role, clock=clock, wall_clock=wall_clock) if key is not None else None
        )
        self.allow_unsigned = bool(allow_unsigned)
        self.transport = open_transport(url, peer_timeout_s=peer_timeout_s, max_peers=max_peers, clock=clock)
        self.url = self.transport.url
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.refused: Counter[str] = Counter()
        self.rx_packets = 0
        self.tx_packets = 0
        self.tx_dropped = 0
        self.peer: Callable[[int, int], bool] | None = None
        self.sequence = SequenceGaps(clock)
        """Sequence gaps of the peer's packets (`peer` set): the link's quality as this end sees it."""
        self._peer_accepted = False
        self._mismatch: Counter[str] = Counter()
        self._mismatch_first_s: float | None = None
        self._mismatch_last_s = 0.0
        self._closed = False

    @property
    def rx_bad(self) -> int:
        """Packets refused by framing, checksum or signature."""
        return sum(self.refused.values())

    @property
    def signed(self) -> bool:
        return self.signing is not None

    @property
    def peer_heard(self) -> bool:
        """True once a packet of the peer was accepted."""
        return self._peer_accepted

    def fileno(self) -> int:
        return self.transport.fileno()

    def _is_peer(self, msg: Any) -> bool:
        return self.peer is None or bool(self.peer(msg.get_srcSystem(), msg.get_srcComponent()))

    def _refuse(self, reason: str, msg: Any | None = None) -> None:
        self.refused[reason] += 1
        if reason in ("unsigned", "bad_signature") and msg is not None and not self._peer_accepted and self._is_peer(msg):
            now = self._clock()
            self._mismatch[reason] += 1
            if self._mismatch_first_s is None:
                self._mismatch_first_s = now
            self._mismatch_last_s = now

    def _signature_refusal(self, msg: Any) -> str | None:
        if self.signing is None:
            return None
        buf = msg.get_msgbuf()
        if not is_signed(buf):
            return None if self.allow_unsigned else "unsigned"
        return self.signing.verify(buf, msg.get_srcSystem(), msg.get_srcComponent())

    def receive(self) -> list[Any]:
        """Parse what has arrived: the accepted pymavlink messages (refused packets are only counted)."""
        out: list[Any] = []
        for chunk, addr in self.transport.read_from():
            try:
                msgs = self.parser.parse_buffer(chunk) or []
            except Exception as exc:  # noqa: BLE001 - whatever hostile bytes make the parser throw
                log.debug("%s: the parser failed: %s", self.url.text, exc)
                self._reset_parser()
                self.refused["decode_error"] += 1
                continue
            if self.transport.datagrams and self.parser.buf_len() > 0:
                self._reset_parser()  # a truncated packet at the end of a datagram: never completed
                self.refused["bad_frame"] += 1
            heartbeat = accepted = False
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.refused["bad_frame"] += 1
                    log.debug("%s: bad packet: %s", self.url.text, getattr(msg, "reason", ""))
                    continue
                reason = self._signature_refusal(msg)
                if reason is not None:
                    self._refuse(reason, msg)
                    log.debug("%s: packet refused (%s) from %d/%d", self.url.text, reason,
                              msg.get_srcSystem(), msg.get_srcComponent())
                    continue
                self.rx_packets += 1
                accepted = True
                if self._is_peer(msg):
                    self._peer_accepted = True
                    if self.peer is not None:
                        self.sequence.note((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())
                    heartbeat = heartbeat or msg.get_type() == "HEARTBEAT"
                out.append(msg)
            if addr is not None:
                if heartbeat:
                    self.transport.admit(addr)
                elif accepted:
                    self.transport.touch(addr)
        if self.signing is not None:
            self.signing.maybe_save()
        return out

    def check_signing(self, peer_name: str) -> None:
        """Raise SigningError when nothing of the peer was accepted but its packets keep failing their signature.

        The rule: a key is set, not one packet of the peer has been accepted
        since the link opened, and more than 5 of its packets, or packets over
        2 s (local clock), were refused as unsigned or wrongly signed. Once
        the peer has been heard, refusals are only counted.
        """
        if self.signing is None or self._peer_accepted or self._mismatch_first_s is None:
            return
        n = sum(self._mismatch.values())
        if n <= _SIGNING_MISMATCH_PACKETS and self._mismatch_last_s - self._mismatch_first_s < _SIGNING_MISMATCH_S:
            return
        if self._mismatch["unsigned"] >= self._mismatch["bad_signature"]:
            what = "unsigned (signing key on this side only?)"
        else:
            what = "signed with another key"
        raise SigningError(f"MAVLink signing: {peer_name}'s packets are {what} ({n} refused on {self.url.text})")

    def authenticated(self, msg: Any) -> bool:
        """True when an accepted message was signed with this endpoint's key."""
        return self.signing is not None and is_signed(msg.get_msgbuf())

    def _reset_parser(self) -> None:
        self.parser.buf = bytearray()
        self.parser.buf_index = 0
        self.parser.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def write(self, packet: bytes) -> None:
        """Send a packet as it is (one of this endpoint's senders made it)."""
        if self.transport.write(packet):
            self.tx_packets += 1
        else:
            self.tx_dropped += 1

    def forward(self, packet: bytes, *, authentic: bool) -> bytes:
        """Send a packet that came from elsewhere; what went out.

        On a keyed endpoint an authentic packet (made here, or vouched for by
        the link it came in on) is signed again with this endpoint's key and
        timestamp; anything else goes out as it came.
        """
        if self.signing is not None and authentic:
            signed = self.signing.sign(packet)
            if signed is not None:
                packet = signed
        self.write(packet)
        return packet

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.transport.close()
        if self.signing is not None:
            self.signing.close()


def wait_readable(endpoints: Sequence[MavEndpoint], timeout_s: float, wake_fds: Sequence[int] = ()) -> bool:
    """Wait up to `timeout_s` for any endpoint, or any of `wake_fds`, to have input (streams also flush meanwhile)."""
    if timeout_s < 0:
        timeout_s = 0.0
    rlist = [e.fileno() for e in endpoints] + [fd for fd in wake_fds if fd >= 0]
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


def _quat_norm(q: Sequence[float]) -> float:
    return math.sqrt(sum(c * c for c in q))


# ---------------------------------------------------------------------------
# the flight software's link


@dataclass(frozen=True, slots=True)
class FswLinkParams:
    """Identities, rates and the inbound checks of the flight software on the MAVLink link."""

    system_id: int = param(1, min=1, max=255, doc="MAVLink system id: the lander's (the AVGS is a component of it)")
    component_id: int = param(196, min=1, max=255, doc="MAVLink component id (196: MAV_COMP_ID_OBSTACLE_AVOIDANCE)")
    vehicle_component_id: int = param(1, min=1, max=255, doc="the autopilot's component id")
    gimbal_component_id: int = param(154, min=0, max=255, doc="the gimbal device's component id (0: any component of the vehicle)")
    heartbeat_period_s: float = param(1.0, unit="s", min=0.1, max=10.0, doc="HEARTBEAT period, vehicle time (wall time before the vehicle is heard)")
    named_scores: bool = param(True, doc="also send each score as NAMED_VALUE_FLOAT FOM_ij for ground-station plots")
    max_time_jump_s: float = param(30.0, unit="s", min=0.1, max=3600.0, doc="a vehicle message more than this ahead of (or behind) the newest vehicle time is refused")
    resync_s: float = param(3.0, unit="s", min=0.1, max=60.0, doc="local time of vehicle messages all refused for their (consistent) time before the link takes their clock (a vehicle reboot)")
    landed_max_alt_m: float = param(10.0, unit="m", min=0.0, max=1000.0, doc="ON_GROUND is refused while the altitude above ground is higher")
    landed_max_vz_mps: float = param(5.0, unit="m/s", min=0.0, max=100.0, doc="ON_GROUND is refused while the vertical speed is higher")
    peer_timeout_s: float = param(10.0, unit="s", min=0.5, max=3600.0, doc="a udpin peer silent this long (local clock) gets nothing more until its next HEARTBEAT")
    max_peers: int = param(8, min=1, max=1024, doc="most udpin peers served at once")
    gcs_param_set: bool = param(False, doc="honour PARAM_SET in packets not signed with the link's key (off: on an unsigned link no ground station can change a parameter)")


AVGS_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
"""AUTOPILOT_VERSION capabilities of the AVGS component: MAVLink 2, bytewise integer parameters, COMMAND_INT."""

_REQUEST_KINDS = PARAM_KINDS | COMMAND_KINDS | {"PING", "FILE_TRANSFER_PROTOCOL"}
"""What the flight software answers when it is addressed to its component (the rest is ignored)."""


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


@dataclass(slots=True)
class _TimeRefusals:
    """Vehicle messages refused for their time since the last accepted one: a candidate clock to take."""

    start_s: float
    lo_us: int
    hi_us: int
    count: int = 1


_STATE_KINDS = frozenset({
    "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ALTITUDE", "DISTANCE_SENSOR",
    "GIMBAL_DEVICE_ATTITUDE_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME",
})
"""The vehicle's messages that reach the state: only from the vehicle's own identity."""

_VALUE_REASONS = frozenset({"range", "enum", "implausible"})
_RESYNC_MIN_MESSAGES = 3
_PLAUSIBILITY_WINDOW_US = 2_000_000
"""Altitude and vertical speed older than this (vehicle time) do not judge a landed state."""


class FswLink:
    """The flight software's MAVLink link to its vehicle.

    `poll` reads what has arrived (waiting at most `timeout_s`) and returns it
    as typed messages; `latest_state` assembles the newest vehicle state;
    the `send_*` methods put the guidance commands on the wire. HEARTBEATs go
    out by themselves from `poll`. `clock` is the local monotonic clock used
    for arrival times and for heartbeats before vehicle time is known.

    Nothing reaches the state unchecked: the vehicle's state messages only
    from the vehicle's identity (the gimbal's attitude also from the gimbal),
    finite and in range, with known enumerations, a vehicle time that does not
    go back for its kind nor jump more than `max_time_jump_s` from the newest,
    and a landed state the recent altitude and vertical speed agree with. A
    vehicle whose clock really restarted is followed after `resync_s`.
    `integrity()` counts what was refused, by reason.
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
        signing_role: str = "fsw",
    ) -> None:
        self.params = p = params or FswLinkParams()
        self._clock = clock
        self._endpoint = MavEndpoint(
            url,
            signing_key=signing_key,
            allow_unsigned=allow_unsigned,
            signing_role=signing_role,
            peer_timeout_s=p.peer_timeout_s,
            max_peers=p.max_peers,
            clock=clock,
            wall_clock=wall_clock,
        )
        self._endpoint.peer = self._is_vehicle
        self._sender = Sender(p.system_id, p.component_id, self._endpoint.write, signer=self._endpoint.signing)
        self._mav = self._sender.mav
        self._assembly = _Assembly()
        self.position_filter: PositionFilter | None = None
        """Applied to every position fix as it arrives (the executive sets it from the guidance)."""
        self.position_repeats = 0
        self._altitude_msg_t_us: int | None = None
        """Positions that came again with the time of the current one (a vehicle awaiting an answer re-sends)."""
        self.want_every_state = False
        """Ask the vehicle, with each heartbeat, for the state set at every slot rather than at the cycle
        boundaries only (a navigation filter needs every fix)."""
        self._state_cache: VehicleState | None = None
        self._state_dirty = False
        self._vehicle_t_us: int | None = None
        self._kind_t_us: dict[str, int] = {}
        self._time_refusals: _TimeRefusals | None = None
        self._texts = StatusTextAssembler()
        self._text_id = 0
        self._rx_invalid = 0
        self._rx_ignored = 0
        self._refused: Counter[str] = Counter()
        self._foreign: OrderedDict[tuple[int, int], int] = OrderedDict()
        self._foreign_overflow = 0
        self._last_hb_t_us: int | None = None
        self._last_hb_rx_s = -math.inf
        self._mode = AvgsMode.UNKNOWN
        self._powered_off = False
        self._vehicle_powered_off = False
        self._param_service: ParamService | None = None
        self._refusal_texts = TextLimiter(1.0, clock)
        self._served: Counter[str] = Counter()
        self._closed = False
        self.send_heartbeat()

    # -- receiving -----------------------------------------------------------

    def poll(self, timeout_s: float = 0.0) -> list[VehicleMessage]:
        """What has arrived, as typed messages; waits up to `timeout_s` if nothing has.

        Also pushes out what a stream link (TCP, serial) still holds to send.
        SigningError when the vehicle's packets fail their signature from the
        start (the two ends do not share the key).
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
            try:
                typed = self._decode(msg, now)
            except Exception as exc:  # noqa: BLE001 - one message must never end the flight
                self._refuse("decode_error", msg)
                log.warning("%s from %d/%d could not be decoded: %s", msg.get_type(), msg.get_srcSystem(),
                            msg.get_srcComponent(), exc)
                continue
            if typed is not None:
                out.append(typed)
        self._endpoint.check_signing("the vehicle")
        return out

    def _is_vehicle(self, system_id: int, component_id: int) -> bool:
        """The vehicle's own identities: the autopilot and the gimbal device."""
        p = self.params
        return system_id == p.system_id and component_id in (p.vehicle_component_id, p.gimbal_component_id)

    def _trusted(self, kind: str, src: tuple[int, int]) -> bool:
        p = self.params
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            if src[0] != p.system_id or src[1] == p.component_id:
                return False
            return not p.gimbal_component_id or src[1] in (p.gimbal_component_id, p.vehicle_component_id)
        return src == (p.system_id, p.vehicle_component_id)

    def _refuse(self, reason: str, msg: Any) -> None:
        self._refused[reason] += 1
        if reason in _VALUE_REASONS:
            self._rx_invalid += 1
        log.debug("%s from %d/%d refused: %s", msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), reason)

    def _note_foreign(self, src: tuple[int, int]) -> None:
        if src in self._foreign:
            self._foreign[src] += 1
        elif len(self._foreign) < _MAX_FOREIGN_SENDERS:
            self._foreign[src] = 1
            log.warning("vehicle messages from %d/%d, which is not the vehicle: refused", src[0], src[1])
        else:
            self._foreign_overflow += 1

    def _time_refusal(self, kind: str, t_us: int, now: float) -> str | None:
        """Why a vehicle time is refused for a message of `kind` (None: accepted, perhaps after a resync)."""
        jump_us = int(self.params.max_time_jump_s * 1e6)
        last = self._kind_t_us.get(kind)
        newest = self._vehicle_t_us
        reason = None
        if last is not None and t_us < last:
            reason = "time_backwards"
        elif newest is not None and t_us > newest + jump_us:
            reason = "time_jump"
        elif newest is not None and t_us < newest - jump_us:
            reason = "time_backwards"
        if reason is None:
            self._time_refusals = None
            return None
        w = self._time_refusals
        if w is None or max(w.hi_us, t_us) - min(w.lo_us, t_us) > jump_us:
            self._time_refusals = _TimeRefusals(now, t_us, t_us)
            return reason
        w.lo_us, w.hi_us, w.count = min(w.lo_us, t_us), max(w.hi_us, t_us), w.count + 1
        if now - w.start_s >= self.params.resync_s and w.count >= _RESYNC_MIN_MESSAGES:
            self._resync(t_us, w)
            return None
        return reason

    def _resync(self, t_us: int, w: _TimeRefusals) -> None:
        """Take the vehicle's clock again: every message for `resync_s` agreed on a time the link refused."""
        log.warning("vehicle time re-synchronised at %d us (it was %s us): %d messages over %.1f s agreed on it",
                    t_us, self._vehicle_t_us, w.count, self._clock() - w.start_s)
        self._refused["time_resync"] += 1
        jump_us = int(self.params.max_time_jump_s * 1e6)
        a = self._assembly
        for name in ("position", "attitude", "altitude", "gimbal", "landed"):
            ft = a.times.get(name)
            if ft is not None and abs(ft.t_us - t_us) > jump_us:
                setattr(a, name, None)
                del a.times[name]
        self._kind_t_us.clear()
        self._altitude_msg_t_us = None
        self._vehicle_t_us = None
        self._time_refusals = None
        self._last_hb_t_us = None
        if self.position_filter is not None:
            self.position_filter.reset()
        self._state_dirty = True

    def _note_time(self, kind: str, t_us: int) -> None:
        self._kind_t_us[kind] = max(t_us, self._kind_t_us.get(kind, t_us))
        if self._vehicle_t_us is None or t_us > self._vehicle_t_us:
            self._vehicle_t_us = t_us

    def _set(self, name: str, value: Any, t_us: int, now: float) -> None:
        setattr(self._assembly, name, value)
        self._assembly.times[name] = FieldTime(t_us, now)
        self._state_dirty = True

    def _decode(self, msg: Any, now: float) -> VehicleMessage | None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        p = self.params
        if src == (p.system_id, p.component_id):
            self._refuse("own_identity", msg)  # our own identity is ours: an echo, or someone wearing it
            return None
        if kind == "HEARTBEAT":
            hb = Heartbeat(src[0], src[1], msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status)
            if src == (p.system_id, p.vehicle_component_id):
                self._assembly.times["vehicle_heartbeat"] = FieldTime(self._vehicle_t_us or 0, now)
                self._vehicle_powered_off = msg.system_status == mavlink2.MAV_STATE_POWEROFF
            return hb
        if kind == "STATUSTEXT":
            text = self._texts.add(src, msg.id, msg.chunk_seq, _name(msg.text))
            return StatusText(text, Severity(min(max(int(msg.severity), 0), 7))) if text is not None else None
        if kind in _REQUEST_KINDS:
            self._serve(msg, kind)
            return None
        if kind not in _STATE_KINDS:
            self._rx_ignored += 1
            return None
        if not self._trusted(kind, src):
            self._refuse("foreign", msg)
            self._note_foreign(src)
            return None
        decode = getattr(self, f"_decode_{kind.lower()}")
        typed: VehicleMessage | None = decode(msg, now)
        return typed

    def _checked_time(self, msg: Any, kind: str, t_us: int, now: float) -> bool:
        """True if the message's vehicle time can be used; else it is refused and counted."""
        if not 0 <= t_us <= MAX_VEHICLE_TIME_US:
            self._refuse("range", msg)
            return False
        reason = self._time_refusal(kind, t_us, now)
        if reason is not None:
            self._refuse(reason, msg)
            return False
        return True

    def _decode_local_position_ned(self, msg: Any, now: float) -> LocalPosition | None:
        pos = (float(msg.x), float(msg.y), float(msg.z))
        vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        if (not _finite(*pos, *vel) or max(abs(c) for c in pos) > MAX_POSITION_M
                or math.sqrt(sum(v * v for v in vel)) > MAX_SPEED_MPS):
            self._refuse("range", msg)
            return None
        t_us = int(msg.time_boot_ms) * 1000
        if not self._checked_time(msg, "LOCAL_POSITION_NED", t_us, now):
            return None
        current = self._assembly.position
        if current is not None and current.t_us == t_us:
            self.position_repeats += 1  # the vehicle sent this fix again (it awaits an answer): not a new fix
            self._state_dirty = True
            return current
        if self.position_filter is not None:
            pos = self.position_filter.update(t_us, pos, vel)
        lp = LocalPosition(t_us, pos, vel)
        self._note_time("LOCAL_POSITION_NED", t_us)
        self._set("position", lp, t_us, now)
        return lp

    def _decode_attitude_quaternion(self, msg: Any, now: float) -> Attitude | None:
        q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        if not _finite(*q) or abs(_quat_norm(q) - 1.0) > QUAT_NORM_TOLERANCE:
            self._refuse("range", msg)
            return None
        t_us = int(msg.time_boot_ms) * 1000
        if not self._checked_time(msg, "ATTITUDE_QUATERNION", t_us, now):
            return None
        rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
        att = Attitude(t_us, quat_normalize(q), rates if _finite(*rates) else (0.0, 0.0, 0.0))
        self._note_time("ATTITUDE_QUATERNION", t_us)
        self._set("attitude", att, t_us, now)
        return att

    def _decode_altitude(self, msg: Any, now: float) -> AltitudeAgl | None:
        agl = float(msg.altitude_terrain)
        t_us = int(msg.time_usec)
        if 0 <= t_us <= MAX_VEHICLE_TIME_US:
            self._altitude_msg_t_us = max(t_us, self._altitude_msg_t_us or 0)
        if math.isnan(agl) or agl <= MIN_ALT_M:
            return None  # MAVLink's "unknown" (-1000 and below; NaN from some autopilots): no reading
        if math.isinf(agl) or agl > MAX_ALT_M or t_us > MAX_VEHICLE_TIME_US:
            self._refuse("range", msg)
            return None
        if not self._checked_time(msg, "ALTITUDE", t_us, now):
            return None
        alt = AltitudeAgl(t_us, agl)
        self._note_time("ALTITUDE", t_us)
        self._set("altitude", alt, t_us, now)
        return alt

    def _decode_distance_sensor(self, msg: Any, now: float) -> AltitudeAgl | None:
        if msg.orientation not in SENSOR_ORIENTATIONS:
            self._refuse("enum", msg)
            return None
        if msg.orientation != mavlink2.MAV_SENSOR_ROTATION_PITCH_270:
            self._rx_ignored += 1  # a sensor that does not look down
            return None
        if not msg.min_distance <= msg.current_distance <= msg.max_distance:
            return None  # out of the sensor's range: no reading
        t_us = int(msg.time_boot_ms) * 1000
        if not self._checked_time(msg, "DISTANCE_SENSOR", t_us, now):
            return None
        alt = AltitudeAgl(t_us, msg.current_distance / 100.0)
        self._note_time("DISTANCE_SENSOR", t_us)
        if self._assembly.altitude is None or self._assembly.altitude.t_us < t_us:
            self._set("altitude", alt, t_us, now)
        return alt

    def _decode_gimbal_device_attitude_status(self, msg: Any, now: float) -> GimbalAttitude | None:
        gq = tuple(float(c) for c in msg.q)
        if len(gq) != 4 or not _finite(*gq) or abs(_quat_norm(gq) - 1.0) > QUAT_NORM_TOLERANCE:
            self._refuse("range", msg)
            return None
        t_us = int(msg.time_boot_ms) * 1000
        gimbal_q: Quat = quat_normalize((gq[0], gq[1], gq[2], gq[3]))
        earth = bool(msg.flags & (mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME | mavlink2.GIMBAL_DEVICE_FLAGS_YAW_LOCK))
        if msg.flags & mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
            earth = False
        if not earth and self._assembly.attitude is None:
            return None  # a vehicle-frame yaw needs the vehicle's heading first
        if not self._checked_time(msg, "GIMBAL_DEVICE_ATTITUDE_STATUS", t_us, now):
            return None
        if not earth and self._assembly.attitude is not None:
            _, _, yaw = quat_to_euler(self._assembly.attitude.att_q_wxyz)
            gimbal_q = quat_normalize(quat_multiply((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), gimbal_q))
        ga = GimbalAttitude(t_us, camera_q_from_gimbal_q(gimbal_q))
        self._note_time("GIMBAL_DEVICE_ATTITUDE_STATUS", t_us)
        self._set("gimbal", ga, t_us, now)
        return ga

    def _decode_extended_sys_state(self, msg: Any, now: float) -> LandedState | None:
        if msg.landed_state not in LANDED_STATES or msg.vtol_state not in VTOL_STATES:
            self._refuse("enum", msg)
            return None
        on_ground = msg.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        a = self._assembly
        if on_ground and (
            (a.altitude is not None and self._fresh(a.altitude.t_us)
             and a.altitude.alt_agl_m > self.params.landed_max_alt_m)
            or (a.position is not None and self._fresh(a.position.t_us)
                and abs(a.position.vel_ned_mps[2]) > self.params.landed_max_vz_mps)
        ):
            self._refuse("implausible", msg)
            return None
        ls = LandedState(on_ground)
        self._set("landed", ls, self._vehicle_t_us or 0, now)
        return ls

    def _fresh(self, t_us: int) -> bool:
        """True when a value is recent enough to judge the vehicle by (a stale one says nothing of now)."""
        newest = self._vehicle_t_us
        return newest is None or newest - t_us <= _PLAUSIBILITY_WINDOW_US

    def _decode_system_time(self, msg: Any, now: float) -> SystemTime | None:
        t_us = int(msg.time_boot_ms) * 1000
        if not self._checked_time(msg, "SYSTEM_TIME", t_us, now):
            return None
        self._note_time("SYSTEM_TIME", t_us)
        return SystemTime(t_us, int(msg.time_unix_usec))

    # -- serving ground stations --------------------------------------------------

    def serve_params(self, table: ParamTable[Any]) -> None:
        """Serve `table` over the PARAM protocol on this component (the executive takes its `params` each cycle)."""
        p = self.params
        self._param_service = ParamService(table, self._sender, system_id=p.system_id, component_id=p.component_id,
                                           clock=self._clock)

    @property
    def param_table(self) -> ParamTable[Any] | None:
        """The table served over the PARAM protocol, None when there is none."""
        return self._param_service.table if self._param_service is not None else None

    @property
    def in_flight(self) -> bool:
        """True unless the vehicle said it is on the ground (no state yet counts as in flight)."""
        state = self.latest_state()
        return state is None or not state.landed

    def param_set_authorised(self, msg: Any) -> bool:
        """The PARAM_SET policy: a packet signed with the link's key, or any packet when `gcs_param_set` is on.

        On a signed link the vehicle passes on only what the ground station
        signed with its own key (docs/security.md), so a signed PARAM_SET is
        one an authorised ground station sent.
        """
        return self._endpoint.authenticated(msg) or self.params.gcs_param_set

    def _serve(self, msg: Any, kind: str) -> None:
        p = self.params
        if kind in PARAM_KINDS:
            svc = self._param_service
            out = svc.handle(msg, authorised=self.param_set_authorised(msg), in_flight=self.in_flight) if svc else None
            if out is None:
                self._rx_ignored += 1
                return
            self._served[f"param_{out.kind}"] += 1
            if out.refusal is not None:
                self._refuse(out.refusal.value, msg)
                if kind == "PARAM_SET" and out.refusal is not SetRefusal.UNKNOWN and self._refusal_texts.allow():
                    self.send_status_text(f"AVGS PARAM_SET refused: {out.why}", Severity.WARNING)
                log.warning("%s from %d/%d refused: %s", kind, msg.get_srcSystem(), msg.get_srcComponent(), out.why)
            elif out.change is not None:
                log.info("parameter %s set to %s by %d/%d", out.change.name, out.change.new, msg.get_srcSystem(),
                         msg.get_srcComponent())
            return
        if kind in COMMAND_KINDS:
            cmd = command_of(msg)
            if cmd is None or cmd.target_system not in (0, p.system_id) or cmd.target_component != p.component_id:
                self._rx_ignored += 1  # for another component (component 0 is the autopilot's to answer)
                return
            self._served["command"] += 1
            self._answer_command(cmd)
            return
        if kind == "PING" and is_ping_request(msg, p.system_id, p.component_id):
            self._served["ping"] += 1
            answer_ping(self._sender, msg)
            return
        if kind == "FILE_TRANSFER_PROTOCOL" and is_ftp_request(msg, p.system_id, p.component_id):
            self._served["ftp"] += 1
            refuse_ftp(self._sender, msg)
            return
        self._rx_ignored += 1

    def _answer_command(self, cmd: Command) -> None:
        """COMMAND_ACK for every command to this component; the messages it may ask for."""
        if cmd.command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            wanted = requested_message_id(cmd)
            if wanted == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                send_ack(self._sender, cmd, mavlink2.MAV_RESULT_ACCEPTED)
                send_autopilot_version(self._sender, AVGS_CAPABILITIES)
            elif wanted == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                send_ack(self._sender, cmd, mavlink2.MAV_RESULT_ACCEPTED)
                self.send_heartbeat()
            else:
                send_ack(self._sender, cmd, mavlink2.MAV_RESULT_DENIED)
        elif cmd.command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            send_ack(self._sender, cmd, mavlink2.MAV_RESULT_ACCEPTED)
            send_autopilot_version(self._sender, AVGS_CAPABILITIES)
        else:
            send_ack(self._sender, cmd, mavlink2.MAV_RESULT_UNSUPPORTED)

    def send_power_off(self) -> None:
        """HEARTBEAT with system_status MAV_STATE_POWEROFF, now and in any later one: the flight
        software is shutting down (the vehicle need not keep routing for it)."""
        self._powered_off = True
        self.send_heartbeat()

    @property
    def vehicle_powered_off(self) -> bool:
        """The vehicle's newest HEARTBEAT (its own identity) said MAV_STATE_POWEROFF: it is done and will
        send nothing more, so there is no cycle left to answer again."""
        return self._vehicle_powered_off

    def set_guidance_mode(self, mode: AvgsMode) -> None:
        """The guidance mode the HEARTBEAT announces; a change goes out at once."""
        if mode != self._mode:
            self._mode = AvgsMode(mode)
            self.send_heartbeat()

    @property
    def guidance_mode(self) -> AvgsMode:
        return self._mode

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

    def state_complete(self) -> bool:
        """Whether every part of the state the vehicle has sent so far is stamped with the position's time.

        The vehicle sends a state set together, the position last; a part
        lost on the way leaves an older one in its place until the set comes
        again.
        """
        a = self._assembly
        if a.position is None:
            return False
        t_us = a.position.t_us
        landed = a.times.get("landed")  # EXTENDED_SYS_STATE carries no time: stamped with the set's as received
        # the height from ALTITUDE when the vehicle sends it (DISTANCE_SENSOR's centimetres stand in until then)
        altitude_msg = self._altitude_msg_t_us
        return (all(part is None or part.t_us == t_us for part in (a.attitude, a.altitude, a.gimbal))
                and (landed is None or landed.t_us == t_us)
                and (altitude_msg is None or altitude_msg >= t_us))

    def state_oldest_t_us(self) -> int | None:
        """The vehicle time of the oldest part of the state (position, attitude, altitude, gimbal); None: no state."""
        a = self._assembly
        times = [part.t_us for part in (a.position, a.attitude, a.altitude, a.gimbal) if part is not None]
        return min(times) if a.position is not None and times else None

    def link_quality(self) -> dict[str, Any]:
        """The vehicle's packets received and lost on this link, from their sequence numbers."""
        return self._endpoint.sequence.to_json()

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
        """The newest vehicle time an accepted vehicle message carried."""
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
            extra={"rx_ignored": self._rx_ignored, **{f"served_{k}": v for k, v in sorted(self._served.items())},
                   "refusal_texts_suppressed": self._refusal_texts.suppressed},
        )

    def refused(self) -> dict[str, int]:
        """Inbound packets refused so far, by reason (the wire's and the decoder's together)."""
        total = Counter(self._endpoint.refused)
        total.update(self._refused)
        return {k: v for k, v in sorted(total.items()) if v}

    def refused_total(self) -> int:
        return sum(self.refused().values())

    def integrity(self) -> dict[str, Any]:
        """What this link refused and who sent it: refusals by reason, signing, foreign senders, turned-away peers."""
        refused = self.refused()
        return {
            "signing": self._endpoint.signed,
            "allow_unsigned": self._endpoint.allow_unsigned,
            "refused": refused,
            "refused_total": sum(refused.values()),
            "foreign_peers": len(self._foreign) + self._foreign_overflow,
            "foreign_senders": [f"{s}/{c}" for s, c in list(self._foreign)[:16]],
            "peers_refused": int(self._endpoint.transport.peers_refused),
        }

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
        """HEARTBEAT as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot).

        custom_mode carries the guidance mode (`AvgsMode`); base_mode stays 0
        so that no ground station takes it for the vehicle's flight mode.
        """
        self._sender.send(
            self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                int(self._mode),
                mavlink2.MAV_STATE_POWEROFF if self._powered_off else avgs_heartbeat_status(self._mode),
            )
        )
        self._last_hb_t_us = self._vehicle_t_us
        self._last_hb_rx_s = self._clock()
        if self.want_every_state:  # MAV_CMD_SET_MESSAGE_INTERVAL, 0: LOCAL_POSITION_NED at its default rate
            p = self.params
            self._sender.send(self._mav.command_long_encode(
                p.system_id, p.vehicle_component_id, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 0.0, 0, 0, 0, 0, 0))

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
        """SET_POSITION_TARGET_LOCAL_NED carrying the horizontal bias (vx, vy), and its decay (afx, afy) if any."""
        vn, ve = cmd.vel_ne_mps
        an, ae = cmd.decay_ne_mps2
        if not _finite(vn, ve, an, ae):
            raise ValueError(f"bias velocity and decay must be finite, got {cmd.vel_ne_mps}, {cmd.decay_ne_mps2}")
        decay = an != 0.0 or ae != 0.0
        self._sender.send(
            self._mav.set_position_target_local_ned_encode(
                time_boot_ms(cmd.t_us),
                self.params.system_id,
                self.params.vehicle_component_id,
                mavlink2.MAV_FRAME_LOCAL_NED,
                BIAS_DECAY_TYPE_MASK if decay else BIAS_VELOCITY_TYPE_MASK,
                0.0, 0.0, 0.0,
                vn, ve, 0.0,
                an, ae, 0.0,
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
                _uint64(target.t_us),
                target.target_num & 0xFF,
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
                _uint64(scores.t_us), SCORES_ARRAY_NAME.encode(), scores.cycle & 0xFFFF, data
            )
        )
        if self.params.named_scores and rows <= 10 and cols <= 10:
            ms = time_boot_ms(scores.t_us)
            for i in range(rows):
                for j in range(cols):
                    name = f"{SCORE_NAME_PREFIX}{i}{j}".encode()
                    self._sender.send(self._mav.named_value_float_encode(ms, name, float(scores.fom[i * cols + j])))

    def send_cycle_marker(self, marker: CycleMarker) -> None:
        """NAMED_VALUE_INT "AVGS_CYC": the last message of the answer to one cycle (the cycle clamped to int32)."""
        self._sender.send(
            self._mav.named_value_int_encode(
                time_boot_ms(marker.t_us), CYCLE_MARKER_NAME.encode(), clamp_int32(marker.cycle)
            )
        )
        self._endpoint.transport.flush()

    def send_link_quality(self) -> None:
        """NAMED_VALUE_FLOAT "AVGS_LOSS": the fraction of the vehicle's packets lost on this link so far (for the
        ground station; -1 before there is a figure)."""
        loss = self._endpoint.sequence.loss_fraction
        self._sender.send(
            self._mav.named_value_float_encode(
                time_boot_ms(self._vehicle_t_us or 0), LINK_LOSS_NAME.encode(), -1.0 if loss is None else float(loss)
            )
        )

    def send_refusals(self) -> None:
        """NAMED_VALUE_INT "AVGS_RFSD": how many inbound packets were refused so far (for the ground station)."""
        self._sender.send(
            self._mav.named_value_int_encode(
                time_boot_ms(self._vehicle_t_us or 0), REFUSED_COUNT_NAME.encode(), clamp_int32(self.refused_total())
            )
        )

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
