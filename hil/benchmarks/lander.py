"""Lander benchmarks: wall time of a whole terminal descent, and the calibration figures it flies."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from hil.bench import Benchmark, Target
from sim_bridge.lander import Lander, LanderParams, LanderState, flat_ground, propellant_used_kg


def _descent(repeats: int) -> Mapping[str, Sequence[float]]:
    """Unguided descents from ignition (1.5 km, 60 m/s) at 10 ms steps, one seed per repeat."""
    params = LanderParams()
    ground = flat_ground(0.0)
    out: dict[str, list[float]] = {"wall_s": [], "step_us": [], "descent_s": [],
                                   "propellant_kg": [], "touchdown_vertical_mps": []}
    for seed in range(repeats):
        lander = Lander.at_ignition(params, ground, seed=seed)
        t0 = time.perf_counter()
        state: LanderState = lander.fly(cycle_s=1.0)
        wall = time.perf_counter() - t0
        td = state.touchdown
        if td is None:
            raise RuntimeError(f"seed {seed}: no touchdown")
        out["wall_s"].append(wall)
        out["step_us"].append(wall / (td.t_s / params.dt_s) * 1e6)
        out["descent_s"].append(td.t_s)
        out["propellant_kg"].append(propellant_used_kg(state, params))
        out["touchdown_vertical_mps"].append(td.vertical_speed_mps)
    return out


BENCHMARKS = [
    Benchmark(
        name="lander.descent",
        run=_descent,
        units={"wall_s": "s", "step_us": "us", "descent_s": "s", "propellant_kg": "kg",
               "touchdown_vertical_mps": "m/s"},
        targets={"wall_s": Target(1.0)},
        default_repeats=10,
        group="simulator",
    ),
]
