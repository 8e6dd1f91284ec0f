"""Lander benchmarks: wall time of a whole terminal descent, and what a real surface adds to a step.

`lander.descent` flies unguided descents from ignition over flat ground.
`lander.descent.surface` flies the same descents over the paper-lab surface as
the simulator gets it (from the surface cache, memory-mapped; built into the
cache first if it is not there, not counted) and over flat ground at the start
height, and reports the wall time of a physics step on each (`step_us`,
`flat_step_us`) and their ratio: the price of the terrain lookups (the ground
under the vehicle every step, under each footpad near the ground).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence

import numpy as np

from hil.bench import Benchmark, Target
from sim_bridge.lander import Lander, LanderParams, LanderState, flat_ground, propellant_used_kg
from sim_bridge.lander.dynamics import HeightFn
from sim_bridge.surface.model import Surface

SURFACE_SCENARIO = "paper-lab"


def _fly(params: LanderParams, ground: HeightFn, seed: int) -> tuple[float, LanderState]:
    """Wall seconds of one unguided descent from ignition (1.5 km, 60 m/s) over `ground`, and its end."""
    lander = Lander.at_ignition(params, ground, seed=seed)
    t0 = time.perf_counter()
    state = lander.fly(cycle_s=1.0)
    wall = time.perf_counter() - t0
    if state.touchdown is None:
        raise RuntimeError(f"seed {seed}: no touchdown")
    return wall, state


def _step_us(wall_s: float, state: LanderState, params: LanderParams) -> float:
    assert state.touchdown is not None
    return wall_s / (state.touchdown.t_s / params.dt_s) * 1e6


def _descent(repeats: int) -> Mapping[str, Sequence[float]]:
    """Unguided descents from ignition (1.5 km, 60 m/s) at 10 ms steps, one seed per repeat."""
    params = LanderParams()
    ground = flat_ground(0.0)
    out: dict[str, list[float]] = {"wall_s": [], "step_us": [], "descent_s": [],
                                   "propellant_kg": [], "touchdown_vertical_mps": []}
    for seed in range(repeats):
        wall, state = _fly(params, ground, seed)
        td = state.touchdown
        assert td is not None
        out["wall_s"].append(wall)
        out["step_us"].append(_step_us(wall, state, params))
        out["descent_s"].append(td.t_s)
        out["propellant_kg"].append(propellant_used_kg(state, params))
        out["touchdown_vertical_mps"].append(td.vertical_speed_mps)
    return out


@functools.lru_cache(maxsize=1)
def _scenario_ground() -> tuple[LanderParams, Surface, HeightFn]:
    """The lander, the surface (from the cache) and the ground function the simulator flies over."""
    from sim_bridge.scenario import load_scenario
    from sim_bridge.surface.cache import cached_surface

    sc = load_scenario(SURFACE_SCENARIO)
    seed = sc.surface_seed if sc.surface_seed is not None else 0
    surface = cached_surface(sc.surface_preset, sc.surface_params, seed)
    ground = surface.mirrored_height_at if sc.camera.outside == "mirror" else surface.height_at
    return sc.lander, surface, ground


def run_descent_surface(repeats: int, ground: tuple[LanderParams, Surface, HeightFn] | None = None
                        ) -> Mapping[str, Sequence[float]]:
    """Step cost over a surface (default: paper-lab's) and over flat ground, the same descents, a seed per repeat."""
    params, surface, height_at = ground if ground is not None else _scenario_ground()
    flat = flat_ground(height_at(0.0, 0.0))
    mapped = 1.0 if isinstance(surface.heights_m, np.memmap) else 0.0
    out: dict[str, list[float]] = {"step_us": [], "flat_step_us": [], "ratio": [], "memory_mapped": []}
    for seed in range(repeats):
        wall, state = _fly(params, height_at, seed)
        flat_wall, flat_state = _fly(params, flat, seed)
        on_surface, on_flat = _step_us(wall, state, params), _step_us(flat_wall, flat_state, params)
        out["step_us"].append(on_surface)
        out["flat_step_us"].append(on_flat)
        out["ratio"].append(on_surface / on_flat)
        out["memory_mapped"].append(mapped)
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
    Benchmark(
        name="lander.descent.surface",
        run=run_descent_surface,
        units={"step_us": "us", "flat_step_us": "us", "ratio": "", "memory_mapped": ""},
        targets={"ratio": Target(1.5)},
        default_repeats=10,
        group="simulator",
    ),
]
