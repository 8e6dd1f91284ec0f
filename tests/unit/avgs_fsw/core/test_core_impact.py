"""Impact prediction against an independent, high-accuracy integration of the same gravity turn."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.impact import bias_free_velocity, predict_impact
from avgs_fsw.errors import InputError

CONTOUR = DescentContour()


def reference(alt_m: float, speed_mps: float, psi_deg: float, contour: DescentContour = CONTOUR,
              accel_limits: tuple[float, float] = (0.0, math.inf)) -> tuple[float, float]:
    """(downrange_m, time_to_cv_s) from DOP853 on the Cartesian form (thrust opposite velocity)."""
    g = contour.gravity_mps2

    def f(_t: float, y: np.ndarray) -> list[float]:
        _x, z, vx, vz = y
        v = math.hypot(vx, vz)
        psi = math.atan2(vx, -vz)
        a = contour.thrust_accel_mps2(v, psi, z, *accel_limits)
        return [vx, vz, -a * vx / v, -a * vz / v - g]

    def reach_cv(_t: float, y: np.ndarray) -> float:
        return float(y[1] - contour.const_velocity_alt_m)

    reach_cv.terminal = True  # type: ignore[attr-defined]
    reach_cv.direction = -1  # type: ignore[attr-defined]
    p = math.radians(psi_deg)
    sol = solve_ivp(f, (0.0, 2000.0), [0.0, alt_m, speed_mps * math.sin(p), -speed_mps * math.cos(p)],
                    method="DOP853", rtol=1e-10, atol=1e-9, events=reach_cv)
    assert sol.t_events[0].size == 1
    return float(sol.y_events[0][0][0]), float(sol.t_events[0][0])


def state(alt_m: float, speed_mps: float, psi_deg: float, heading_deg: float = 0.0,
          pos_ne: tuple[float, float] = (0.0, 0.0)) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    p, h = math.radians(psi_deg), math.radians(heading_deg)
    vh = speed_mps * math.sin(p)
    return ((pos_ne[0], pos_ne[1], -alt_m), (vh * math.cos(h), vh * math.sin(h), speed_mps * math.cos(p)))


# (alt_m, speed_mps, psi_deg, tolerance_m): on the contour, off it (fast, slow: thrust clipped
# at zero), steep and shallow, from the activation altitude down to just above the CV phase.
CASES = [
    (1000.0, 60.0, 30.0, 0.5),
    (1000.0, 60.0, 60.0, 0.5),
    (1000.0, 75.0, 40.0, 0.5),
    (1000.0, 40.0, 20.0, 0.5),
    (1000.0, 10.0, 80.0, 0.5),
    (700.0, 55.0, 25.0, 0.3),
    (500.0, 45.0, 20.0, 0.2),
    (100.0, 20.0, 10.0, 0.05),
    (30.0, 6.0, 5.0, 0.02),
    (16.0, 3.0, 3.0, 0.01),
]


@pytest.mark.parametrize(("alt", "speed", "psi", "tol"), CASES)
def test_impact_matches_independent_integration(alt: float, speed: float, psi: float, tol: float) -> None:
    r_ref, t_ref = reference(alt, speed, psi)
    heading = 35.0
    pos, vel = state(alt, speed, psi, heading, pos_ne=(100.0, -50.0))
    pred = predict_impact(pos, vel, alt, CONTOUR)
    h = math.radians(heading)
    want = (100.0 + r_ref * math.cos(h), -50.0 + r_ref * math.sin(h))
    assert math.dist(pred.impact_ne_m, want) < tol
    assert pred.downrange_m == pytest.approx(r_ref, abs=tol)
    assert pred.time_to_cv_s == pytest.approx(t_ref, abs=0.02)
    assert pred.time_to_go_s == pytest.approx(t_ref + CONTOUR.const_velocity_alt_m / CONTOUR.const_speed_mps,
                                              abs=0.02)
    assert pred.heading_rad == pytest.approx(h)


def test_engine_limits_enter_the_prediction() -> None:
    limits = (1.5, 4.5)  # too weak to hold the contour: the lander falls fast and goes further
    r_ref, t_ref = reference(1000.0, 60.0, 30.0, accel_limits=limits)
    pos, vel = state(1000.0, 60.0, 30.0)
    pred = predict_impact(pos, vel, 1000.0, CONTOUR, accel_limits_mps2=limits)
    unlimited = predict_impact(pos, vel, 1000.0, CONTOUR)
    assert pred.downrange_m == pytest.approx(r_ref, abs=0.5)
    assert pred.time_to_cv_s == pytest.approx(t_ref, abs=0.05)  # the clipped law has kinks
    assert abs(pred.downrange_m - unlimited.downrange_m) > 5.0


def test_other_contour_parameters_are_used() -> None:
    contour = DescentContour(top_speed_mps=80.0, decel_mps2=2.0, const_velocity_alt_m=20.0,
                             const_speed_mps=3.0, speed_gain_per_s=0.5)
    r_ref, t_ref = reference(900.0, 70.0, 35.0, contour=contour)
    pos, vel = state(900.0, 70.0, 35.0)
    pred = predict_impact(pos, vel, 900.0, contour)
    assert pred.downrange_m == pytest.approx(r_ref, abs=0.5)
    assert pred.time_to_go_s == pytest.approx(t_ref + 20.0 / 3.0, abs=0.02)


def test_vertical_descent_lands_right_below() -> None:
    pred = predict_impact((12.0, -7.0, -800.0), (0.0, 0.0, 55.0), 800.0, CONTOUR)
    assert pred.impact_ne_m == (12.0, -7.0)
    assert pred.downrange_m == 0.0
    assert pred.heading_rad == 0.0
    nearly = predict_impact((12.0, -7.0, -800.0), (1e-7, 1e-7, 55.0), 800.0, CONTOUR)
    assert math.dist(nearly.impact_ne_m, (12.0, -7.0)) < 1e-4


def test_at_rest_falls_straight_down() -> None:
    pred = predict_impact((3.0, 4.0, -200.0), (0.0, 0.0, 0.0), 200.0, CONTOUR)
    assert pred.impact_ne_m == (3.0, 4.0)
    assert pred.time_to_cv_s > 0.0
    slow = predict_impact((3.0, 4.0, -200.0), (0.2, 0.1, -0.1), 200.0, CONTOUR)  # drifting below rest speed
    assert slow.impact_ne_m == (3.0, 4.0)


def test_below_the_constant_velocity_altitude() -> None:
    pred = predict_impact((5.0, 6.0, -12.0), (1.0, 0.5, 2.4), 12.0, CONTOUR)
    assert pred.impact_ne_m == (5.0, 6.0)
    assert pred.time_to_cv_s == 0.0
    assert pred.time_to_go_s == pytest.approx(12.0 / CONTOUR.const_speed_mps)
    assert predict_impact((5.0, 6.0, 0.0), (0.0, 0.0, 0.0), 0.0, CONTOUR).time_to_go_s == 0.0


def test_altitude_is_above_the_ground_not_the_datum() -> None:
    # Ground 300 m above the datum: the vehicle at NED z -1300 is 1000 m up.
    a = predict_impact((0.0, 0.0, -1300.0), (30.0, 0.0, 52.0), 1000.0, CONTOUR)
    b = predict_impact((0.0, 0.0, -1000.0), (30.0, 0.0, 52.0), 1000.0, CONTOUR)
    assert a.impact_ne_m == b.impact_ne_m


def test_climbing_is_refused() -> None:
    with pytest.raises(InputError, match="climbing"):
        predict_impact((0.0, 0.0, -500.0), (20.0, 0.0, -3.0), 500.0, CONTOUR)


@pytest.mark.parametrize("bad", [
    dict(vel=(math.nan, 0.0, 10.0)),
    dict(alt=math.inf),
    dict(step=0.0),
])
def test_bad_input_is_refused(bad: dict[str, object]) -> None:
    vel = bad.get("vel", (1.0, 0.0, 10.0))
    alt = bad.get("alt", 100.0)
    step = bad.get("step", 0.5)
    with pytest.raises(InputError):
        predict_impact((0.0, 0.0, -100.0), vel, alt, CONTOUR, step_s=step)  # type: ignore[arg-type]


def test_path_for_plots() -> None:
    pos, vel = state(1000.0, 60.0, 30.0, heading_deg=90.0)
    pred = predict_impact(pos, vel, 1000.0, CONTOUR, keep_path=True)
    ts = [p[0] for p in pred.path]
    assert ts == sorted(ts) and ts[0] == 0.0
    assert len(pred.path) >= 25  # about one sample a second of a 32 s descent
    assert pred.path[-1] == (pred.time_to_go_s, *pred.impact_ne_m, 0.0)
    assert pred.path[-2][3] == CONTOUR.const_velocity_alt_m
    alts = [p[3] for p in pred.path]
    assert alts == sorted(alts, reverse=True)
    easts = [p[2] for p in pred.path]
    assert easts == sorted(easts)  # heading east: east grows monotonically
    assert predict_impact(pos, vel, 1000.0, CONTOUR).path == ()


def test_bias_free_velocity() -> None:
    assert bias_free_velocity((10.0, -2.0, 30.0), (3.0, -4.0)) == (7.0, 2.0, 30.0)
    assert bias_free_velocity((10.0, -2.0, 30.0), None) == (10.0, -2.0, 30.0)
