"""Batched gust draws: many physics steps at once give the bits of one step at a time.

`advance` runs its steps with the gust normals drawn in batches; flying the same
descent with `step` and `wind_step` one step at a time must end in the same
state, the same gusts and the same generator, touchdown included.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_bridge.errors import SimError
from sim_bridge.lander import (
    LanderParams,
    WindParams,
    advance,
    initial_state,
    state_on_contour,
    step,
    wind_step,
)
from sim_bridge.lander.wind import Gusts, WindState, wind_initial, wind_steps
from sim_bridge.surface.model import Surface


def _ground() -> Surface:
    rng = np.random.default_rng(3)
    h = (rng.normal(0.0, 0.3, (120, 120)) + np.linspace(0.0, 4.0, 120)[None, :]).astype(np.float32)
    return Surface(h, np.ones(h.shape, np.float32), 0.5, (-30.0, -30.0))


def test_advance_equals_one_step_at_a_time_through_touchdown() -> None:
    params = LanderParams()
    ground = _ground()
    height = ground.mirrored_height_at
    start = state_on_contour(40.0, (1.0, -2.0), heading_deg=30.0, params=params,
                             ground_height_m=height(1.0, -2.0))
    a_rng, b_rng = np.random.default_rng(9), np.random.default_rng(9)
    wind_a = wind_initial(params.wind, a_rng)
    wind_b = wind_initial(params.wind, b_rng)
    a, b = start, start
    t_s = 0.0
    while t_s < 30.0:  # well past touchdown, so the steps after it draw their gusts too
        t_s += 0.37  # a step count per call that does not divide the batch size
        a, wind_a = advance(a, wind_a, t_s, (0.4, -0.2), params, height, a_rng)
        end_us = round(t_s * 1e6)
        while b.t_us < end_us:
            dt_us = min(round(params.dt_s * 1e6), end_us - b.t_us)
            b = step(b, (0.4, -0.2), wind_b, params, dt_us * 1e-6, height)
            wind_b = wind_step(wind_b, params.wind, dt_us * 1e-6, b_rng)
        assert a == b and wind_a == wind_b, t_s
        assert a_rng.bit_generator.state == b_rng.bit_generator.state, t_s
    assert a.landed and a.touchdown is not None


def test_long_runs_draw_in_batches_and_stop_where_single_draws_do() -> None:
    wp = WindParams(gust_sigma_mps=3.0, gust_sigma_vertical_mps=1.0)
    for steps in (1, 255, 256, 257, 1000):
        a_rng, b_rng = np.random.default_rng(steps), np.random.default_rng(steps)
        w = WindState((0.5, -1.0, 0.2))
        got = wind_steps(w, wp, 0.01, a_rng, steps)
        want = w
        for _ in range(steps):
            want = wind_step(want, wp, 0.01, b_rng)
        assert got == want and a_rng.bit_generator.state == b_rng.bit_generator.state


def test_no_gusts_draw_nothing() -> None:
    calm = WindParams(gust_sigma_mps=0.0, gust_sigma_vertical_mps=0.0)
    rng = np.random.default_rng(1)
    before = rng.bit_generator.state
    w = WindState((1.0, 2.0, 3.0))
    assert wind_steps(w, calm, 0.01, rng, 50) == w and rng.bit_generator.state == before
    params = dataclasses.replace(LanderParams(), wind=calm)
    s, _ = advance(initial_state(params), w, 2.0, None, params, _ground().height_at, rng)
    assert rng.bit_generator.state == before and s.t_us == 2_000_000


def test_gusts_refuse_more_steps_than_they_were_drawn_for() -> None:
    gusts = Gusts(WindState(), WindParams(), 0.01, np.random.default_rng(0), 2)
    gusts.step()
    gusts.step()
    with pytest.raises(SimError, match="2 steps"):
        gusts.step()
