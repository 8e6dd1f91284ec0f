"""Rigid-body physics of the lander: gravity, drag, attitude slews, rate limits, wind statistics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import quat_from_euler, quat_to_matrix
from avgs_fsw.errors import ParamError
from avgs_fsw.params import describe, with_overrides
from sim_bridge.lander import (
    LanderParams,
    LanderState,
    WindParams,
    WindState,
    flat_ground,
    footpad_positions_ned,
    initial_state,
    step,
    wind_initial,
    wind_step,
)
from sim_bridge.lander.params import G0_MPS2

GROUND = flat_ground(0.0)
CALM = WindState()


def _thrust_axis(state: LanderState) -> np.ndarray:
    return -quat_to_matrix(state.q_wxyz)[:, 2]


def test_engines_out_fall_with_gravity_and_drag() -> None:
    p = LanderParams(drag_area_m2=4.0, air_density_kgm3=0.02, scale_height_m=1e6)
    s0 = dataclasses.replace(initial_state(p), propellant_kg=0.0, mass_kg=p.dry_mass_kg)
    s1 = step(s0, None, CALM, p, 0.01, GROUND)
    assert s1.thrust_n == 0.0
    v = np.asarray(s0.vel_ned_mps)
    drag = 0.5 * 0.02 * math.exp(s0.pos_ned_m[2] / 1e6) * 4.0 * np.linalg.norm(v) * v / p.dry_mass_kg
    expected = v + (np.array([0.0, 0.0, p.gravity_mps2]) - drag) * 0.01
    assert np.allclose(s1.vel_ned_mps, expected, atol=1e-12)
    # No air: pure gravity.
    vac = LanderParams(drag_area_m2=0.0)
    s2 = step(dataclasses.replace(s0), None, CALM, vac, 0.01, GROUND)
    assert s2.vel_ned_mps[2] - s0.vel_ned_mps[2] == pytest.approx(vac.gravity_mps2 * 0.01, rel=1e-12)


def test_wind_pushes_through_drag() -> None:
    p = LanderParams(wind=WindParams(steady_ne_mps=(0.0, 20.0), gust_sigma_mps=0.0,
                                     gust_sigma_vertical_mps=0.0))
    s0 = dataclasses.replace(initial_state(p), vel_ned_mps=(0.0, 0.0, 0.0), propellant_kg=0.0,
                             mass_kg=p.dry_mass_kg)
    wind = wind_initial(p.wind, None)
    s1 = step(s0, None, wind, p, 0.01, GROUND)
    assert s1.vel_ned_mps[1] > 0.0  # dragged east, the way the wind blows


def test_attitude_slews_toward_the_command_within_rate_limit() -> None:
    """Start 40 deg off vertical in the constant-velocity phase: the body turns upright."""
    p = LanderParams(wind=WindParams(gust_sigma_mps=0.0, gust_sigma_vertical_mps=0.0))
    s = initial_state(p)
    s = dataclasses.replace(s, pos_ned_m=(0.0, 0.0, -(12.0 + p.pad_below_cg_m)),
                            vel_ned_mps=(0.0, 0.0, 2.4), q_wxyz=quat_from_euler(0.0, math.radians(40.0), 0.3))
    errs, rates, spreads = [], [], []
    for _ in range(400):
        s = step(s, None, CALM, p, p.dt_s, GROUND)
        if s.landed:
            break
        errs.append(math.degrees(math.acos(min(1.0, float(_thrust_axis(s)[2] * -1.0)))))
        rates.append(math.degrees(math.hypot(s.omega_body_rps[0], s.omega_body_rps[1])))
        spreads.append(max(s.engine_thrust_n) - min(s.engine_thrust_n))
    assert errs[0] > 35.0
    assert min(errs[:300]) < 5.0  # upright within 3 s
    assert max(rates) <= p.max_rate_dps * (1 + 1e-6)
    assert max(rates) > 0.9 * p.max_rate_dps  # and the slew used the rate it has
    assert max(spreads) > 50.0  # turned by differential throttling
    # Angular acceleration within its limit (engine lag and gyroscopic terms allowed 5 %).
    dw = np.diff(np.radians(rates)) / p.dt_s
    assert np.max(np.abs(dw)) <= math.radians(p.max_angular_accel_dps2) * 1.05


def test_roll_rate_is_held_by_rcs() -> None:
    p = LanderParams()
    s = dataclasses.replace(initial_state(p), omega_body_rps=(0.0, 0.0, 0.2))
    for _ in range(300):
        s = step(s, None, CALM, p, p.dt_s, GROUND)
    assert abs(s.omega_body_rps[2]) < 0.01


def test_footpads_form_the_viking_triangle() -> None:
    p = LanderParams()
    s = dataclasses.replace(initial_state(p), q_wxyz=(1.0, 0.0, 0.0, 0.0), pos_ned_m=(5.0, 6.0, -10.0))
    pads = np.asarray(footpad_positions_ned(s, p))
    sides = [np.linalg.norm(pads[i] - pads[(i + 1) % 3]) for i in range(3)]
    assert sides == pytest.approx([2.217] * 3, abs=0.01)  # 1.28 m circumradius, 2.21 m sides
    assert np.allclose(pads[:, 2], -10.0 + p.pad_below_cg_m)


def test_touchdown_on_the_lowest_pad_over_sloping_ground() -> None:
    """Ground rising to the north: the north-most pad touches first, above the datum."""
    p = LanderParams(wind=WindParams(gust_sigma_mps=0.0, gust_sigma_vertical_mps=0.0))

    def ramp(n: float, e: float) -> float:
        return 0.2 * n

    s = dataclasses.replace(initial_state(p), pos_ned_m=(0.0, 0.0, -5.0), vel_ned_mps=(0.0, 0.0, 2.4),
                            q_wxyz=(1.0, 0.0, 0.0, 0.0))
    while not s.landed:
        s = step(s, None, CALM, p, p.dt_s, ramp)
    td = s.touchdown
    assert td is not None
    assert td.ground_height_m > 0.05
    pads = footpad_positions_ned(dataclasses.replace(s, pos_ned_m=td.pos_ned_m, q_wxyz=td.q_wxyz), p)
    depths = [pad[2] + ramp(pad[0], pad[1]) for pad in pads]
    assert max(depths) == pytest.approx(0.0, abs=0.03)  # interpolated to the contact instant


def test_gusts_are_stationary_with_their_sigma() -> None:
    wp = WindParams(gust_sigma_mps=3.0, gust_sigma_vertical_mps=1.0, gust_time_constant_s=2.0)
    rng = np.random.default_rng(11)
    w = wind_initial(wp, rng)
    samples = []
    for i in range(60000):
        w = wind_step(w, wp, 0.05, rng)
        if i % 20 == 0:
            samples.append(w.gust_ned_mps)
    a = np.asarray(samples)
    assert np.std(a[:, 0]) == pytest.approx(3.0, rel=0.1)
    assert np.std(a[:, 2]) == pytest.approx(1.0, rel=0.1)
    # Correlated over the time constant: lag-1 s autocorrelation about exp(-1/2).
    x = a[:, 1]
    r = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert r == pytest.approx(math.exp(-0.5), abs=0.05)


def test_params_are_checked_and_overridable() -> None:
    p = with_overrides(LanderParams(), ["contour.decel_mps2=3.0", "wind.gust_sigma_mps=1.5", "isp_s=230"])
    assert p.contour.decel_mps2 == 3.0 and p.wind.gust_sigma_mps == 1.5 and p.isp_s == 230.0
    with pytest.raises(ParamError, match="max_rate_dps"):
        with_overrides(LanderParams(), ["max_rate_dps=1000"])
    with pytest.raises(ParamError, match="engine_max_thrust_n"):
        LanderParams(engine_min_thrust_n=3000.0)
    keys = [row[0] for row in describe(LanderParams)]
    assert "contour.decel_mps2" in keys and "wind.gust_time_constant_s" in keys
    assert LanderParams().wet_mass_kg == pytest.approx(661.0)
    assert LanderParams().max_thrust_n == pytest.approx(3 * 2838.0)
    assert G0_MPS2 == pytest.approx(9.80665)
