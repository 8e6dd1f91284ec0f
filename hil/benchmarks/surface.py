"""Benchmarks of the surfaces: building paper-digital at its default 0.1 m, its hazard map and its shading."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from hil.bench import Benchmark, Target

_PRESET = "paper-digital"
_SEED = 1


def _generate(repeats: int) -> Mapping[str, Sequence[float]]:
    from sim_bridge.surface.presets import build_surface

    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        build_surface(_PRESET, _SEED)
        out.append(time.perf_counter() - t)
    return {"generate_s": out}


def _hazard(repeats: int) -> Mapping[str, Sequence[float]]:
    from sim_bridge.surface.hazard import hazard_map
    from sim_bridge.surface.presets import build_surface

    surface = build_surface(_PRESET, _SEED)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        hazard_map(surface)
        out.append(time.perf_counter() - t)
    return {"hazard_s": out}


def _shade(repeats: int) -> Mapping[str, Sequence[float]]:
    from sim_bridge.surface.presets import build_surface
    from sim_bridge.surface.shading import Sun, shade

    surface = build_surface(_PRESET, _SEED)
    sun = Sun(30.0, 270.0)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        shade(surface, sun)
        out.append(time.perf_counter() - t)
    return {"shade_s": out}


BENCHMARKS = [
    Benchmark("surface.generate.paper-digital", _generate, units={"generate_s": "s"},
              targets={"generate_s": Target(5.0)}, default_repeats=3, group="surface"),
    Benchmark("surface.hazard.paper-digital", _hazard, units={"hazard_s": "s"},
              targets={"hazard_s": Target(10.0)}, default_repeats=3, group="surface"),
    Benchmark("surface.shade.paper-digital", _shade, units={"shade_s": "s"},
              targets={"shade_s": Target(5.0)}, default_repeats=3, group="surface"),
]
