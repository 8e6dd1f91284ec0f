"""Navigation outputs: the truth without noise, seeded noise of the stated size with it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from avgs_fsw.core.rotation import quat_conjugate, quat_multiply
from avgs_fsw.core.vehicle import VehicleState
from sim_bridge.errors import SimError
from sim_bridge.lander import (
    LanderParams,
    NavParams,
    initial_state,
    navigate,
    state_on_contour,
    to_vehicle_state,
)

P = LanderParams()


def _hill(n: float, e: float) -> float:
    return 3.0 + 0.01 * n


def test_noiseless_navigation_is_the_truth() -> None:
    s = state_on_contour(800.0, (100.0, 0.0), params=P, ground_height_m=_hill(100.0, 0.0))
    nav = navigate(s, P, _hill)
    assert nav.pos_ned_m == s.pos_ned_m and nav.vel_ned_mps == s.vel_ned_mps and nav.q_wxyz == s.q_wxyz
    assert nav.alt_agl_m == pytest.approx(800.0)
    assert nav.t_us == s.t_us and not nav.landed
    vs = to_vehicle_state(nav)
    assert isinstance(vs, VehicleState)
    assert vs.alt_agl_m == nav.alt_agl_m and vs.att_q_wxyz == s.q_wxyz and vs.pos_ned_m == s.pos_ned_m


def test_noise_has_the_stated_size_and_is_seeded() -> None:
    s = initial_state(P)
    nav_p = NavParams(position_sigma_m=2.0, velocity_sigma_mps=0.3, attitude_sigma_deg=0.5,
                      radar_sigma_m=1.0, radar_sigma_fraction=0.01)
    rng = np.random.default_rng(9)
    sols = [navigate(s, P, _hill, nav_p, rng) for _ in range(3000)]
    pos = np.array([x.pos_ned_m for x in sols]) - np.array(s.pos_ned_m)
    vel = np.array([x.vel_ned_mps for x in sols]) - np.array(s.vel_ned_mps)
    alt = np.array([x.alt_agl_m for x in sols])
    assert np.std(pos, axis=0) == pytest.approx([2.0] * 3, rel=0.1)
    assert np.std(vel, axis=0) == pytest.approx([0.3] * 3, rel=0.1)
    true_alt = -s.pos_ned_m[2] - _hill(0.0, 0.0) - P.pad_below_cg_m
    assert np.std(alt) == pytest.approx(math.hypot(1.0, 0.01 * true_alt), rel=0.1)
    assert np.mean(alt) == pytest.approx(true_alt, abs=0.5)
    angles = [2 * math.degrees(math.acos(min(1.0, abs(quat_multiply(quat_conjugate(s.q_wxyz), x.q_wxyz)[0]))))
              for x in sols]
    assert np.sqrt(np.mean(np.square(angles)) / 3) == pytest.approx(0.5, rel=0.1)
    again = [navigate(s, P, _hill, nav_p, np.random.default_rng(9)) for _ in range(1)]
    assert again[0] == sols[0]
    with pytest.raises(SimError, match="Generator"):
        navigate(s, P, _hill, nav_p, None)


def test_landed_reads_zero_altitude() -> None:
    s = dataclasses.replace(initial_state(P), landed=True)
    assert navigate(s, P, _hill).alt_agl_m == 0.0
    assert navigate(s, P, _hill).landed
