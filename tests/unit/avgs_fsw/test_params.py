"""Parameters: unknown keys, types and ranges are refused with the key named."""

from dataclasses import dataclass

import pytest

from avgs_fsw.errors import ParamError
from avgs_fsw.params import (
    describe,
    from_mapping,
    param,
    parse_overrides,
    to_mapping,
    with_overrides,
)


@dataclass(frozen=True, slots=True)
class Sun:
    elevation_deg: float = param(30.0, unit="deg", min=0.0, max=90.0)


@dataclass(frozen=True, slots=True)
class Scene:
    size_m: float = param(100.0, unit="m", min=1.0)
    seed_count: int = param(3, min=0)
    kind: str = param("rocks", choices=("rocks", "craters"))
    band_hz: tuple[float, float] = param((30.0, 9e3), unit="Hz", min=0.0)
    sun: Sun = param(Sun())
    label: str | None = param(None)


def test_defaults_round_trip() -> None:
    s = Scene()
    assert from_mapping(Scene, to_mapping(s)) == s


def test_unknown_key_names_key_and_known_ones() -> None:
    with pytest.raises(ParamError, match=r"scene\.colour: unknown parameter .*size_m"):
        from_mapping(Scene, {"colour": 1}, where="scene")


def test_out_of_range_names_key_unit_and_limit() -> None:
    with pytest.raises(ParamError, match=r"sun\.elevation_deg: 95\.0 deg is above the maximum 90\.0 deg"):
        from_mapping(Scene, {"sun": {"elevation_deg": 95}})


def test_wrong_type_and_choice() -> None:
    with pytest.raises(ParamError, match="seed_count: expected an integer"):
        from_mapping(Scene, {"seed_count": "many"})
    with pytest.raises(ParamError, match="kind: 'dunes' is not one of rocks, craters"):
        from_mapping(Scene, {"kind": "dunes"})
    with pytest.raises(ParamError, match="size_m: expected a finite number"):
        from_mapping(Scene, {"size_m": "nan"})


def test_overrides_from_strings() -> None:
    s = with_overrides(Scene(), ["size_m=50", "sun.elevation_deg=10", "band_hz=1,2", "label=x"])
    assert s.size_m == 50.0 and s.sun.elevation_deg == 10.0 and s.band_hz == (1.0, 2.0)
    assert s.label == "x"
    with pytest.raises(ParamError, match="expected key=value"):
        parse_overrides(["size_m"])
    with pytest.raises(ParamError, match=r"band_hz: -1\.0 Hz is below the minimum"):
        with_overrides(Scene(), ["band_hz=-1,2"])


def test_describe_lists_nested_keys() -> None:
    keys = [row[0] for row in describe(Scene)]
    assert "sun.elevation_deg" in keys and "size_m" in keys
