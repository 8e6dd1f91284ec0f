"""The MAVLink services one component offers ground stations: parameters, command answers, ping, FTP, version.

Both ends use these: the flight software for the AVGS component (1/196), the
simulator's vehicle for the autopilot (1/1). Each function answers through
the component's `Sender`, so the answer carries that component's identity,
sequence numbers and signature; the owner decides which link it goes out on
and whether a request is authorised (a PARAM_SET is a command:
`docs/security.md`). Nothing here changes anything but the `ParamTable` it
is given, and only through an authorised, checked PARAM_SET.

`docs/icd-mavlink.md` lists every request and its answer.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw import __version__
from avgs_fsw.link.param_table import (
    PARAM_NAME_CHARS,
    ParamChange,
    ParamTable,
    ParamValue,
    SetRefusal,
    from_wire,
    to_wire,
)

log = logging.getLogger(__name__)

PARAM_KINDS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
COMMAND_KINDS = frozenset({"COMMAND_LONG", "COMMAND_INT"})

PARAM_ERRORS: dict[SetRefusal, int] = {
    SetRefusal.UNKNOWN: mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST,
    SetRefusal.READ_ONLY: mavlink2.MAV_PARAM_ERROR_READ_ONLY,
    SetRefusal.IN_FLIGHT: mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED,
    SetRefusal.UNAUTHORISED: mavlink2.MAV_PARAM_ERROR_PERMISSION_DENIED,
    SetRefusal.INVALID: mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
}
"""The PARAM_ERROR sent (before the PARAM_VALUE of the value kept) for each refusal."""

FTP_OPCODE_NAK = 129
FTP_ERROR_UNKNOWN_COMMAND = 7
_FTP_HEADER = struct.Struct("<HBBBBBBI")


def _text(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


def param_id(name: str) -> bytes:
    """A parameter name as PARAM_VALUE's param_id (no terminating zero at 16 characters)."""
    return name.encode("ascii")[:PARAM_NAME_CHARS]


class TextLimiter:
    """At most one text per `min_interval_s` (local clock); what it holds back is counted."""

    def __init__(self, min_interval_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._min_s = float(min_interval_s)
        self._clock = clock
        self._last_s = -math.inf
        self.suppressed = 0

    def allow(self) -> bool:
        now = self._clock()
        if now - self._last_s < self._min_s:
            self.suppressed += 1
            return False
        self._last_s = now
        return True


# ---------------------------------------------------------------------------
# parameters


@dataclass(frozen=True, slots=True)
class ParamOutcome:
    """What one PARAM_* request made the service do."""

    kind: str
    """"list", "read" or "set"."""
    sent: int
    """PARAM_VALUEs sent."""
    refusal: SetRefusal | None = None
    why: str = ""
    change: ParamChange | None = None
    coalesced: bool = False
    """A list request that came within `list_min_interval_s` of the last one: not answered again."""


class ParamService:
    """The PARAM protocol of one component: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over a table.

    Every request addressed to the component (or to component 0) is answered
    with PARAM_VALUE: all of them for a list, one for a read, the value now
    for a set (changed or not). A set that is refused, and a read or set of a
    name the component does not have, also get a PARAM_ERROR (sent first).
    Requests to component 0 for a name the component does not have are left
    to the component that has it. Lists that follow each other within
    `list_min_interval_s` (local clock) are answered once.
    """

    def __init__(self, table: ParamTable[Any], sender: Any, *, system_id: int, component_id: int,
                 clock: Callable[[], float] = time.monotonic, list_min_interval_s: float = 0.5) -> None:
        self.table = table
        self._sender = sender
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self._clock = clock
        self._list_min_s = float(list_min_interval_s)
        self._last_list_s = -math.inf

    def for_us(self, msg: Any) -> bool:
        """True for a PARAM_* request addressed to this component or to component 0 of its system."""
        return (msg.get_type() in PARAM_KINDS and int(msg.target_system) in (0, self.system_id)
                and int(msg.target_component) in (0, self.component_id))

    def _send_value(self, v: ParamValue) -> None:
        mav = self._sender.mav
        self._sender.send(mav.param_value_encode(param_id(v.name), to_wire(v.value, v.type), int(v.type),
                                                 v.count, v.index))

    def _send_error(self, msg: Any, name: str, index: int, refusal: SetRefusal) -> None:
        mav = self._sender.mav
        self._sender.send(mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(), param_id(name),
                                                 max(-32768, min(32767, int(index))), PARAM_ERRORS[refusal]))

    def handle(self, msg: Any, *, authorised: bool, in_flight: bool) -> ParamOutcome | None:
        """Answer a PARAM_* request; None when it is not one for this component.

        `authorised` says whether a PARAM_SET may change anything (the
        owner's policy); `in_flight` whether parameters that may not change in
        flight are locked.
        """
        if not self.for_us(msg):
            return None
        kind = msg.get_type()
        broadcast = int(msg.target_component) == 0
        if kind == "PARAM_REQUEST_LIST":
            now = self._clock()
            if now - self._last_list_s < self._list_min_s:
                return ParamOutcome("list", 0, coalesced=True)
            self._last_list_s = now
            values = self.table.values()
            for v in values:
                self._send_value(v)
            return ParamOutcome("list", len(values))
        name = _text(msg.param_id)[:PARAM_NAME_CHARS]
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            found = self.table.get(name=name, index=index)
            if found is None:
                if broadcast:
                    return None
                self._send_error(msg, name, index, SetRefusal.UNKNOWN)
                return ParamOutcome("read", 0, SetRefusal.UNKNOWN, f"{name or index}: no such parameter")
            self._send_value(found)
            return ParamOutcome("read", 1)
        index_found = self.table.index_of(name)
        if index_found is None:
            if broadcast:
                return None
            self._send_error(msg, name, -1, SetRefusal.UNKNOWN)
            return ParamOutcome("set", 0, SetRefusal.UNKNOWN, f"{name}: no such parameter")
        if not authorised:
            now_v = self.table.get(index=index_found)
            self._send_error(msg, name, index_found, SetRefusal.UNAUTHORISED)
            if now_v is not None:
                self._send_value(now_v)
            return ParamOutcome("set", 1, SetRefusal.UNAUTHORISED,
                                f"{name}: parameter changes from this sender are not authorised")
        number = from_wire(float(msg.param_value), int(msg.param_type))
        result = self.table.set(name, number, in_flight=in_flight)
        if not result.accepted:
            assert result.refusal is not None
            self._send_error(msg, name, index_found, result.refusal)
        if result.value is not None:
            self._send_value(result.value)
        return ParamOutcome("set", 1 if result.value is not None else 0, result.refusal, result.why, result.change)


# ---------------------------------------------------------------------------
# commands


@dataclass(frozen=True, slots=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT in one shape: param1..param7 (COMMAND_INT's x, y, z as 5, 6, 7)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    target_system: int
    target_component: int
    source: tuple[int, int]
    is_int: bool

    def param(self, n: int) -> float:
        """Parameter `n` (1 to 7)."""
        return self.params[n - 1]


def command_of(msg: Any) -> Command | None:
    """The command a COMMAND_LONG or COMMAND_INT carries, None for any other message."""
    kind = msg.get_type()
    src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
    if kind == "COMMAND_LONG":
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return Command(int(msg.command), tuple(float(x) for x in p), int(msg.target_system),  # type: ignore[arg-type]
                       int(msg.target_component), src, False)
    if kind == "COMMAND_INT":
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        return Command(int(msg.command), tuple(float(x) for x in p), int(msg.target_system),  # type: ignore[arg-type]
                       int(msg.target_component), src, True)
    return None


def addressed(cmd: Command, system_id: int, components: Collection[int]) -> bool:
    """True when the command is for this system (or all systems) and one of `components` (or component 0)."""
    return cmd.target_system in (0, system_id) and (cmd.target_component == 0 or cmd.target_component in components)


def send_ack(sender: Any, cmd: Command, result: int) -> None:
    """COMMAND_ACK of `cmd` to whoever sent it."""
    sender.send(sender.mav.command_ack_encode(cmd.command, int(result), 0, 0, cmd.source[0], cmd.source[1]))


def requested_message_id(cmd: Command) -> int | None:
    """The message MAV_CMD_REQUEST_MESSAGE asks for (param1), None if param1 is not a message id."""
    raw = cmd.param(1)
    if not math.isfinite(raw) or not raw.is_integer() or not 0 <= raw <= 0xFFFFFF:
        return None
    return int(raw)


def version_word(version: str = __version__) -> int:
    """AUTOPILOT_VERSION's software version: major, minor, patch in the top three bytes, then the release type."""
    parts = [int(p) if p.isdigit() else 0 for p in version.split(".")[:3]]
    major, minor, patch = (parts + [0, 0, 0])[:3]
    release = int(mavlink2.FIRMWARE_VERSION_TYPE_DEV)
    return ((major & 0xFF) << 24) | ((minor & 0xFF) << 16) | ((patch & 0xFF) << 8) | release


def send_autopilot_version(sender: Any, capabilities: int, uid: int = 0) -> None:
    """AUTOPILOT_VERSION: the capabilities and the software's version (no board, vendor or product ids)."""
    zeros8 = [0] * 8
    sender.send(sender.mav.autopilot_version_encode(int(capabilities), version_word(), 0, 0, 0, zeros8, zeros8,
                                                    zeros8, 0, 0, int(uid), [0] * 18))


# ---------------------------------------------------------------------------
# ping and FTP


def is_ping_request(msg: Any, system_id: int, component_id: int, *, broadcast: bool = True) -> bool:
    """True for a PING that asks this component to answer.

    A request is addressed to all (0/0), to the system (S/0) or to the
    component itself; a PING addressed to anyone else is someone's answer.
    """
    if msg.get_type() != "PING":
        return False
    target = (int(msg.target_system), int(msg.target_component))
    if target == (system_id, component_id):
        return True
    return broadcast and target in ((0, 0), (system_id, 0))


def answer_ping(sender: Any, msg: Any) -> None:
    """The PING answer: the request's time and sequence, addressed to whoever asked."""
    sender.send(sender.mav.ping_encode(int(msg.time_usec), int(msg.seq), msg.get_srcSystem(), msg.get_srcComponent()))


def is_ftp_request(msg: Any, system_id: int, component_id: int, *, broadcast: bool = False) -> bool:
    """True for a FILE_TRANSFER_PROTOCOL packet addressed to this component (or, with `broadcast`, to 0/0 or S/0).

    MAVProxy sends its first request to 0/0, before it knows the vehicle; the
    autopilot answers those on behalf of the system.
    """
    if msg.get_type() != "FILE_TRANSFER_PROTOCOL":
        return False
    target = (int(msg.target_system), int(msg.target_component))
    return target == (system_id, component_id) or (broadcast and target in ((0, 0), (system_id, 0)))


def refuse_ftp(sender: Any, msg: Any) -> None:
    """Answer an FTP request with NAK UnknownCommand: the component offers no file service.

    A ground station that asked for its parameter file this way then falls
    back to the PARAM protocol at once instead of retrying.
    """
    payload = bytes(msg.payload)
    if len(payload) < _FTP_HEADER.size:
        payload = payload.ljust(_FTP_HEADER.size, b"\0")
    seq, session, opcode, _, _, _, _, _ = _FTP_HEADER.unpack(payload[:_FTP_HEADER.size])
    head = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_OPCODE_NAK, 1, opcode, 0, 0, 0)
    body = list(head + bytes([FTP_ERROR_UNKNOWN_COMMAND]))
    body += [0] * (251 - len(body))
    sender.send(sender.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), body))
