"""Modes on the wire: the vehicle's descent phase and the guidance mode, as HEARTBEAT fields ground stations read.

Ground stations name a flight mode from the autopilot HEARTBEAT's
`custom_mode`, decoded with the table of the autopilot they recognise; a
generic autopilot is shown as a number (MAVProxy `Mode(0x0000008c)`) or as
UNKNOWN (MAVSDK). The simulated lander therefore announces
`MAV_AUTOPILOT_PX4` and encodes each of its descent phases as the PX4 mode
that means the same thing (PX4's `custom_mode`: main mode in bits 16-23, sub
mode in bits 24-31). It is not PX4 and has none of PX4's parameters; only the
mode numbering is PX4's. `docs/icd-mavlink.md` has the table.

The flight software's guidance mode travels in the AVGS component's own
HEARTBEAT `custom_mode` (`AvgsMode`), without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
MAVSDK takes the flight mode from any component whose HEARTBEAT sets that
flag, so setting it would make the system's mode flicker between the
vehicle's and the guidance's.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:  # a type only: every MAVLink user need not load the guidance step
    from avgs_fsw.core.guidance import Mode

# PX4's custom mode numbering (px4_custom_mode.h), as MAVSDK, MAVProxy (pymavlink) and QGroundControl decode it.
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_SUB_MODE_AUTO_READY = 1
PX4_SUB_MODE_AUTO_MISSION = 4
PX4_SUB_MODE_AUTO_LAND = 6

PX4_AUTO_BASE_MODE = (
    mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
)
"""base_mode of PX4's automatic modes (pymavlink's `px4_map`); SAFETY_ARMED is added in flight."""


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's custom_mode: the main mode in bits 16-23, the sub mode in bits 24-31."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


class DescentPhase(enum.Enum):
    """What the lander is doing, as its autopilot announces it."""

    PREFLIGHT = "preflight"
    """No state yet: the engines have not started."""
    DESCENT = "descent"
    """Powered descent on the velocity-altitude contour, not steered by the flight software."""
    GUIDED = "guided"
    """Powered descent following the flight software's bias setpoints."""
    TERMINAL = "terminal"
    """Below the constant-velocity altitude: the vertical final descent to touchdown."""
    LANDED = "landed"
    """On the ground, engines off."""


@dataclass(frozen=True, slots=True)
class PhaseEncoding:
    """How one descent phase is announced: the PX4 mode, its name as ground stations print it, the landed state."""

    custom_mode: int
    px4_name: str
    """What pymavlink (MAVProxy) prints; MAVSDK's FlightMode and QGroundControl's name follow in the ICD."""
    landed_state: int
    """EXTENDED_SYS_STATE landed_state (MAV_LANDED_STATE)."""


PHASE_ENCODING: dict[DescentPhase, PhaseEncoding] = {
    DescentPhase.PREFLIGHT: PhaseEncoding(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_READY), "READY",
                                          mavlink2.MAV_LANDED_STATE_ON_GROUND),
    DescentPhase.DESCENT: PhaseEncoding(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_MISSION), "MISSION",
                                        mavlink2.MAV_LANDED_STATE_IN_AIR),
    DescentPhase.GUIDED: PhaseEncoding(px4_custom_mode(PX4_MAIN_MODE_OFFBOARD), "OFFBOARD",
                                       mavlink2.MAV_LANDED_STATE_IN_AIR),
    DescentPhase.TERMINAL: PhaseEncoding(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND), "LAND",
                                         mavlink2.MAV_LANDED_STATE_LANDING),
    DescentPhase.LANDED: PhaseEncoding(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND), "LAND",
                                       mavlink2.MAV_LANDED_STATE_ON_GROUND),
}


def vehicle_heartbeat_mode(phase: DescentPhase) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) of the autopilot HEARTBEAT in `phase`."""
    enc = PHASE_ENCODING[phase]
    on_ground = phase in (DescentPhase.PREFLIGHT, DescentPhase.LANDED)
    base = PX4_AUTO_BASE_MODE | (0 if on_ground else mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    status = mavlink2.MAV_STATE_STANDBY if on_ground else mavlink2.MAV_STATE_ACTIVE
    return base, enc.custom_mode, status


class AvgsMode(enum.IntEnum):
    """The guidance mode in the AVGS component's HEARTBEAT custom_mode (0 before the first cycle)."""

    UNKNOWN = 0
    STANDBY = 1
    ACQUIRE = 2
    TRACK = 3
    LOCKED = 4
    FALLBACK = 5
    LANDED = 6


_AVGS_STATUS: dict[AvgsMode, int] = {
    AvgsMode.UNKNOWN: mavlink2.MAV_STATE_STANDBY,
    AvgsMode.STANDBY: mavlink2.MAV_STATE_STANDBY,
    AvgsMode.ACQUIRE: mavlink2.MAV_STATE_ACTIVE,
    AvgsMode.TRACK: mavlink2.MAV_STATE_ACTIVE,
    AvgsMode.LOCKED: mavlink2.MAV_STATE_ACTIVE,
    AvgsMode.FALLBACK: mavlink2.MAV_STATE_CRITICAL,
    AvgsMode.LANDED: mavlink2.MAV_STATE_STANDBY,
}


def avgs_mode(mode: Mode) -> AvgsMode:
    """The wire number of a guidance mode."""
    return AvgsMode[mode.name]


def avgs_heartbeat_status(mode: AvgsMode) -> int:
    """HEARTBEAT system_status of the AVGS component in `mode` (CRITICAL in FALLBACK: a failsafe mode)."""
    return _AVGS_STATUS[mode]


def avgs_mode_active(mode: int) -> bool:
    """True for the guidance modes that work on the landing (ACQUIRE to FALLBACK)."""
    return mode in (AvgsMode.ACQUIRE, AvgsMode.TRACK, AvgsMode.LOCKED, AvgsMode.FALLBACK)
