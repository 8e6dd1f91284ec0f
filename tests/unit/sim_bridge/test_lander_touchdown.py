"""The touchdown judge: one reason for every limit violated, safe only when none is."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from sim_bridge.errors import SimError
from sim_bridge.lander import (
    Lander,
    LanderParams,
    Touchdown,
    TouchdownLimits,
    TouchdownReport,
    flat_ground,
    initial_state,
    judge_touchdown,
)
from sim_bridge.surface.model import Surface


@dataclass(frozen=True)
class _Metrics:
    slope_deg: float
    max_obstacle_m: float


def _metrics(slope: float, obstacle: float):  # type: ignore[no-untyped-def]
    calls = []

    def fn(surface, north_m, east_m, params):  # type: ignore[no-untyped-def]
        calls.append((north_m, east_m, params))
        return _Metrics(slope, obstacle)

    fn.calls = calls  # type: ignore[attr-defined]
    return fn


SURFACE = Surface(np.zeros((101, 101), np.float32), np.ones((101, 101), np.float32), 1.0, (-50.0, -50.0))


def _td(vz: float = 2.4, vh: float = 0.0, north: float = 3.0, east: float = -4.0,
        propellant: float = 27.0) -> Touchdown:
    return Touchdown(t_us=40_000_000, pos_ned_m=(north, east, -0.8), vel_ned_mps=(vh, 0.0, vz),
                     q_wxyz=(1.0, 0.0, 0.0, 0.0), ground_height_m=0.0, propellant_kg=propellant)


def test_safe_touchdown_has_no_reasons() -> None:
    fn = _metrics(2.0, 0.10)
    r = judge_touchdown(_td(), SURFACE, metrics_fn=fn, hazard_params="hp")
    assert isinstance(r, TouchdownReport)
    assert r.verdict == "safe" and r.safe and r.reasons == ()
    assert (r.north_m, r.east_m) == (3.0, -4.0)
    assert r.vertical_speed_mps == 2.4 and r.horizontal_speed_mps == 0.0
    assert (r.slope_deg, r.max_obstacle_m) == (2.0, 0.10)
    assert fn.calls == [(3.0, -4.0, "hp")]  # judged at the touchdown point with the given params
    assert r.summary() == {"x_m": 3.0, "y_m": -4.0, "vertical_speed_mps": 2.4,
                           "horizontal_speed_mps": 0.0, "slope_deg": 2.0, "max_obstacle_m": 0.10}


@pytest.mark.parametrize(("td", "slope", "obstacle", "expected"), [
    (_td(vz=3.5), 2.0, 0.1, ["vertical speed 3.50 m/s > 3.00 m/s"]),
    (_td(vh=1.4), 2.0, 0.1, ["horizontal speed 1.40 m/s > 1.00 m/s"]),
    (_td(), 21.3, 0.1, ["slope 21.3 deg > 10.0 deg"]),
    (_td(), 2.0, 0.31, ["obstacle 0.31 m > 0.22 m"]),
    (_td(north=80.0), 2.0, 0.1, ["outside the surface at north 80.0 m, east -4.0 m"]),
    (_td(propellant=0.0), 2.0, 0.1, ["propellant exhausted before touchdown"]),
])
def test_each_limit_gives_its_reason(td: Touchdown, slope: float, obstacle: float,
                                     expected: list[str]) -> None:
    r = judge_touchdown(td, SURFACE, metrics_fn=_metrics(slope, obstacle))
    assert r.verdict == "unsafe"
    assert list(r.reasons) == expected


def test_every_violated_limit_is_named() -> None:
    r = judge_touchdown(_td(vz=5.0, vh=2.0), SURFACE, metrics_fn=_metrics(30.0, 1.0))
    assert r.verdict == "unsafe"
    assert len(r.reasons) == 4
    assert [x.split()[0] for x in r.reasons] == ["vertical", "horizontal", "slope", "obstacle"]


def test_limits_are_configurable() -> None:
    lim = TouchdownLimits(vertical_speed_limit_mps=2.0, obstacle_limit_m=0.5, slope_limit_deg=25.0)
    r = judge_touchdown(_td(), SURFACE, lim, metrics_fn=_metrics(21.3, 0.31))
    assert r.reasons == ("vertical speed 2.40 m/s > 2.00 m/s",)
    assert judge_touchdown(_td(), SURFACE, TouchdownLimits(), metrics_fn=_metrics(float("nan"), 0.0)
                           ).reasons == ("slope unknown",)


def test_judges_a_flown_landing_and_refuses_one_in_flight() -> None:
    p = LanderParams()
    lander = Lander.at_ignition(p, flat_ground(0.0), seed=1)
    with pytest.raises(SimError, match="not touched down"):
        judge_touchdown(lander.state, SURFACE, metrics_fn=_metrics(0.0, 0.0))
    lander.fly()
    big = Surface(np.zeros((11, 11), np.float32), np.ones((11, 11), np.float32), 100.0, (-500.0, -500.0))
    r = judge_touchdown(lander.state, big, metrics_fn=_metrics(0.0, 0.0))
    assert r.verdict == "safe", r.reasons
    assert r.vertical_speed_mps == pytest.approx(2.4, abs=0.1)
    assert r.propellant_kg == pytest.approx(p.propellant_kg - 57.4, abs=1.0)
    assert initial_state(p).touchdown is None


def test_default_metrics_come_from_the_hazard_truth() -> None:
    hazard = pytest.importorskip("sim_bridge.surface.hazard")
    r = judge_touchdown(_td(), SURFACE)
    m = hazard.footprint_metrics(SURFACE, 3.0, -4.0, hazard.HazardParams())
    assert (r.slope_deg, r.max_obstacle_m) == (pytest.approx(m.slope_deg), pytest.approx(m.max_obstacle_m))
    assert r.verdict == "safe"


def test_off_the_map_is_unsafe_with_the_real_hazard_truth() -> None:
    pytest.importorskip("sim_bridge.surface.hazard")
    r = judge_touchdown(_td(north=500.0), SURFACE)
    assert r.verdict == "unsafe"
    assert r.reasons[0].startswith("no hazard truth")
    assert r.reasons[-1] == "outside the surface at north 500.0 m, east -4.0 m"
    edge = judge_touchdown(_td(north=49.9), SURFACE)
    assert edge.reasons == ("footprint partly off the surface",)


def test_a_rock_under_the_footprint_is_named() -> None:
    pytest.importorskip("sim_bridge.surface.hazard")
    h = np.zeros((101, 101), np.float32)
    h[53, 46] = 0.31  # 0.31 m rock under the footprint centred at (3, -4)
    rocky = Surface(h, np.ones_like(h), 1.0, (-50.0, -50.0))
    r = judge_touchdown(_td(), rocky)
    assert r.verdict == "unsafe"
    assert len(r.reasons) == 1 and r.reasons[0].startswith("obstacle 0.")


def test_on_the_mirrored_world_a_touchdown_off_the_grid_is_judged_on_the_mirrored_ground() -> None:
    pytest.importorskip("sim_bridge.surface.hazard")
    h = np.zeros((101, 101), np.float32)
    h[53, 96] = 0.31  # a 0.31 m rock at north 3 m, east 46 m: 4 m inside the east edge (50 m)
    rocky = Surface(h, np.ones_like(h), 1.0, (-50.0, -50.0))
    mirrored = judge_touchdown(_td(north=3.0, east=54.0), rocky, mirror=True)  # its mirror image
    assert mirrored.verdict == "unsafe" and len(mirrored.reasons) == 1, mirrored.reasons
    assert mirrored.reasons[0].startswith("obstacle 0.")
    assert (mirrored.north_m, mirrored.east_m) == (3.0, 54.0)  # reported where it came down
    clear = judge_touchdown(_td(north=-20.0, east=58.0), rocky, mirror=True)
    assert clear.verdict == "safe", clear.reasons
    straddling = judge_touchdown(_td(north=-20.0, east=49.9), rocky, mirror=True)
    assert straddling.verdict == "safe", straddling.reasons
    # the grid alone: the same touchdowns are off it
    assert judge_touchdown(_td(north=-20.0, east=58.0), rocky).reasons[-1].startswith("outside the surface")
    assert judge_touchdown(_td(north=-20.0, east=49.9), rocky).reasons == ("footprint partly off the surface",)
