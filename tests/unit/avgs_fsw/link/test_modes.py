"""The HEARTBEAT mode encoding, read back by the decoder MAVProxy uses (pymavlink's mode_string_v10)."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from avgs_fsw.core.guidance import Mode
from avgs_fsw.link.modes import (
    PHASE_ENCODING,
    AvgsMode,
    DescentPhase,
    avgs_heartbeat_status,
    avgs_mode,
    avgs_mode_active,
    vehicle_heartbeat_mode,
)


def _heartbeat(mav_type: int, autopilot: int, base_mode: int, custom_mode: int, status: int) -> Any:
    """A HEARTBEAT as a ground station decodes it from the wire."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, status).pack(mav)
    msg = mavlink2.MAVLink(None).parse_char(packet)
    assert msg is not None
    return msg


@pytest.mark.parametrize(("phase", "name"), [
    (DescentPhase.DESCENT, "MISSION"), (DescentPhase.GUIDED, "OFFBOARD"),
    (DescentPhase.TERMINAL, "LAND"), (DescentPhase.LANDED, "LAND"),
])
def test_each_descent_phase_is_a_mode_mavproxy_names(phase: DescentPhase, name: str) -> None:
    base, custom, status = vehicle_heartbeat_mode(phase)
    hb = _heartbeat(mavlink2.MAV_TYPE_ROCKET, mavlink2.MAV_AUTOPILOT_PX4, base, custom, status)
    assert mavutil.mode_string_v10(hb) == name == PHASE_ENCODING[phase].px4_name
    assert base & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    flying = phase not in (DescentPhase.LANDED, DescentPhase.PREFLIGHT)
    assert bool(base & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED) == flying
    assert status == (mavlink2.MAV_STATE_ACTIVE if flying else mavlink2.MAV_STATE_STANDBY)


def test_a_generic_autopilot_is_what_mavproxy_cannot_name() -> None:
    """The attack on readability this encoding answers: the old HEARTBEAT printed as a number."""
    base, custom, status = vehicle_heartbeat_mode(DescentPhase.GUIDED)
    hb = _heartbeat(mavlink2.MAV_TYPE_ROCKET, mavlink2.MAV_AUTOPILOT_GENERIC, base, custom, status)
    assert mavutil.mode_string_v10(hb).startswith("Mode(")
    old = _heartbeat(mavlink2.MAV_TYPE_ROCKET, mavlink2.MAV_AUTOPILOT_GENERIC, 0x8C, 0, mavlink2.MAV_STATE_ACTIVE)
    assert mavutil.mode_string_v10(old) == "Mode(0x0000008c)"


def test_landed_state_says_landing_at_the_end_and_on_ground_only_when_landed() -> None:
    assert PHASE_ENCODING[DescentPhase.TERMINAL].landed_state == mavlink2.MAV_LANDED_STATE_LANDING
    assert PHASE_ENCODING[DescentPhase.LANDED].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    for phase in (DescentPhase.DESCENT, DescentPhase.GUIDED):
        assert PHASE_ENCODING[phase].landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR


def test_every_guidance_mode_has_a_wire_number_and_a_status() -> None:
    numbers = {avgs_mode(m) for m in Mode}
    assert len(numbers) == len(Mode) and AvgsMode.UNKNOWN not in numbers
    assert avgs_mode(Mode.TRACK) == AvgsMode.TRACK == 3
    assert avgs_heartbeat_status(AvgsMode.FALLBACK) == mavlink2.MAV_STATE_CRITICAL
    assert avgs_heartbeat_status(AvgsMode.TRACK) == mavlink2.MAV_STATE_ACTIVE
    assert [m for m in AvgsMode if avgs_mode_active(m)] == [AvgsMode.ACQUIRE, AvgsMode.TRACK, AvgsMode.LOCKED,
                                                              AvgsMode.FALLBACK]
