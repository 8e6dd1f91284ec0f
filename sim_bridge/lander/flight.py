"""The lander as an object for a simulator loop: state, gusts and ground held together.

`Lander.advance_to(t_s, bias)` runs fixed physics steps up to a vehicle time
with a bias command held constant, which is what a lockstep loop does between
flight-software cycles. The physics stays in the pure functions of
`dynamics`; this class only keeps what they return.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sim_bridge.lander.dynamics import (
    HeightFn,
    LanderState,
    advance,
    initial_state,
    propellant_used_kg,
    radar_altitude_m,
)
from sim_bridge.lander.navigation import NavParams, NavSolution, navigate
from sim_bridge.lander.params import InitialConditions, LanderParams
from sim_bridge.lander.wind import WindState, wind_initial

BiasFn = Callable[[LanderState], tuple[float, float] | None]


class Lander:
    """A lander in terminal descent over the ground `height_at`, with gusts from `wind_rng`."""

    def __init__(self, params: LanderParams, height_at: HeightFn, wind_rng: np.random.Generator | None,
                 state: LanderState | None = None, wind: WindState | None = None) -> None:
        self.params = params
        self.height_at = height_at
        self.wind_rng = wind_rng
        self.state = state if state is not None else initial_state(params)
        self.wind = wind if wind is not None else wind_initial(params.wind, wind_rng)

    @classmethod
    def at_ignition(cls, params: LanderParams, height_at: HeightFn, seed: int,
                    conditions: InitialConditions | None = None) -> Lander:
        """A lander at engine ignition over the ground under the start point, gusts seeded by `seed`."""
        c = conditions if conditions is not None else InitialConditions()
        state = initial_state(params, c, ground_height_m=height_at(c.north_m, c.east_m))
        return cls(params, height_at, np.random.default_rng(seed), state)

    @property
    def t_s(self) -> float:
        return self.state.t_s

    @property
    def landed(self) -> bool:
        return self.state.landed

    @property
    def propellant_used_kg(self) -> float:
        return propellant_used_kg(self.state, self.params)

    @property
    def alt_agl_m(self) -> float:
        return radar_altitude_m(self.state, self.params, self.height_at)

    def advance_to(self, t_s: float, bias_ne_mps: tuple[float, float] | None = None) -> LanderState:
        """Fly to vehicle time `t_s` with the bias command held; returns the new state."""
        self.state, self.wind = advance(self.state, self.wind, t_s, bias_ne_mps, self.params,
                                        self.height_at, self.wind_rng)
        return self.state

    def advance(self, duration_s: float, bias_ne_mps: tuple[float, float] | None = None) -> LanderState:
        """Fly for `duration_s` more with the bias command held."""
        return self.advance_to(self.state.t_s + duration_s, bias_ne_mps)

    def navigation(self, nav: NavParams | None = None,
                   rng: np.random.Generator | None = None) -> NavSolution:
        """The navigation output now (noise from `rng`, a generator apart from the gusts')."""
        return navigate(self.state, self.params, self.height_at, nav, rng)

    def fly(self, bias_fn: BiasFn | None = None, cycle_s: float = 1.0,
            max_time_s: float = 300.0) -> LanderState:
        """Fly to touchdown in cycles of `cycle_s`, asking `bias_fn(state)` for each cycle's bias."""
        t_end = self.state.t_s + max_time_s
        while not self.state.landed and self.state.t_s < t_end:
            bias = bias_fn(self.state) if bias_fn is not None else None
            self.advance(cycle_s, bias)
        return self.state
