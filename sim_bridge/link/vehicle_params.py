"""The simulated vehicle's own settings as MAVLink parameters (SIM_*), served by its autopilot component.

Settings that only shape what ground stations see (telemetry rates, the map
reference) may change in flight; those the flight software's inputs depend
on (the state rate, the radar's range, the bias limit) only on the ground;
the security settings and identities are read-only over MAVLink: they are
set when the simulator starts (`docs/security.md`).
"""

from __future__ import annotations

from typing import Any

from avgs_fsw.link.param_table import ParamSpec, ParamTable, ParamType, spec

R, N, B = ParamType.REAL32, ParamType.INT32, ParamType.INT8

VEHICLE_PARAM_SPECS: tuple[ParamSpec, ...] = (
    spec("SIM_TELEM_HZ", "telemetry_rate_hz", R, in_flight=True),
    spec("SIM_HB_PERIOD", "heartbeat_period_s", R, in_flight=True),
    spec("SIM_HOME_PERIOD", "home_period_s", R, in_flight=True),
    spec("SIM_ORIGIN_LAT", "origin_lat_deg", R, in_flight=True),
    spec("SIM_ORIGIN_LON", "origin_lon_deg", R, in_flight=True),
    spec("SIM_ORIGIN_ALT", "origin_alt_m", R, in_flight=True),
    spec("SIM_RELAY_TEXT", "relay_fsw_text", B, in_flight=True),
    spec("SIM_TERM_ALT", "terminal_alt_m", R, in_flight=True),
    spec("SIM_STATE_HZ", "state_rate_hz", R, in_flight=False),
    spec("SIM_RADAR_MIN", "radar_min_m", R, in_flight=False),
    spec("SIM_RADAR_MAX", "radar_max_m", R, in_flight=False),
    spec("SIM_MAX_BIAS", "max_bias_mps", R, in_flight=False),
    spec("SIM_MAX_BDECAY", "max_bias_decay_mps2", R, in_flight=False),
    spec("SIM_GCS_STEER", "gcs_steering", B, in_flight=False, read_only=True),
    spec("SIM_GCS_PARAM", "gcs_param_set", B, in_flight=False, read_only=True),
    spec("SIM_SYSID", "system_id", N, in_flight=False, read_only=True),
    spec("SIM_FSW_SYSID", "fsw_system_id", N, in_flight=False, read_only=True),
    spec("SIM_FSW_COMPID", "fsw_component_id", N, in_flight=False, read_only=True),
)
"""The vehicle's parameters (docs/gcs.md has the table with units and limits)."""


def vehicle_param_table(params: Any) -> ParamTable[Any]:
    """The autopilot's parameter table over a `VehicleLinkParams`."""
    return ParamTable(params, VEHICLE_PARAM_SPECS)
