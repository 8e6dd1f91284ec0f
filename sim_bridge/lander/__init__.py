"""Viking terminal descent: 6-DOF dynamics, the contour autopilot, wind, navigation, touchdown judge."""

from sim_bridge.lander.dynamics import (
    LanderState,
    Touchdown,
    advance,
    flat_ground,
    footpad_positions_ned,
    initial_state,
    nominal_propellant_at,
    propellant_used_kg,
    radar_altitude_m,
    state_on_contour,
    step,
)
from sim_bridge.lander.flight import Lander
from sim_bridge.lander.navigation import NavParams, NavSolution, navigate, to_vehicle_state
from sim_bridge.lander.params import (
    CALIBRATED_CONTOUR,
    InitialConditions,
    LanderParams,
    WindParams,
)
from sim_bridge.lander.touchdown import TouchdownLimits, TouchdownReport, judge_touchdown
from sim_bridge.lander.wind import WindState, wind_initial, wind_ned_mps, wind_step

__all__ = [
    "CALIBRATED_CONTOUR",
    "InitialConditions",
    "Lander",
    "LanderParams",
    "LanderState",
    "NavParams",
    "NavSolution",
    "Touchdown",
    "TouchdownLimits",
    "TouchdownReport",
    "WindParams",
    "WindState",
    "advance",
    "flat_ground",
    "footpad_positions_ned",
    "initial_state",
    "judge_touchdown",
    "navigate",
    "nominal_propellant_at",
    "propellant_used_kg",
    "radar_altitude_m",
    "state_on_contour",
    "step",
    "to_vehicle_state",
    "wind_initial",
    "wind_ned_mps",
    "wind_step",
]
