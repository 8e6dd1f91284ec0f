"""Wind: a steady part plus gusts from a first-order Gauss-Markov process.

Each gust component g follows g(t+dt) = phi g(t) + sigma sqrt(1 - phi^2) n,
phi = exp(-dt / tau), n standard normal from the seeded Generator passed in,
so the gusts are stationary with standard deviation sigma whatever the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.lander.params import WindParams


@dataclass(frozen=True, slots=True)
class WindState:
    """The gust part of the wind (NED, m/s); the steady part lives in WindParams."""

    gust_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)


def wind_initial(params: WindParams, rng: np.random.Generator | None) -> WindState:
    """Gusts drawn from their stationary distribution (calm if there are none or no rng)."""
    if rng is None or (params.gust_sigma_mps == 0.0 and params.gust_sigma_vertical_mps == 0.0):
        return WindState()
    n = rng.standard_normal(3)
    sh, sv = params.gust_sigma_mps, params.gust_sigma_vertical_mps
    return WindState((sh * float(n[0]), sh * float(n[1]), sv * float(n[2])))


def wind_step(state: WindState, params: WindParams, dt_s: float,
              rng: np.random.Generator | None) -> WindState:
    """The gusts `dt_s` later; one draw of three normals per call, so chunking does not matter."""
    if rng is None or (params.gust_sigma_mps == 0.0 and params.gust_sigma_vertical_mps == 0.0):
        return state
    phi = math.exp(-dt_s / params.gust_time_constant_s)
    k = math.sqrt(max(0.0, 1.0 - phi * phi))
    n = rng.standard_normal(3)
    g = state.gust_ned_mps
    sh, sv = params.gust_sigma_mps * k, params.gust_sigma_vertical_mps * k
    return WindState((phi * g[0] + sh * float(n[0]),
                      phi * g[1] + sh * float(n[1]),
                      phi * g[2] + sv * float(n[2])))


def wind_ned_mps(state: WindState, params: WindParams) -> tuple[float, float, float]:
    """The total wind: steady plus gusts."""
    g = state.gust_ned_mps
    return (params.steady_ne_mps[0] + g[0], params.steady_ne_mps[1] + g[1], g[2])
