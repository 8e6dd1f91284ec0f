"""Presets: the paper's feature counts, grids centred on the origin, seeds, checked parameters."""

import math

import numpy as np
import pytest

from avgs_fsw.errors import ParamError
from sim_bridge.errors import SurfaceError
from sim_bridge.surface.features import Boulder, Crater, Rill, Rock
from sim_bridge.surface.hazard import hazard_map
from sim_bridge.surface.presets import (
    PRESETS,
    PaperDigitalParams,
    build_surface,
    paper_digital_features,
    paper_lab_features,
    preset_params,
)


def test_presets_are_named() -> None:
    assert set(PRESETS) == {"paper-digital", "paper-classic", "paper-lab", "rock-field", "dem"}


def test_paper_digital_feature_list_matches_the_paper() -> None:
    feats = paper_digital_features(PaperDigitalParams(), 1)
    by_class: dict[tuple[str, float], int] = {}
    for f in feats:
        size = f.width_m if isinstance(f, Rill) else f.diameter_m
        by_class[(type(f).__name__, size)] = by_class.get((type(f).__name__, size), 0) + 1
    assert by_class == {("Rill", 27.0): 1, ("Crater", 37.0): 4, ("Crater", 7.0): 20, ("Boulder", 7.0): 10,
                        ("Boulder", 3.0): 282, ("Rock", 0.22): 4729}
    half = 230.0
    for f in feats:
        if isinstance(f, (Crater, Boulder, Rock)):
            assert abs(f.north_m) <= half and abs(f.east_m) <= half


def test_paper_digital_surface_counts_and_grid() -> None:
    s = build_surface("paper-digital", 3, {"spacing_m": 1.0})  # the same features on a coarse grid
    assert dict(s.feature_counts) == {"rill": 1, "crater": 24, "boulder": 292, "rock": 4729}
    classes = {(c["kind"], c["diameter_m"]): c["count"] for c in s.meta["feature_classes"]}
    assert classes == {("rill", 27.0): 1, ("crater", 37.0): 4, ("crater", 7.0): 20, ("boulder", 7.0): 10,
                       ("boulder", 3.0): 282, ("rock", 0.22): 4729}
    assert s.shape == (461, 461) and s.size_m == (460.0, 460.0)
    assert s.origin_ne_m == (-230.0, -230.0) and s.center_ne_m == (0.0, 0.0)
    assert PaperDigitalParams().spacing_m == 0.1  # resolves the 22 cm rocks
    assert s.heights_m.dtype == np.float32 and s.albedo.dtype == np.float32


def test_paper_digital_rocks_stand_above_the_hazard_limit() -> None:
    p = PaperDigitalParams()
    assert p.rock_height_m > 0.22 and p.rock_diameter_m == 0.22
    s = build_surface("paper-digital", 2, {"size_m": 40.0, "rill_count": 0, "large_crater_count": 0,
                                           "small_crater_count": 0, "large_boulder_count": 0,
                                           "boulder_count": 0, "rock_count": 30})
    hm = hazard_map(s)
    assert 0.3 < hm.safe_fraction < 0.95  # 30 rocks on 1600 m^2, each unsafe over ~6.9 m^2


def test_paper_classic_is_the_papers_grid() -> None:
    s = build_surface("paper-classic", 1)
    assert s.shape == (500, 500) and s.spacing_m == 0.914
    assert s.meta["gray_levels"] == 8
    assert np.all(s.albedo == 1.0)
    assert s.feature_counts["rock"] == 4729


def test_same_seed_same_bits_other_seed_other_surface() -> None:
    for preset, over in (("paper-digital", {"size_m": 40.0, "spacing_m": 0.2}),
                         ("rock-field", {"size_m": 20.0}),
                         ("paper-lab", {"size_m": 120.0, "spacing_m": 0.5})):
        a = build_surface(preset, 11, over)
        b = build_surface(preset, 11, over)
        c = build_surface(preset, 12, over)
        assert a.heights_m.tobytes() == b.heights_m.tobytes()
        assert a.albedo.tobytes() == b.albedo.tobytes()
        assert not np.array_equal(a.heights_m, c.heights_m)


def test_feature_streams_are_independent() -> None:
    a = paper_digital_features(PaperDigitalParams(), 5)
    b = paper_digital_features(PaperDigitalParams(rock_count=10), 5)
    assert [f for f in a if isinstance(f, Crater)] == [f for f in b if isinstance(f, Crater)]


def test_paper_lab_has_smooth_areas_and_hazard_rich_rough_ground() -> None:
    s = build_surface("paper-lab", 4, {"size_m": 200.0, "spacing_m": 0.25, "smooth_area_count": 2,
                                       "smooth_area_radius_m": 20.0})
    areas = s.meta["smooth_areas"]
    assert len(areas) == 2 and s.feature_counts["smooth_area"] == 2
    for kind in ("crater", "knoll", "rock"):
        assert s.feature_counts[kind] > 0
    hm = hazard_map(s)
    for a in areas:
        i, j = (int(round(x)) for x in s.to_index(a["north_m"], a["east_m"]))
        k = int(0.5 * a["radius_m"] / s.spacing_m)
        assert not hm.unsafe[i - k:i + k, j - k:j + k].any()  # the heart of a smooth area is safe
    assert hm.safe_fraction < 0.6
    assert s.meta["central_half_width_m"] == pytest.approx(0.6 * 100.0)


def test_paper_lab_features_avoid_the_smooth_areas() -> None:
    from sim_bridge.surface.presets import PaperLabParams

    areas, feats = paper_lab_features(PaperLabParams(), 1)
    assert len(areas) == 4
    for f in feats:
        if isinstance(f, Crater):
            for a in areas:
                assert math.hypot(f.north_m - a.north_m, f.east_m - a.east_m) > a.radius_m * 0.85


def test_rock_field_abundance_sets_the_rock_count() -> None:
    lo = build_surface("rock-field", 1, {"size_m": 20.0, "rock_abundance": 0.05, "crater_density_scale": 0})
    hi = build_surface("rock-field", 1, {"size_m": 20.0, "rock_abundance": 0.4, "crater_density_scale": 0})
    assert hi.feature_counts["rock"] > 3 * lo.feature_counts["rock"]
    assert "crater" not in lo.feature_counts


def test_unknown_preset_and_bad_parameters_are_refused_with_the_name() -> None:
    with pytest.raises(SurfaceError, match="unknown preset 'moon'.*paper-digital"):
        build_surface("moon", 1)
    with pytest.raises(ParamError, match=r"paper-digital\.colour: unknown parameter"):
        build_surface("paper-digital", 1, {"colour": 1})
    with pytest.raises(ParamError, match=r"rock-field\.rock_abundance: 0\.5 is above the maximum 0\.4"):
        build_surface("rock-field", 1, {"rock_abundance": 0.5})
    with pytest.raises(ParamError, match=r"paper-digital\.spacing_m: 0\.001 m is below the minimum"):
        preset_params("paper-digital", ["spacing_m=0.001"])
    with pytest.raises(ParamError, match="more than the limit"):
        preset_params("paper-digital", {"size_m": 5000, "spacing_m": 0.1})
    with pytest.raises(SurfaceError, match="seed"):
        build_surface("rock-field", -1, {"size_m": 10.0})
    with pytest.raises(SurfaceError, match="path parameter is required"):
        build_surface("dem", 0)
