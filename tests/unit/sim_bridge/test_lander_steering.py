"""Steering by bias velocity: the touchdown point moves by its integral, at a propellant cost."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.lander import (
    Lander,
    LanderParams,
    LanderState,
    flat_ground,
    nominal_propellant_at,
    propellant_used_kg,
    radar_altitude_m,
    state_on_contour,
    step,
)
from sim_bridge.lander.wind import wind_step

PARAMS = LanderParams()
GROUND = flat_ground(0.0)


def _fly(bias_fn, seed: int = 5) -> LanderState:  # type: ignore[no-untyped-def]
    lander = Lander.at_ignition(PARAMS, GROUND, seed=seed)
    return lander.fly(bias_fn, cycle_s=1.0)


def _window(b: tuple[float, float], t0: float, t1: float):  # type: ignore[no-untyped-def]
    return lambda s: b if t0 <= s.t_s < t1 else None


@pytest.fixture(scope="module")
def unsteered() -> LanderState:
    return _fly(None)


@pytest.mark.parametrize("bias", [(0.0, 4.0), (0.0, -4.0), (-3.0, 3.0)])
def test_constant_bias_moves_touchdown_by_its_integral(unsteered: LanderState,
                                                       bias: tuple[float, float]) -> None:
    steered = _fly(_window(bias, 2.0, 20.0))
    assert unsteered.touchdown is not None and steered.touchdown is not None
    moved = np.subtract(steered.touchdown.pos_ned_m[:2], unsteered.touchdown.pos_ned_m[:2])
    integral = np.asarray(bias) * 18.0
    assert np.linalg.norm(moved - integral) < 0.1 * np.linalg.norm(integral), (moved, integral)
    # Across the initial motion (north) or against it, steering costs propellant.
    if bias[1] != 0.0 or bias[0] < 0.0:
        assert propellant_used_kg(steered, PARAMS) > propellant_used_kg(unsteered, PARAMS) + 0.01
    assert abs(steered.touchdown.vertical_speed_mps - 2.4) < 0.1
    assert steered.touchdown.horizontal_speed_mps < 0.1


def test_linearly_decaying_bias_divert_and_its_cost(unsteered: LanderState) -> None:
    """The paper's steering law: v0 (1 - t/T), v0 = 2 D / T; 60 m east from 5 s on."""
    dist, t0, t_go = 60.0, 5.0, 28.0
    v0 = 2.0 * dist / t_go

    def bias(s: LanderState) -> tuple[float, float] | None:
        if not t0 <= s.t_s < t0 + t_go:
            return None
        return (0.0, v0 * (t0 + t_go - s.t_s) / t_go)

    steered = _fly(bias)
    assert unsteered.touchdown is not None and steered.touchdown is not None
    moved_e = steered.touchdown.pos_ned_m[1] - unsteered.touchdown.pos_ned_m[1]
    # Held for each 1 s cycle at its start value, the bias integrates to a little more than D.
    held = sum(v0 * (t_go - k) / t_go for k in range(int(t_go)))
    assert moved_e == pytest.approx(held, rel=0.1)
    extra = propellant_used_kg(steered, PARAMS) - propellant_used_kg(unsteered, PARAMS)
    assert 0.02 < extra < 1.54  # the paper: at most 3.4 lb more to go anywhere in the first view


def test_bias_is_dropped_near_the_ground() -> None:
    """A bias held to the end is faded out before the constant-velocity phase."""
    steered = _fly(lambda s: (0.0, 5.0))
    td = steered.touchdown
    assert td is not None
    assert td.horizontal_speed_mps < 0.1
    assert abs(td.vertical_speed_mps - 2.4) < 0.1


def test_bias_change_is_rate_limited_and_attitude_rate_respected() -> None:
    rng = np.random.default_rng(4)
    lander = Lander(PARAMS, GROUND, rng)
    s, wind = lander.state, lander.wind
    rates, bias_steps, thrusts = [], [], []
    prev_b = s.bias_applied_ne_mps
    while not s.landed:
        t = s.t_s
        cmd = (15.0 if int(t / 3) % 2 == 0 else -15.0, 10.0 if int(t / 5) % 2 == 0 else -10.0)
        s = step(s, cmd, wind, PARAMS, PARAMS.dt_s, GROUND)
        if s.landed:
            break
        rates.append(math.degrees(math.hypot(*s.omega_body_rps[:2])))
        if radar_altitude_m(s, PARAMS, GROUND) > PARAMS.contour.const_velocity_alt_m + 1.0:
            bias_steps.append(math.dist(s.bias_applied_ne_mps, prev_b) / PARAMS.dt_s)
        thrusts.append(s.engine_thrust_n)
        prev_b = s.bias_applied_ne_mps
        wind = wind_step(wind, PARAMS.wind, PARAMS.dt_s, rng)
    f = np.asarray(thrusts)
    assert f.min() >= PARAMS.engine_min_thrust_n - 1e-9
    assert f.max() <= PARAMS.engine_max_thrust_n + 1e-9
    assert f.sum(axis=1).min() >= 3 * 400.0 - 1e-6 and f.sum(axis=1).max() <= 3 * 2838.0 + 1e-6
    assert max(rates) <= PARAMS.max_rate_dps * (1 + 1e-6)
    # The applied bias is what the thrust achieved: within its limit but for attitude transients.
    assert np.percentile(bias_steps, 99) <= PARAMS.bias_max_accel_mps2 * 1.15
    assert max(bias_steps) <= PARAMS.bias_max_accel_mps2 * 1.5
    assert s.touchdown is not None and s.touchdown.horizontal_speed_mps < 0.2


def test_state_on_contour_starts_where_asked() -> None:
    s = state_on_contour(700.0, (30.0, -40.0), heading_deg=90.0, flight_path_angle_deg=10.0,
                         params=PARAMS)
    assert radar_altitude_m(s, PARAMS, GROUND) == pytest.approx(700.0)
    assert s.pos_ned_m[:2] == (30.0, -40.0)
    speed = math.dist(s.vel_ned_mps, (0.0, 0.0, 0.0))
    assert speed == pytest.approx(PARAMS.contour.reference_speed_mps(700.0))
    assert s.vel_ned_mps[1] > 0.0 and abs(s.vel_ned_mps[0]) < 1e-9  # heading east
    assert math.degrees(math.atan2(s.vel_ned_mps[1], s.vel_ned_mps[2])) == pytest.approx(10.0)
    # Mass as on the nominal descent at that altitude.
    assert s.propellant_kg == pytest.approx(nominal_propellant_at(700.0, PARAMS))
    assert 60.0 < s.propellant_kg < 80.0
    # Flown from there it lands on the contour's constant-velocity phase.
    final = Lander(PARAMS, GROUND, np.random.default_rng(0), s).fly()
    assert final.touchdown is not None
    assert abs(final.touchdown.vertical_speed_mps - 2.4) < 0.1
    # And its propellant at touchdown is close to the nominal descent's.
    assert propellant_used_kg(final, PARAMS) == pytest.approx(57.4, abs=1.5)


def test_state_on_contour_refuses_nonsense() -> None:
    from sim_bridge.errors import SimError

    with pytest.raises(SimError):
        state_on_contour(-5.0, params=PARAMS)
    with pytest.raises(SimError):
        state_on_contour(500.0, params=PARAMS, propellant_kg=200.0)
