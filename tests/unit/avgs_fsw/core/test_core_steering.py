"""Steering: the linearly decaying bias, its displacement integral, its limits and its cost."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.impact import predict_impact
from avgs_fsw.core.steering import (
    BiasPlan,
    SteeringLimits,
    bias_at,
    delta_v_cost_mps,
    plan_bias,
    propellant_cost_kg,
    remaining_displacement,
)
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import from_mapping

LOOSE = SteeringLimits(max_bias_speed_mps=200.0, max_bias_accel_mps2=50.0, min_time_to_go_s=0.5)


def integrate(plan: BiasPlan, t_end: float | None = None, n: int = 20001) -> tuple[float, float]:
    t = np.linspace(0.0, plan.duration_s if t_end is None else t_end, n)
    b = np.array([bias_at(plan, float(x)) for x in t])
    return float(np.trapezoid(b[:, 0], t)), float(np.trapezoid(b[:, 1], t))


def test_displacement_integral_equals_the_request() -> None:
    plan = plan_bias((120.0, -45.0), 24.0, LOOSE)
    assert plan.limited_by is None and not plan.limited
    assert plan.v0_ne_mps == pytest.approx((2 * 120.0 / 24.0, 2 * -45.0 / 24.0))
    dn, de = integrate(plan)
    assert dn == pytest.approx(120.0, abs=1e-3)
    assert de == pytest.approx(-45.0, abs=1e-3)
    assert plan.achievable_ne_m == (120.0, -45.0)


@given(st.floats(-400, 400), st.floats(-400, 400), st.floats(1.0, 40.0))
def test_displacement_integral_property(dn: float, de: float, t: float) -> None:
    plan = plan_bias((dn, de), t, LOOSE)
    got = integrate(plan, n=2001)
    want = plan.achievable_ne_m
    assert got == pytest.approx(want, abs=1e-6 * (1.0 + abs(dn) + abs(de)))
    if plan.limited_by is None:
        assert want == (dn, de)


def test_bias_decays_to_zero_at_the_end() -> None:
    plan = plan_bias((50.0, 50.0), 10.0, LOOSE)
    assert bias_at(plan, 0.0) == plan.v0_ne_mps
    assert bias_at(plan, 5.0) == pytest.approx((plan.v0_ne_mps[0] / 2, plan.v0_ne_mps[1] / 2))
    assert bias_at(plan, 10.0) == (0.0, 0.0)
    assert bias_at(plan, 15.0) == (0.0, 0.0)
    assert bias_at(plan, -1.0) == plan.v0_ne_mps


def test_speed_limit() -> None:
    limits = SteeringLimits(max_bias_speed_mps=8.0, max_bias_accel_mps2=10.0)
    plan = plan_bias((300.0, 400.0), 20.0, limits)  # wants 50 m/s
    assert plan.limited_by == "speed" and plan.limited
    assert math.hypot(*plan.v0_ne_mps) == pytest.approx(8.0)
    assert plan.v0_ne_mps[1] / plan.v0_ne_mps[0] == pytest.approx(400.0 / 300.0)  # direction kept
    assert plan.achievable_ne_m == pytest.approx((0.5 * plan.v0_ne_mps[0] * 20.0, 0.5 * plan.v0_ne_mps[1] * 20.0))
    assert integrate(plan) == pytest.approx(plan.achievable_ne_m, abs=1e-3)
    assert plan.requested_ne_m == (300.0, 400.0)


def test_accel_limit() -> None:
    limits = SteeringLimits(max_bias_speed_mps=100.0, max_bias_accel_mps2=0.5)
    plan = plan_bias((0.0, -100.0), 10.0, limits)  # wants 20 m/s decaying at 2 m/s^2
    assert plan.limited_by == "accel"
    assert math.hypot(*plan.v0_ne_mps) / plan.duration_s == pytest.approx(0.5)
    assert plan.v0_ne_mps[1] < 0.0 and plan.v0_ne_mps[0] == 0.0
    assert plan.achievable_ne_m == pytest.approx((0.0, -25.0))


def test_too_little_time_gives_no_bias() -> None:
    limits = SteeringLimits(min_time_to_go_s=1.0)
    plan = plan_bias((10.0, 0.0), 0.5, limits)
    assert plan.v0_ne_mps == (0.0, 0.0) and plan.limited_by == "time"
    assert bias_at(plan, 0.0) == (0.0, 0.0)
    assert plan_bias((0.0, 0.0), 0.5, limits).limited_by is None
    assert plan_bias((10.0, 0.0), -3.0, limits).v0_ne_mps == (0.0, 0.0)


def test_zero_displacement() -> None:
    plan = plan_bias((0.0, 0.0), 20.0, LOOSE)
    assert plan.v0_ne_mps == (0.0, 0.0) and not plan.limited


def test_remaining_displacement_and_replanning_agree() -> None:
    # Re-planning the remaining displacement over the remaining time gives the same bias:
    # the 1 Hz re-plan does not fight a plan it is still on.
    plan = plan_bias((80.0, 30.0), 20.0, LOOSE)
    assert remaining_displacement(plan, 0.0) == pytest.approx(plan.achievable_ne_m)
    for t in (1.0, 7.5, 19.0):
        rem = remaining_displacement(plan, t)
        flown = integrate(plan, t_end=t)
        assert (flown[0] + rem[0], flown[1] + rem[1]) == pytest.approx((80.0, 30.0), abs=1e-3)
        again = plan_bias(rem, 20.0 - t, LOOSE)
        assert again.v0_ne_mps == pytest.approx(bias_at(plan, t))
    assert remaining_displacement(plan, 20.0) == (0.0, 0.0)


def test_bad_displacement_refused() -> None:
    with pytest.raises(InputError):
        plan_bias((math.nan, 0.0), 10.0, LOOSE)


def test_limits_are_parameters() -> None:
    lim = from_mapping(SteeringLimits, {"max_bias_speed_mps": 12, "max_bias_accel_mps2": "0.8"})
    assert lim == SteeringLimits(12.0, 0.8)
    with pytest.raises(ParamError, match="max_bias_speed_mps"):
        from_mapping(SteeringLimits, {"max_bias_speed_mps": -1.0})


def test_propellant_cost() -> None:
    zero = plan_bias((0.0, 0.0), 20.0, LOOSE)
    assert propellant_cost_kg(zero, 600.0, 225.0) == 0.0
    small = plan_bias((50.0, 0.0), 25.0, LOOSE)
    big = plan_bias((200.0, 0.0), 25.0, LOOSE)
    assert 0.0 < propellant_cost_kg(small, 600.0, 225.0) < propellant_cost_kg(big, 600.0, 225.0)
    # Starting from the bias already flown costs no set-up.
    assert delta_v_cost_mps(big, from_bias_ne_mps=big.v0_ne_mps) < delta_v_cost_mps(big)


def test_propellant_cost_is_of_the_papers_order() -> None:
    # Viking-like: 661 kg at ignition, Isp 225 s. A divert to the corner of a 20 deg scanned
    # field of view seen from 1000 m (176 m north and east), with the time to go of the
    # default contour from 1000 m. The paper found at most 3.4 lb (1.54 kg) for any point
    # of the first field of view.
    t_go = predict_impact((0.0, 0.0, -1000.0), (0.0, 0.0, 60.0), 1000.0, DescentContour()).time_to_cv_s
    half = 1000.0 * math.tan(math.radians(10.0))
    plan = plan_bias((half, half), t_go, SteeringLimits())
    assert not plan.limited
    kg = propellant_cost_kg(plan, 661.0, 225.0)
    assert 0.2 < kg < 1.54


def test_cost_inputs_checked() -> None:
    plan = plan_bias((10.0, 0.0), 10.0, LOOSE)
    with pytest.raises(InputError):
        propellant_cost_kg(plan, 0.0, 225.0)
    with pytest.raises(InputError):
        delta_v_cost_mps(plan, thrust_accel_mps2=0.0)
