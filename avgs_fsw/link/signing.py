"""MAVLink 2 message signing: keys from files or the environment, signatures, and replay state kept across restarts.

A key is 32 bytes. It comes from a file that only its owner can read or write
(64 hex digits, or the 32 raw bytes), or from an environment variable, never
from a command line. Each signed packet carries a link id, a 48-bit timestamp
(10 us units since 2015-01-01 UTC) and the first 6 bytes of
SHA-256(key, packet). A receiver keeps, per stream (link id, system,
component), the newest timestamp it accepted and refuses anything not newer.

`SigningState` is one endpoint's side of that: it checks incoming signatures
and timestamps, signs outgoing packets with a timestamp that only moves
forward, and keeps both in a small JSON file (`state_path`), so that a
restarted endpoint refuses what its previous run would have refused and never
reuses an outgoing timestamp. The file is named by the endpoint's role and a
fingerprint of the key, never the key itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import logging
import os
import stat
import struct
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.link import LinkError

log = logging.getLogger(__name__)

KEY_BYTES = 32
KEY_HEX_DIGITS = 2 * KEY_BYTES
SIGNING_KEY_ENV = "AVGS_SIGNING_KEY"
STATE_DIR_ENV = "AVGS_STATE_DIR"

SIGNING_EPOCH_UNIX_S = 1420070400.0
"""2015-01-01 00:00:00 UTC: timestamp zero of MAVLink signing."""

NEW_STREAM_WINDOW_10US = 60 * 100_000
"""A stream never seen before is refused if its timestamp is more than a minute behind the local clock."""

SIGNATURE_BLOCK_BYTES = 13
"""link id (1), timestamp (6), signature (6)."""

_HEADER_BYTES = 10
_CRC_BYTES = 2
_MAGIC_V2 = 0xFD
_TIMESTAMP_MAX = (1 << 48) - 1
_STATE_FORMAT = "avgs-mavlink-signing-state"
_STATE_VERSION = 1
_MAX_STREAMS = 4096
_SAVE_PERIOD_S = 1.0

Stream = tuple[int, int, int]
"""(link id, system id, component id) of a signed stream."""


class SigningError(LinkError):
    """A signing key or signing state cannot be used, or the two ends of a link disagree on signing."""


# ---------------------------------------------------------------------------
# keys


def check_key(key: object) -> bytes:
    """The key as bytes if it is 32 bytes long; SigningError otherwise."""
    if not isinstance(key, (bytes, bytearray)):
        raise SigningError(f"a MAVLink signing key is 32 bytes, got a {type(key).__name__}")
    if len(key) != KEY_BYTES:
        raise SigningError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
    return bytes(key)


def _hex_key(text: str, where: str) -> bytes:
    digits = text.strip()
    if not digits or any(c not in "0123456789abcdefABCDEF" for c in digits):
        raise SigningError(f"{where}: not hex digits; a key is 32 bytes = 64 hex digits")
    if len(digits) != KEY_HEX_DIGITS:
        raise SigningError(f"{where}: holds {len(digits)} hex digits; a key is 32 bytes = 64 hex digits")
    return bytes.fromhex(digits)


def load_signing_key(path: str | os.PathLike[str] | None = None, *, env: str = SIGNING_KEY_ENV) -> bytes | None:
    """The signing key from the file `path`, else from the environment variable `env`; None if neither is given.

    The file holds 64 hex digits (surrounding whitespace allowed) or exactly
    32 raw bytes, and must be a regular file that neither group nor others can
    read or write (mode 600, as ssh asks of its keys). The variable holds 64
    hex digits. Every problem is a SigningError of one line naming the file or
    the variable.
    """
    if path is None:
        text = os.environ.get(env)
        if text is None or not text.strip():
            return None
        return _hex_key(text, f"environment variable {env}")
    p = Path(os.fspath(path))
    where = f"signing key file {p}"
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise SigningError(f"{where}: no such file") from None
    except OSError as exc:
        raise SigningError(f"{where}: cannot read it ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningError(f"{where}: not a regular file")
    if st.st_mode & 0o077:
        raise SigningError(
            f"{where}: mode {stat.S_IMODE(st.st_mode):03o} lets group or others at it; chmod 600 {p}"
        )
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"{where}: cannot read it ({exc.strerror})") from None
    stripped = data.strip()
    looks_hex = bool(stripped) and all(c in b"0123456789abcdefABCDEF" for c in stripped)
    if len(data) == KEY_BYTES and not looks_hex:
        return data
    if looks_hex:
        return _hex_key(stripped.decode("ascii"), where)
    raise SigningError(
        f"{where}: holds {len(data)} bytes that are neither hex digits nor a raw key; "
        f"a key is 32 bytes = 64 hex digits"
    )


def key_fingerprint(key: bytes) -> str:
    """First 8 hex digits of SHA-256 of the key: names the key in files and logs without giving it away."""
    return hashlib.sha256(check_key(key)).hexdigest()[:8]


# ---------------------------------------------------------------------------
# packets


def signing_time_10us(wall_s: float) -> int:
    """MAVLink signing time of a UNIX time: 10 microsecond units since 2015-01-01 UTC."""
    return min(max(0, int((wall_s - SIGNING_EPOCH_UNIX_S) * 100_000)), _TIMESTAMP_MAX)


def is_signed(packet: bytes | bytearray) -> bool:
    """True when a packet is MAVLink 2 with the signed flag set."""
    return len(packet) > 2 and packet[0] == _MAGIC_V2 and bool(packet[2] & mavlink2.MAVLINK_IFLAG_SIGNED)


def packet_timestamp(packet: bytes | bytearray) -> tuple[int, int]:
    """(link id, timestamp) of a signed packet."""
    block = packet[-SIGNATURE_BLOCK_BYTES:]
    return block[0], int.from_bytes(block[1:7], "little")


def _signature(key: bytes, signed_part: bytes | bytearray) -> bytes:
    return hashlib.sha256(key + bytes(signed_part)).digest()[:6]


def sign_packet(packet: bytes | bytearray, key: bytes, timestamp_10us: int, link_id: int = 0) -> bytes | None:
    """The MAVLink 2 packet signed with `key` at `timestamp_10us` (an old signature replaced); None if it cannot be.

    An unsigned packet gets the signed flag and so a new checksum (over the
    header with the flag set, with the message's CRC extra); an unknown
    message id or a malformed packet cannot be signed.
    """
    if len(packet) < _HEADER_BYTES + _CRC_BYTES or packet[0] != _MAGIC_V2:
        return None
    body_end = _HEADER_BYTES + packet[1] + _CRC_BYTES
    if packet[2] & mavlink2.MAVLINK_IFLAG_SIGNED:
        if len(packet) != body_end + SIGNATURE_BLOCK_BYTES:
            return None
        core = bytes(packet[:body_end])
    else:
        if len(packet) != body_end:
            return None
        msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
        msg_type = mavlink2.mavlink_map.get(msg_id)
        if msg_type is None:
            return None
        header = bytearray(packet[:_HEADER_BYTES])
        header[2] |= mavlink2.MAVLINK_IFLAG_SIGNED
        payload = bytes(packet[_HEADER_BYTES:body_end - _CRC_BYTES])
        crc = mavlink2.x25crc(bytes(header[1:]) + payload + bytes([msg_type.crc_extra])).crc
        core = bytes(header) + payload + struct.pack("<H", crc)
    block = bytes([link_id & 0xFF]) + struct.pack("<Q", min(max(0, int(timestamp_10us)), _TIMESTAMP_MAX))[:6]
    return core + block + _signature(key, core + block)


def signature_ok(packet: bytes | bytearray, key: bytes) -> bool:
    """True when a signed packet's signature is the one `key` gives (constant-time comparison)."""
    if not is_signed(packet) or len(packet) != _HEADER_BYTES + packet[1] + _CRC_BYTES + SIGNATURE_BLOCK_BYTES:
        return False
    return hmac.compare_digest(_signature(key, packet[:-6]), bytes(packet[-6:]))


# ---------------------------------------------------------------------------
# state across restarts


def state_dir(environ: Mapping[str, str] | None = None) -> Path:
    """Where signing state lives: $AVGS_STATE_DIR, else $XDG_STATE_HOME/avgs, else ~/.local/state/avgs."""
    env = os.environ if environ is None else environ
    if env.get(STATE_DIR_ENV):
        return Path(env[STATE_DIR_ENV])
    if env.get("XDG_STATE_HOME"):
        return Path(env["XDG_STATE_HOME"]) / "avgs"
    home = env.get("HOME")
    return (Path(home) if home else Path.home()) / ".local" / "state" / "avgs"


def state_path(role: str, key: bytes, environ: Mapping[str, str] | None = None) -> Path:
    """The state file of an endpoint playing `role` ("fsw", "vehicle", "gcs") with `key`."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in role) or "link"
    return state_dir(environ) / f"mavlink-signing-{safe}-{key_fingerprint(key)}.json"


def _read_state(path: Path, fingerprint: str) -> tuple[dict[Stream, int], int] | None:
    """(streams, outgoing timestamp) stored in `path`; None if there is no file; SigningError if it is not one."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise SigningError(f"MAVLink signing state {path}: cannot read it ({exc.strerror})") from None
    try:
        doc = json.loads(text)
        if not isinstance(doc, dict) or doc.get("format") != _STATE_FORMAT or doc.get("version") != _STATE_VERSION:
            raise ValueError("not a signing state file")
        if doc.get("key_fingerprint") != fingerprint:
            raise ValueError("written for another key")
        tx = int(doc["tx_timestamp"])
        streams: dict[Stream, int] = {}
        for row in doc["streams"]:
            link_id, system, component, ts = (int(v) for v in row)
            streams[(link_id, system, component)] = ts
    except (ValueError, TypeError, KeyError) as exc:
        raise SigningError(f"MAVLink signing state {path}: {exc}; remove the file to start afresh") from None
    return streams, tx


class SigningState:
    """One endpoint's signing: checks what arrives, signs what leaves, remembers both across restarts.

    `verify` refuses a bad signature, a timestamp not newer than the newest
    accepted on its stream (in this run, or in a previous one as the state
    file says) and a new stream more than a minute behind the local clock.
    `next_timestamp` never goes back, also across restarts. The state is
    written at most once per second (`maybe_save`, local clock) and on
    `close`, atomically, merged with what the file holds.
    """

    def __init__(
        self,
        key: bytes,
        role: str,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        path: str | os.PathLike[str] | None = None,
    ) -> None:
        self.key = check_key(key)
        self.role = role
        self.fingerprint = key_fingerprint(self.key)
        self.path = Path(os.fspath(path)) if path is not None else state_path(role, self.key)
        self._clock = clock
        self._wall_clock = wall_clock
        loaded = _read_state(self.path, self.fingerprint)
        self._floors: dict[Stream, int] = dict(loaded[0]) if loaded else {}
        """Newest timestamp of each stream in previous runs: a stream first seen now must be newer."""
        self._streams: dict[Stream, int] = {}
        self._tx = loaded[1] if loaded else 0
        self._dirty = False
        self._last_save_s = clock()
        self._save_failed = False
        if loaded:
            log.info("MAVLink signing state %s: %d streams from a previous run", self.path, len(self._floors))

    # -- incoming --------------------------------------------------------------

    def now_10us(self) -> int:
        return signing_time_10us(self._wall_clock())

    def verify(self, packet: bytes | bytearray, src_system: int, src_component: int) -> str | None:
        """None if the signed packet is accepted, else why not: "bad_signature" or "replayed"."""
        if not signature_ok(packet, self.key):
            return "bad_signature"
        link_id, ts = packet_timestamp(packet)
        stream = (link_id, src_system, src_component)
        newest = self._streams.get(stream)
        if newest is not None:
            if ts <= newest:
                return "replayed"
        else:
            floor = self._floors.get(stream)
            if floor is not None and ts <= floor:
                return "replayed"
            if ts + NEW_STREAM_WINDOW_10US < self.now_10us():
                return "replayed"
            if len(self._streams) >= _MAX_STREAMS:
                self._streams.pop(min(self._streams, key=self._streams.__getitem__))
        self._streams[stream] = ts
        self._dirty = True
        return None

    # -- outgoing --------------------------------------------------------------

    def next_timestamp(self) -> int:
        """The timestamp of the next outgoing packet: after the last one, and not behind the clock."""
        self._tx = min(max(self._tx + 1, self.now_10us()), _TIMESTAMP_MAX)
        self._dirty = True
        return self._tx

    def sign(self, packet: bytes | bytearray, link_id: int = 0) -> bytes | None:
        """The packet signed with this endpoint's key and its next timestamp (None if it cannot be signed)."""
        return sign_packet(packet, self.key, self.next_timestamp(), link_id)

    # -- persistence -----------------------------------------------------------

    def streams(self) -> dict[Stream, int]:
        """Newest accepted timestamp per stream, this run's and the previous runs' together."""
        merged = dict(self._floors)
        for s, ts in self._streams.items():
            merged[s] = max(ts, merged.get(s, ts))
        return merged

    @property
    def tx_timestamp(self) -> int:
        return self._tx

    def maybe_save(self) -> None:
        """Write the state if it changed and the last write is a second old (local clock)."""
        if self._dirty and self._clock() - self._last_save_s >= _SAVE_PERIOD_S:
            self.save()

    def save(self) -> None:
        """Write the state now, merged with the file's (atomically: a temporary file renamed over it)."""
        self._last_save_s = self._clock()
        streams, tx = self.streams(), self._tx
        try:
            with contextlib.suppress(SigningError):
                on_disk = _read_state(self.path, self.fingerprint)
                if on_disk is not None:
                    for s, ts in on_disk[0].items():
                        streams[s] = max(ts, streams.get(s, ts))
                    tx = max(tx, on_disk[1])
            if len(streams) > _MAX_STREAMS:
                streams = dict(sorted(streams.items(), key=lambda kv: kv[1])[-_MAX_STREAMS:])
            doc: dict[str, Any] = {
                "format": _STATE_FORMAT,
                "version": _STATE_VERSION,
                "role": self.role,
                "key_fingerprint": self.fingerprint,
                "tx_timestamp": tx,
                "streams": [[*s, ts] for s, ts in sorted(streams.items())],
            }
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    json.dump(doc, f, separators=(",", ":"))
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, self.path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError as exc:
            if not self._save_failed:
                log.error("MAVLink signing state %s: cannot write it (%s); replay protection across a restart is off",
                          self.path, exc.strerror or exc)
            self._save_failed = True
            return
        self._dirty = False

    def close(self) -> None:
        """Write the state one last time."""
        self.save()
