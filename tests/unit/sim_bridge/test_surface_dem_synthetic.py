"""Synthetic elevation models (`synthetic:hills`): rebuilt bit for bit from the seed, slopes across the limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.errors import SurfaceError
from sim_bridge.scenario import load_scenario
from sim_bridge.surface.dem import HillsParams, load_dem, synthetic_hills
from sim_bridge.surface.hazard import hazard_map
from sim_bridge.surface.presets import build_surface

SMALL = "synthetic:hills,size_m=200,spacing_m=0.5,hill_count=6"


def test_the_same_seed_gives_the_same_model_and_another_seed_another() -> None:
    a = load_dem(SMALL + ",seed=3")
    b = load_dem(SMALL + ",seed=3")
    c = load_dem(SMALL + ",seed=4")
    assert np.array_equal(a.heights_m, b.heights_m) and np.array_equal(a.albedo, b.albedo)
    assert not np.array_equal(a.heights_m, c.heights_m)
    assert a.shape == (401, 401) and a.spacing_m == 0.5 and a.center_ne_m == (0.0, 0.0)
    assert a.meta["synthetic"] == "hills" and a.meta["synthetic_params"]["seed"] == 3


def test_the_hills_are_as_steep_as_drawn_and_carry_no_rocks() -> None:
    p = HillsParams(size_m=200.0, spacing_m=0.5, hill_count=1, hill_min_slope_deg=15.0, hill_max_slope_deg=15.0,
                    undulation_rms_m=0.0, granularity_rms_m=0.0, rock_abundance=0.4, seed=2)
    h, albedo, counts = synthetic_hills(p)
    gn, ge = np.gradient(h.astype(np.float64), 0.5)
    # one hill, rocks only on the plains (none stands 2 m high): over 2 m the ground is the hill's flank
    hill = h > 2.0
    assert counts["hill"] == 1 and counts["rock"] > 0 and hill.any()
    steepest = math.degrees(math.atan(float(np.hypot(gn, ge)[hill].max())))
    assert steepest == pytest.approx(15.0, abs=0.5)
    assert math.degrees(math.atan(float(np.hypot(gn, ge).max()))) > 30.0  # the rocks' flanks, off the hill
    assert albedo.shape == h.shape and 0.7 < float(albedo.mean()) < 0.9


def test_the_dem_scenario_has_slopes_across_the_limit() -> None:
    sc = load_scenario("dem")
    assert sc.surface_preset == "dem" and sc.surface_params.path.startswith("synthetic:hills")
    # the scenario's density of hills (32 on 700 m) on 300 m at a coarser spacing
    s = build_surface("dem", 1, {"path": "synthetic:hills,size_m=300,spacing_m=0.5,hill_count=6"})
    hz = hazard_map(s)
    steep = float(np.mean(hz.slope_deg > 10.0))
    gentle = float(np.mean((hz.slope_deg > 5.0) & (hz.slope_deg <= 10.0)))
    assert 0.05 < steep < 0.3 and gentle > 0.05
    assert s.meta["albedo_from_file"]


def test_bad_specs_name_themselves() -> None:
    with pytest.raises(SurfaceError, match="unknown synthetic elevation model 'mountains'"):
        load_dem("synthetic:mountains")
    with pytest.raises(SurfaceError, match="hill_count"):
        load_dem("synthetic:hills,hill_count=-1")
    with pytest.raises(SurfaceError, match="colour"):
        load_dem("synthetic:hills,colour=red")
    with pytest.raises(SurfaceError, match="hill_min_slope_deg must not exceed"):
        load_dem("synthetic:hills,size_m=60,hill_min_slope_deg=20,hill_max_slope_deg=10")


def test_the_spacing_argument_regenerates_at_that_spacing() -> None:
    s = load_dem(SMALL, spacing_m=1.0)
    assert s.spacing_m == 1.0 and s.shape == (201, 201)
