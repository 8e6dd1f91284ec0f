"""Wind: a steady part plus gusts from a first-order Gauss-Markov process.

Each gust component g follows g(t+dt) = phi g(t) + sigma sqrt(1 - phi^2) n,
phi = exp(-dt / tau), n standard normal from the seeded Generator passed in,
so the gusts are stationary with standard deviation sigma whatever the step.
`Gusts` runs many steps with the normals drawn in batches: a Generator's
normals come out as the same sequence whether drawn three at a time or many
at once, so the gusts are the same bits as step by step with `wind_step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.errors import SimError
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


_BATCH_STEPS = 256
"""Most gust steps whose normals are drawn at once."""


class Gusts:
    """The gust process stepped many times at a fixed `dt_s`, as repeated `wind_step` calls would.

    The normals for up to `steps` steps (never more, so the Generator ends where
    `steps` calls of `wind_step` would leave it) are drawn a batch at a time.
    """

    __slots__ = ("_k", "_left", "_phi", "_rng", "_sh", "_steps", "_sv", "_z", "gust")

    def __init__(self, state: WindState, params: WindParams, dt_s: float,
                 rng: np.random.Generator | None, steps: int) -> None:
        self.gust: tuple[float, float, float] = state.gust_ned_mps
        still = rng is None or (params.gust_sigma_mps == 0.0 and params.gust_sigma_vertical_mps == 0.0)
        self._rng = None if still else rng
        self._left = self._steps = steps
        self._z: list[float] = []
        self._k = 0
        self._phi = self._sh = self._sv = 0.0
        if not still:  # the numbers of wind_step, computed once
            phi = math.exp(-dt_s / params.gust_time_constant_s)
            k = math.sqrt(max(0.0, 1.0 - phi * phi))
            self._phi, self._sh, self._sv = phi, params.gust_sigma_mps * k, params.gust_sigma_vertical_mps * k

    def step(self) -> tuple[float, float, float]:
        """The gusts one step later (unchanged without gusts); returns them."""
        rng = self._rng
        if rng is None:
            return self.gust
        k = self._k
        z = self._z
        if k == len(z):
            if self._left <= 0:
                raise SimError(f"gusts: stepped more than the {self._steps} steps they were drawn for")
            n = min(self._left, _BATCH_STEPS)
            z = self._z = rng.standard_normal(3 * n).tolist()
            self._left -= n
            k = 0
        g = self.gust
        phi, sh = self._phi, self._sh
        self.gust = (phi * g[0] + sh * z[k], phi * g[1] + sh * z[k + 1], phi * g[2] + self._sv * z[k + 2])
        self._k = k + 3
        return self.gust

    @property
    def still(self) -> bool:
        """No gusts to draw (no generator, or both sigmas zero): stepping changes nothing."""
        return self._rng is None

    def state(self) -> WindState:
        """The gusts now, as a WindState."""
        return WindState(self.gust)


def wind_steps(state: WindState, params: WindParams, dt_s: float, rng: np.random.Generator | None,
               steps: int) -> WindState:
    """The gusts after `steps` calls of `wind_step` (the same bits and the same draws)."""
    gusts = Gusts(state, params, dt_s, rng, steps)
    if gusts.still:
        return state
    for _ in range(steps):
        gusts.step()
    return gusts.state()


def wind_ned_mps(state: WindState, params: WindParams) -> tuple[float, float, float]:
    """The total wind: steady plus gusts."""
    g = state.gust_ned_mps
    return (params.steady_ne_mps[0] + g[0], params.steady_ne_mps[1] + g[1], g[2])
