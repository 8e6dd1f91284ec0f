"""What crosses the MAVLink link, as typed values independent of any MAVLink library.

Both ends speak these: the flight software sends the commands and reads the
vehicle messages; the simulator's vehicle endpoint does the reverse. Units are
in the names, frames are the project's (local NED fixed to the surface;
quaternions (w, x, y, z) rotating a frame's vectors into NED; camera frame x
right, y down, z boresight). Times are vehicle time in microseconds (the wire
carries milliseconds where the MAVLink message has only `time_boot_ms`).
`docs/icd-mavlink.md` maps each type to its MAVLink message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from avgs_fsw.core.rotation import (
    Quat,
    matrix_to_quat,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

STATUS_TEXT_CHUNK_CHARS = 50
"""Characters one STATUSTEXT carries; longer texts go out as chunks (id, chunk_seq)."""

STATUS_TEXT_MAX_CHUNKS = 256
"""chunk_seq is 8 bits: the longest text is this many chunks."""

MAX_SCORES = 54
"""Scores one DEBUG_FLOAT_ARRAY carries: 58 floats minus the 4 of the layout header."""


class Severity(IntEnum):
    """STATUSTEXT severity (the values of MAVLink's MAV_SEVERITY, RFC 5424)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


# ---------------------------------------------------------------------------
# vehicle -> flight software


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A HEARTBEAT: who is on the link and in what state."""

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """Position and velocity in the surface-fixed NED frame at vehicle time `t_us`."""

    t_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Attitude:
    """Body (FRD) to NED attitude and body rates at vehicle time `t_us`."""

    t_us: int
    att_q_wxyz: Quat
    rates_frd_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class AltitudeAgl:
    """Height above the ground under the vehicle (radar altimeter) at vehicle time `t_us`."""

    t_us: int
    alt_agl_m: float


@dataclass(frozen=True, slots=True)
class GimbalAttitude:
    """Where the camera points: camera frame (x right, y down, z boresight) to NED."""

    t_us: int
    camera_q_wxyz: Quat


@dataclass(frozen=True, slots=True)
class LandedState:
    """Whether the vehicle is on the ground (EXTENDED_SYS_STATE carries no time)."""

    landed: bool


@dataclass(frozen=True, slots=True)
class SystemTime:
    """The vehicle clock: vehicle time and the UNIX time it corresponds to."""

    t_us: int
    time_unix_us: int


# ---------------------------------------------------------------------------
# flight software -> vehicle (and ground station)


@dataclass(frozen=True, slots=True)
class BiasVelocity:
    """Horizontal steering bias added to the vehicle's own descent reference.

    Not an absolute velocity setpoint: (0, 0) means "fly the unguided contour".
    The vertical channel stays with the vehicle's descent contour.
    """

    t_us: int
    vel_ne_mps: tuple[float, float]
    decay_ne_mps2: tuple[float, float] = (0.0, 0.0)
    """The bias's rate of change under the plan it comes from (its linear decay; (0, 0): none).

    Sent as the acceleration feed-forward; the vehicle flies it only once a
    command is overdue, so that a lost link leaves the plan flown out to its end.
    """

    @property
    def decays(self) -> bool:
        """True if the rate brings the bias toward zero (the only rate the vehicle flies on its own)."""
        return self.decay_ne_mps2[0] * self.vel_ne_mps[0] + self.decay_ne_mps2[1] * self.vel_ne_mps[1] < 0.0

    def flown_out(self, age_s: float) -> tuple[float, float]:
        """The bias `age_s` after this command along its decay, zero from where the decay reaches zero."""
        if not self.decays:
            return self.vel_ne_mps
        (vn, ve), (an, ae) = self.vel_ne_mps, self.decay_ne_mps2
        t_zero = -(vn * an + ve * ae) / (an * an + ae * ae)
        if age_s >= t_zero:
            return (0.0, 0.0)
        t = max(age_s, 0.0)
        return (vn + an * t, ve + ae * t)


@dataclass(frozen=True, slots=True)
class LandingTarget:
    """The chosen landing site in the surface-fixed NED frame."""

    t_us: int
    pos_ned_m: tuple[float, float, float]
    target_num: int = 0


@dataclass(frozen=True, slots=True)
class GimbalPitchYaw:
    """Camera pointing for the gimbal manager (gimbal protocol v2).

    Pitch is positive up from the horizon (-pi/2 looks straight down); yaw is
    positive clockwise seen from above, from north when `yaw_in_earth_frame`,
    from the vehicle's nose otherwise. Rates are None when not commanded.
    """

    pitch_rad: float
    yaw_rad: float
    yaw_in_earth_frame: bool = True
    pitch_rate_radps: float | None = None
    yaw_rate_radps: float | None = None


@dataclass(frozen=True, slots=True)
class StatusText:
    """A line of text for the ground station (one decision, one event)."""

    text: str
    severity: Severity = Severity.INFO


@dataclass(frozen=True, slots=True)
class Scores:
    """The figures of merit of one scan, row-major (rows top to bottom), and the choice."""

    t_us: int
    cycle: int
    grid: tuple[int, int]
    fom: tuple[float, ...]
    choice: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        rows, cols = self.grid
        if rows < 1 or cols < 1 or rows * cols != len(self.fom):
            raise ValueError(f"scores: grid {self.grid} does not match {len(self.fom)} values")
        if rows * cols > MAX_SCORES:
            raise ValueError(f"scores: at most {MAX_SCORES} values fit one message, got {rows * cols}")
        if self.choice is not None and not (0 <= self.choice[0] < rows and 0 <= self.choice[1] < cols):
            raise ValueError(f"scores: choice {self.choice} is outside the grid {self.grid}")


@dataclass(frozen=True, slots=True)
class CycleMarker:
    """End of the flight software's answer for one guidance cycle (lockstep handshake).

    `t_us` is the vehicle time of the cycle boundary being answered (whole
    milliseconds on the wire).
    """

    cycle: int
    t_us: int


VehicleMessage = Heartbeat | LocalPosition | Attitude | AltitudeAgl | GimbalAttitude | LandedState | SystemTime | StatusText
"""What the flight software's link returns from `poll`."""

FswMessage = Heartbeat | BiasVelocity | LandingTarget | GimbalPitchYaw | StatusText | Scores | CycleMarker
"""What the vehicle endpoint returns from `pump`."""


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters of one link: packets in and out, and what was refused or dropped."""

    rx_packets: int = 0
    rx_bad: int = 0
    """Packets that failed CRC, framing or signature checks (MAVLink BAD_DATA)."""
    rx_invalid: int = 0
    """Well-formed packets whose values cannot be used (NaN, zero quaternion, out of range)."""
    tx_packets: int = 0
    tx_dropped: int = 0
    """Packets not sent: no peer yet, or the output buffer was full."""
    forwarded: int = 0
    extra: dict[str, int] = field(default_factory=dict)


# ---------------------------------------------------------------------------
# STATUSTEXT chunks


def split_status_text(text: str) -> list[str]:
    """The chunks a text is sent as: ASCII (others become '?'), 50 characters each.

    A text of exactly a multiple of 50 characters gets an empty last chunk so a
    receiver can tell the end (a chunk shorter than 50 characters ends the text).
    """
    ascii_text = text.encode("ascii", errors="replace").decode("ascii")
    ascii_text = ascii_text.replace("\x00", " ")
    n = STATUS_TEXT_CHUNK_CHARS
    max_chars = n * STATUS_TEXT_MAX_CHUNKS - 1
    if len(ascii_text) > max_chars:
        ascii_text = ascii_text[:max_chars]
    if len(ascii_text) <= n:
        return [ascii_text]
    chunks = [ascii_text[i:i + n] for i in range(0, len(ascii_text), n)]
    if len(chunks[-1]) == n:
        chunks.append("")
    return chunks


class StatusTextAssembler:
    """Rebuilds long STATUSTEXTs from their chunks, per sender and text id.

    Memory is bounded whatever arrives: at most `max_pending` texts wait for
    their last chunk (the oldest is dropped for a new one), each of at most
    256 chunks of at most 50 characters.
    """

    def __init__(self, max_pending: int = 16) -> None:
        self._pending: dict[tuple[int, int, int], dict[int, str]] = {}
        self._max_pending = max(1, int(max_pending))

    @property
    def pending_count(self) -> int:
        """Texts waiting for their last chunk."""
        return len(self._pending)

    def add(self, sender: tuple[int, int], text_id: int, chunk_seq: int, text: str) -> str | None:
        """Feed one chunk; the whole text once its last chunk is in, else None."""
        text = text[:STATUS_TEXT_CHUNK_CHARS]
        if text_id == 0:
            return text
        if not 0 <= chunk_seq < STATUS_TEXT_MAX_CHUNKS:
            return None
        key = (sender[0], sender[1], text_id)
        chunks = self._pending.get(key)
        if chunks is None:
            while len(self._pending) >= self._max_pending:
                self._pending.pop(next(iter(self._pending)))
            chunks = self._pending[key] = {}
        chunks[chunk_seq] = text
        if len(text) < STATUS_TEXT_CHUNK_CHARS:
            del self._pending[key]
            return "".join(chunks[i] for i in sorted(chunks))
        return None


# ---------------------------------------------------------------------------
# gimbal frames

# Columns: the camera axes (x right, y down, z boresight) in the gimbal's FRD frame
# (x forward along the boresight, y right, z down). MAVLink's gimbal attitude is the
# FRD frame's; the project's is the camera frame's.
_CAMERA_IN_GIMBAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
CAMERA_TO_GIMBAL_Q: Quat = matrix_to_quat(_CAMERA_IN_GIMBAL)


def camera_q_from_gimbal_q(gimbal_q_wxyz: Quat) -> Quat:
    """Camera-to-NED quaternion from MAVLink's gimbal (FRD) to NED quaternion."""
    return quat_normalize(quat_multiply(gimbal_q_wxyz, CAMERA_TO_GIMBAL_Q))


def gimbal_q_from_camera_q(camera_q_wxyz: Quat) -> Quat:
    """MAVLink's gimbal (FRD) to NED quaternion from the camera-to-NED quaternion."""
    w, x, y, z = CAMERA_TO_GIMBAL_Q
    return quat_normalize(quat_multiply(camera_q_wxyz, (w, -x, -y, -z)))


def camera_q_from_pitch_yaw(pitch_rad: float, yaw_rad: float) -> Quat:
    """Camera-to-NED attitude of a roll-free gimbal at earth-frame pitch (up +) and yaw."""
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    gimbal_q = (cy * cp, -sy * sp, cy * sp, sy * cp)
    return camera_q_from_gimbal_q(gimbal_q)


def pitch_yaw_from_boresight_ned(boresight_ned: tuple[float, float, float]) -> tuple[float, float]:
    """(pitch up +, yaw from north) that points the boresight along a NED direction.

    Straight down has no yaw of its own: it gets yaw 0 (image up to the north).
    """
    n, e, d = boresight_ned
    horizontal = math.hypot(n, e)
    if horizontal == 0.0 and d == 0.0:
        raise ValueError("zero boresight direction")
    yaw = math.atan2(e, n) if horizontal > 1e-12 * abs(d) else 0.0
    return math.atan2(-d, horizontal), yaw


def pitch_yaw_from_camera_q(camera_q_wxyz: Quat) -> tuple[float, float]:
    """(pitch up +, yaw from north) of the camera boresight of a camera-to-NED attitude."""
    z_axis = quat_to_matrix(camera_q_wxyz)[:, 2]
    return pitch_yaw_from_boresight_ned((float(z_axis[0]), float(z_axis[1]), float(z_axis[2])))
