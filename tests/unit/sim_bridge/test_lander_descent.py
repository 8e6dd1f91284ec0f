"""The unguided calibrated Viking descent: time, propellant, touchdown speed, limits, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.lander import (
    InitialConditions,
    Lander,
    LanderParams,
    LanderState,
    advance,
    flat_ground,
    initial_state,
    propellant_used_kg,
    radar_altitude_m,
    step,
    wind_initial,
    wind_step,
)
from sim_bridge.lander.params import G0_MPS2

# Calibration targets (Viking facts) and the tolerances the model is held to.
TARGET_TIME_S, TIME_TOL_S = 40.0, 1.0
TARGET_PROPELLANT_KG, PROPELLANT_TOL_KG = 57.4, 1.0
TARGET_TOUCHDOWN_MPS, TOUCHDOWN_TOL_MPS = 2.4, 0.1

PARAMS = LanderParams()
GROUND = flat_ground(0.0)


def _trace(params: LanderParams, seed: int, bias: tuple[float, float] | None = None,
           conditions: InitialConditions | None = None) -> list[LanderState]:
    """Every physics step of a descent, flown with the pure step function."""
    rng = np.random.default_rng(seed)
    state = initial_state(params, conditions)
    wind = wind_initial(params.wind, rng)
    out = [state]
    while not state.landed and state.t_s < 200.0:
        state = step(state, bias, wind, params, params.dt_s, GROUND)
        wind = wind_step(wind, params.wind, params.dt_s, rng)
        out.append(state)
    return out


@pytest.fixture(scope="module")
def nominal() -> list[LanderState]:
    return _trace(PARAMS, seed=7)


def test_calibrated_unguided_descent(nominal: list[LanderState]) -> None:
    final = nominal[-1]
    assert final.landed and final.touchdown is not None
    td = final.touchdown
    assert abs(td.t_s - TARGET_TIME_S) < TIME_TOL_S
    assert abs(propellant_used_kg(final, PARAMS) - TARGET_PROPELLANT_KG) < PROPELLANT_TOL_KG
    assert abs(td.vertical_speed_mps - TARGET_TOUCHDOWN_MPS) < TOUCHDOWN_TOL_MPS
    assert td.horizontal_speed_mps < 0.1
    # It starts where Viking's engines lit: about 1.5 km up at 60 m/s.
    first = nominal[0]
    assert radar_altitude_m(first, PARAMS, GROUND) == pytest.approx(1500.0)
    assert math.dist(first.vel_ned_mps, (0.0, 0.0, 0.0)) == pytest.approx(60.0)


def test_descent_follows_the_contour(nominal: list[LanderState]) -> None:
    c = PARAMS.contour
    for s in nominal[::50]:
        alt = radar_altitude_m(s, PARAMS, GROUND)
        if s.landed or alt < 1.0:
            continue
        speed = math.dist(s.vel_ned_mps, (0.0, 0.0, 0.0))
        assert speed == pytest.approx(c.reference_speed_mps(alt), abs=1.5), alt
    # The last 15 m at the constant speed, straight down.
    low = [s for s in nominal if not s.landed and radar_altitude_m(s, PARAMS, GROUND) < 10.0]
    assert low and all(abs(s.vel_ned_mps[2] - c.const_speed_mps) < 0.05 for s in low)


def test_engine_thrust_within_limits_and_mass_flow(nominal: list[LanderState]) -> None:
    flying = [s for s in nominal if not s.landed]
    for s in flying:
        for f in s.engine_thrust_n:
            assert PARAMS.engine_min_thrust_n - 1e-9 <= f <= PARAMS.engine_max_thrust_n + 1e-9
        assert s.mass_kg == pytest.approx(PARAMS.dry_mass_kg + s.propellant_kg, abs=1e-9)
    # Propellant burnt over a step is thrust / (Isp g0) times the step.
    a, b = flying[1000], flying[1001]
    expected = b.thrust_n / (PARAMS.isp_s * G0_MPS2) * PARAMS.dt_s
    assert a.propellant_kg - b.propellant_kg == pytest.approx(expected, rel=1e-12)


def test_same_seed_same_descent_bit_for_bit(nominal: list[LanderState]) -> None:
    again = _trace(PARAMS, seed=7)
    assert again == nominal
    other = _trace(PARAMS, seed=8)
    assert other[-1].touchdown != nominal[-1].touchdown


def test_chunking_of_advance_does_not_change_the_bits() -> None:
    def fly(chunk_s: float) -> LanderState:
        lander = Lander.at_ignition(PARAMS, GROUND, seed=3)
        while not lander.landed:
            lander.advance(chunk_s, (0.0, 2.0))
        lander.advance_to(45.0)
        return lander.state

    one, quarter = fly(1.0), fly(0.25)
    assert one == quarter
    assert one.landed and one.t_s == pytest.approx(45.0)


def test_advance_matches_step_by_step(nominal: list[LanderState]) -> None:
    rng = np.random.default_rng(7)
    state = initial_state(PARAMS)
    wind = wind_initial(PARAMS.wind, rng)
    state, wind = advance(state, wind, 10.0, None, PARAMS, GROUND, rng)
    assert state == nominal[1000]


def test_a_whole_descent_lands() -> None:
    lander = Lander.at_ignition(PARAMS, GROUND, seed=1)
    lander.fly()
    assert lander.landed  # how fast is `avgs bench lander`'s to say, not a test's


def test_off_vertical_start_converges() -> None:
    """A steeper, faster start still ends on the constant-velocity phase."""
    cond = InitialConditions(alt_m=1200.0, speed_mps=70.0, flight_path_angle_deg=35.0, heading_deg=90.0)
    final = _trace(PARAMS, seed=2, conditions=cond)[-1]
    assert final.touchdown is not None
    assert abs(final.touchdown.vertical_speed_mps - 2.4) < 0.1
    assert final.touchdown.horizontal_speed_mps < 0.2
    assert final.touchdown.pos_ned_m[1] > 50.0  # carried east by the initial motion
