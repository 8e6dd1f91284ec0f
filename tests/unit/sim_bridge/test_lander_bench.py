"""The surface descent benchmark flies over a memory-mapped surface and reports every metric it names."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.benchmarks.lander import BENCHMARKS, run_descent_surface
from sim_bridge.lander import LanderParams
from sim_bridge.surface.model import Surface


def test_surface_descent_reports_step_costs_and_their_ratio(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    np.save(tmp_path / "h.npy", rng.normal(0.0, 0.5, (400, 400)).astype(np.float32))
    heights = np.load(tmp_path / "h.npy", mmap_mode="r")
    surface = Surface(heights, np.ones(heights.shape, np.float32), 1.0, (-200.0, -200.0))
    out = run_descent_surface(2, (LanderParams(), surface, surface.mirrored_height_at))
    bench = next(b for b in BENCHMARKS if b.name == "lander.descent.surface")
    assert set(out) == set(bench.units) and set(bench.targets) <= set(out)
    assert all(len(v) == 2 for v in out.values())
    assert min(out["step_us"]) > 0.0 and min(out["flat_step_us"]) > 0.0
    assert out["ratio"] == [a / b for a, b in zip(out["step_us"], out["flat_step_us"], strict=True)]
    assert out["memory_mapped"] == [1.0, 1.0]
