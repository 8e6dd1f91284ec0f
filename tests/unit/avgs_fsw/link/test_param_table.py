"""The parameter tables the components serve: names, types, limits from the dataclasses, the in-flight rule, wire floats."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest

from avgs_fsw.core.guidance import GuidanceParams
from avgs_fsw.link.param_table import (
    GUIDANCE_PARAM_SPECS,
    PARAM_NAME_CHARS,
    ParamTable,
    ParamType,
    SetRefusal,
    from_wire,
    guidance_param_table,
    spec,
    to_wire,
)
from avgs_fsw.params import info_of
from sim_bridge.link.mavlink_vehicle import VehicleLinkParams
from sim_bridge.link.vehicle_params import VEHICLE_PARAM_SPECS, vehicle_param_table

REAL32, INT32, INT8 = 9, 6, 2  # MAV_PARAM_TYPE on the wire


def test_every_name_fits_mavlink_and_every_key_reads() -> None:
    for specs, obj in ((GUIDANCE_PARAM_SPECS, GuidanceParams()), (VEHICLE_PARAM_SPECS, VehicleLinkParams())):
        table = ParamTable(obj, specs)
        names = [s.name for s in table.specs]
        assert len(set(names)) == len(names) == table.count
        assert all(0 < len(n) <= PARAM_NAME_CHARS and n.isascii() and n == n.upper() for n in names)
        values = table.values()
        assert [v.index for v in values] == list(range(table.count))
        assert all(v.count == table.count for v in values)


def test_units_and_limits_come_from_the_dataclass() -> None:
    table = guidance_param_table(GuidanceParams())
    lock = table.specs[table.index_of("AVGS_LOCK_ALT") or 0]
    info = info_of(next(f for f in dataclasses.fields(GuidanceParams) if f.name == "lock_alt_m"))
    assert info is not None
    assert (lock.unit, lock.min, lock.max, lock.doc) == (info.unit, info.min, info.max, info.doc)
    bias = table.specs[table.index_of("AVGS_MAX_BIAS") or 0]  # a nested set: steering.max_bias_speed_mps
    assert (bias.unit, bias.max) == ("m/s", 200.0)


def test_values_are_the_objects_and_typed_for_the_wire() -> None:
    g = GuidanceParams()
    table = guidance_param_table(g)

    def v(name: str) -> float | int:
        got = table.get(name=name)
        assert got is not None
        return got.value

    assert v("AVGS_LOCK_ALT") == g.lock_alt_m and table.get(name="AVGS_LOCK_ALT").type is ParamType.REAL32  # type: ignore[union-attr]
    assert (v("AVGS_GRID_ROWS"), v("AVGS_GRID_COLS")) == g.grid
    assert v("AVGS_STEER") == 1 and table.get(name="AVGS_STEER").type is ParamType.INT8  # type: ignore[union-attr]
    assert v("AVGS_FOM") == ("digital", "lab", "gradient").index(g.fom)
    assert table.get(index=1) == table.get(name="AVGS_LOCK_ALT")
    assert table.get(name="NOPE") is None and table.get(index=table.count) is None


def test_a_set_inside_the_limits_makes_a_new_object_and_leaves_the_old_one() -> None:
    g = GuidanceParams()
    table = guidance_param_table(g)
    result = table.set("AVGS_LOCK_ALT", 20.0, in_flight=True)
    assert result.accepted and result.value is not None and result.value.value == 20.0
    assert table.params.lock_alt_m == 20.0 and g.lock_alt_m == 15.0  # frozen: replaced, not changed
    assert table.take_changes()[0].new == 20.0 and table.take_changes() == []
    assert table.set("AVGS_MAX_BIAS", 10.0, in_flight=True).accepted
    assert table.params.steering.max_bias_speed_mps == 10.0
    assert table.set("AVGS_GRID_COLS", 5, in_flight=False).accepted and table.params.grid == (3, 5)
    # a string with a fixed set of values is set by its index, either way (one of the two is a change)
    assert table.set("AVGS_RULE", 1, in_flight=False).accepted and table.params.rule == "row-column"
    assert table.set("AVGS_RULE", 0, in_flight=False).accepted and table.params.rule == "min"


@pytest.mark.parametrize(("name", "value", "why"), [
    ("AVGS_LOCK_ALT", 20000.0, "above the maximum 10000 m"),
    ("AVGS_LOCK_ALT", -1.0, "below the minimum 0 m"),
    ("AVGS_LOCK_ALT", 2000.0, "must be below activation_alt_m"),   # the dataclass's own cross-check
    ("AVGS_LOCK_ALT", math.nan, "not a number"),
    ("AVGS_LOCK_ALT", None, "not a number"),
    ("AVGS_STEER", 2, "neither 0 nor 1"),
    ("AVGS_HYST", 0.5 + 10, "above the maximum 10"),
    ("AVGS_GRID_ROWS", 2.5, "not an integer"),
    ("AVGS_FOM", 7, "not one of 0 digital, 1 lab, 2 gradient"),
])
def test_a_set_outside_the_limits_is_refused_and_says_why(name: str, value: float | None, why: str) -> None:
    table = guidance_param_table(GuidanceParams())
    before = table.get(name=name)
    result = table.set(name, value, in_flight=False)
    assert result.refusal is SetRefusal.INVALID and why in result.why and name in result.why
    assert result.value == before and table.params == GuidanceParams() and table.take_changes() == []


def test_a_grid_whose_scores_would_not_fit_one_message_is_refused() -> None:
    table = guidance_param_table(GuidanceParams())
    assert table.set("AVGS_GRID_ROWS", 15, in_flight=False).accepted  # 15 x 3 = 45 scores: fits
    assert table.set("AVGS_GRID_COLS", 4, in_flight=False).refusal is SetRefusal.INVALID  # 60 do not
    table = guidance_param_table(GuidanceParams(grid=(7, 7)))  # 49 scores: fits
    result = table.set("AVGS_GRID_COLS", 8, in_flight=False)  # 56 would make the executive's Scores raise
    assert result.refusal is SetRefusal.INVALID and "at most 54" in result.why and table.params.grid == (7, 7)
    assert table.set("AVGS_GRID_COLS", 7, in_flight=False).accepted


def test_what_may_not_change_in_flight_is_refused_in_flight_only() -> None:
    table = guidance_param_table(GuidanceParams())
    grounded = [s.name for s in table.specs if not s.in_flight]
    assert {"AVGS_GRID_ROWS", "AVGS_SFV", "AVGS_FOM", "AVGS_CV_ALT"} <= set(grounded)
    result = table.set("AVGS_SFV", 10.0, in_flight=True)
    assert result.refusal is SetRefusal.IN_FLIGHT and "cannot change in flight" in result.why
    assert table.params.sfv_full_deg == 20.0
    assert table.set("AVGS_SFV", 10.0, in_flight=False).accepted and table.params.sfv_full_deg == 10.0
    assert table.set("AVGS_HYST", 0.2, in_flight=True).accepted  # a tuning of decisions being taken


def test_read_only_and_unknown_parameters_are_refused() -> None:
    table = vehicle_param_table(VehicleLinkParams())
    steer = table.set("SIM_GCS_STEER", 1, in_flight=False)
    assert steer.refusal is SetRefusal.READ_ONLY and table.params.gcs_steering is False
    assert table.set("SIM_FSW_COMPID", 42, in_flight=False).refusal is SetRefusal.READ_ONLY
    unknown = table.set("AVGS_LOCK_ALT", 1.0, in_flight=False)
    assert unknown.refusal is SetRefusal.UNKNOWN and unknown.value is None


def test_integers_travel_bytewise_and_a_cast_is_understood() -> None:
    for value in (0, 1, 3, 100, 4096, -1, -(1 << 20)):
        raw = to_wire(value, ParamType.INT32)
        assert struct.pack("<f", raw) == struct.pack("<i", value)  # the integer's own bytes
        assert from_wire(raw, INT32) == value
    assert from_wire(3.0, INT32) == 3 and from_wire(1.0, INT8) == 1  # C-cast senders (ArduPilot's convention)
    assert from_wire(to_wire(1, ParamType.INT8), INT8) == 1
    assert from_wire(struct.unpack("<f", struct.pack("<I", 0xFF))[0], INT8) == -1  # an INT8 sign-extended
    assert from_wire(2.5, REAL32) == 2.5
    assert from_wire(math.inf, REAL32) is None and from_wire(math.nan, REAL32) is None
    assert from_wire(1.0, 10) is None and from_wire(1.0, 8) is None  # REAL64, INT64: not served


def test_a_spec_with_a_name_mavlink_cannot_carry_is_refused() -> None:
    with pytest.raises(ValueError, match="1 to 16"):
        spec("AVGS_THIS_NAME_IS_TOO_LONG", "lock_alt_m", ParamType.REAL32, in_flight=True)
    with pytest.raises(ValueError, match="no field"):
        ParamTable(GuidanceParams(), [spec("AVGS_X", "no_such_field", ParamType.REAL32, in_flight=True)])
