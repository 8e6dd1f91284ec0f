"""Hazard truth: obstacles above the local plane and slopes over the Viking footprint, from the heights."""

import math

import numpy as np
import pytest

from sim_bridge.errors import SurfaceError
from sim_bridge.surface.features import Canvas, Rock
from sim_bridge.surface.hazard import HazardParams, footprint_metrics, hazard_map
from sim_bridge.surface.model import Surface
from sim_bridge.surface.presets import build_surface

SPACING = 0.1


def _flat(size_m: float = 16.0, spacing_m: float = SPACING) -> tuple[Canvas, np.ndarray]:
    n = int(round(size_m / spacing_m)) + 1
    o = -(n - 1) * spacing_m / 2
    cv = Canvas((n, n), spacing_m, (o, o))
    return cv, cv.take_ground()


def _surface(cv: Canvas, z: np.ndarray) -> Surface:
    return Surface(z, np.ones_like(z), cv.spacing_m, cv.origin_ne_m)


def _dist_from_centre(shape: tuple[int, int], spacing: float) -> np.ndarray:
    n = shape[0]
    d = (np.arange(n) - n // 2) * spacing
    return np.hypot(d[:, None], d[None, :])


def test_footprint_is_the_pad_circle_plus_a_pad() -> None:
    p = HazardParams()
    assert p.pad_circumradius_m == pytest.approx(2.21 / math.sqrt(3), abs=1e-4)
    assert p.footprint_radius_m == pytest.approx(1.276 + 0.15, abs=1e-3)
    assert p.max_obstacle_m == 0.22


def test_a_030_m_rock_makes_its_footprint_neighbourhood_unsafe() -> None:
    cv, z = _flat()
    cv.place_bodies(z, [Rock(0.0, 0.0, 0.30, 0.30)])
    hm = hazard_map(_surface(cv, z))
    r = _dist_from_centre(z.shape, SPACING)
    rf = hm.params.footprint_radius_m
    interior = np.zeros_like(hm.unsafe)
    k = hm.margin_samples
    interior[k:-k, k:-k] = True
    assert hm.unsafe[r <= rf - 0.15].all()  # every footprint that covers the rock
    assert not hm.unsafe[interior & (r > rf + 0.15)].any()  # and nothing beyond its reach
    assert hm.obstacle_m.max() == pytest.approx(0.30, abs=0.005)
    fm = footprint_metrics(_surface(cv, z), 0.5, -0.5)
    assert fm.max_obstacle_m == pytest.approx(0.30, abs=0.005)
    assert not fm.safe(hm.params) and "obstacle" in fm.reasons(hm.params)[0]


def test_a_015_m_rock_does_not() -> None:
    cv, z = _flat()
    cv.place_bodies(z, [Rock(0.0, 0.0, 0.30, 0.15)])
    hm = hazard_map(_surface(cv, z))
    k = hm.margin_samples
    assert not hm.unsafe[k:-k, k:-k].any()
    assert hm.safe_fraction == 1.0
    assert footprint_metrics(_surface(cv, z), 0.0, 0.0).safe(hm.params)


@pytest.mark.parametrize(("slope_deg", "unsafe"), [(12.0, True), (8.0, False), (10.5, True), (9.5, False)])
def test_tilted_plane_is_unsafe_beyond_the_slope_limit(slope_deg: float, unsafe: bool) -> None:
    cv, z = _flat(12.0)
    n = z.shape[0]
    north = cv.origin_ne_m[0] + np.arange(n) * SPACING
    east = cv.origin_ne_m[1] + np.arange(n) * SPACING
    az = math.radians(30.0)  # plane rising toward azimuth 30 deg
    t = math.tan(math.radians(slope_deg))
    z[:] = (t * (math.cos(az) * north[:, None] + math.sin(az) * east[None, :])).astype(np.float32)
    s = _surface(cv, z)
    hm = hazard_map(s)
    k = hm.margin_samples
    assert np.allclose(hm.slope_deg[k:-k, k:-k], slope_deg, atol=1e-2)
    assert np.all(hm.unsafe[k:-k, k:-k] == unsafe)
    assert np.abs(hm.obstacle_m[k:-k, k:-k]).max() < 1e-3  # a plane has no obstacle
    fm = footprint_metrics(s, 1.3, -0.7)
    assert fm.slope_deg == pytest.approx(slope_deg, abs=1e-6)
    assert fm.safe(hm.params) is not unsafe


def test_slope_limit_and_obstacle_limit_are_configurable() -> None:
    cv, z = _flat(12.0)
    n = z.shape[0]
    z[:] = (math.tan(math.radians(8.0)) * np.arange(n) * SPACING)[:, None].astype(np.float32)
    cv.place_bodies(z, [Rock(0.0, 0.0, 0.3, 0.15)])
    s = _surface(cv, z)
    k = hazard_map(s).margin_samples
    assert not hazard_map(s).unsafe[k:-k, k:-k].any()
    assert hazard_map(s, HazardParams(max_slope_deg=5.0)).unsafe[k:-k, k:-k].all()
    strict = hazard_map(s, HazardParams(max_obstacle_m=0.10))
    assert strict.unsafe[n // 2, n // 2] and not strict.unsafe[k + 2, k + 2]


def test_edge_band_is_unsafe_and_left_out_of_the_safe_fraction() -> None:
    cv, z = _flat(10.0)
    hm = hazard_map(_surface(cv, z))
    k = hm.margin_samples
    assert k == int(hm.params.footprint_radius_m / SPACING)
    assert hm.unsafe[:k].all() and hm.unsafe[:, -k:].all()
    assert hm.safe_fraction == 1.0
    loose = hazard_map(_surface(cv, z), HazardParams(edge_unsafe=False))
    assert not loose.unsafe.any()
    fm = footprint_metrics(_surface(cv, z), -4.9, 0.0)
    assert not fm.complete and "not wholly on the map" in " ".join(fm.reasons(hm.params))


def test_map_agrees_with_the_footprint_evaluated_at_a_point() -> None:
    s = build_surface("rock-field", 7, {"size_m": 30.0, "rock_abundance": 0.2})
    hm = hazard_map(s)
    rng = np.random.default_rng(0)
    unsafe_seen = 0
    for _ in range(120):
        i, j = (int(v) for v in rng.integers(0, s.shape[0], 2))
        fm = footprint_metrics(s, s.origin_ne_m[0] + i * s.spacing_m, s.origin_ne_m[1] + j * s.spacing_m)
        assert fm.max_obstacle_m == pytest.approx(float(hm.obstacle_m[i, j]), abs=1e-4)
        if fm.complete:
            assert fm.slope_deg == pytest.approx(float(hm.slope_deg[i, j]), abs=1e-3)
        assert fm.safe(hm.params) == (not hm.unsafe[i, j])
        unsafe_seen += not fm.safe(hm.params)
    assert 10 < unsafe_seen < 110  # both verdicts were exercised


def test_a_rock_at_the_rim_is_measured_against_the_ground_around_it() -> None:
    cv, z = _flat()
    cv.place_bodies(z, [Rock(1.35, 0.0, 0.8, 0.4)])
    fm = footprint_metrics(_surface(cv, z), 0.0, 0.0)
    # the least-squares plane of the footprint leans toward the rock and hides part of it
    volume = 2 / 3 * math.pi * 0.4 ** 2 * 0.4
    area = math.pi * HazardParams().footprint_radius_m ** 2
    assert fm.max_obstacle_m == pytest.approx(0.4 - volume / area, abs=0.005)
    assert fm.plane_residual_m is not None and fm.plane_residual_m < fm.max_obstacle_m - 0.03


def test_off_map_and_too_coarse_are_refused() -> None:
    cv, z = _flat(10.0)
    with pytest.raises(SurfaceError, match="off the surface"):
        footprint_metrics(_surface(cv, z), 50.0, 0.0)
    coarse = Surface(np.zeros((20, 20), np.float32), np.ones((20, 20), np.float32), 2.0)
    with pytest.raises(SurfaceError, match="too coarse"):
        hazard_map(coarse)


def test_safe_fraction_within_a_square() -> None:
    cv, z = _flat(20.0)
    cv.place_bodies(z, [Rock(7.0, 7.0, 0.3, 0.4)])
    s = _surface(cv, z)
    hm = hazard_map(s)
    assert hm.safe_fraction_within(s, 5.0) == 1.0
    assert hm.safe_fraction_within(s, 9.0) < 1.0


def test_the_mirrored_world_beyond_the_grid_is_the_camera_s() -> None:
    import cv2

    rng = np.random.default_rng(4)
    z = rng.normal(0.0, 0.1, (41, 61)).astype(np.float32)
    surf = Surface(z, np.ones_like(z), 0.5, (-10.0, -15.0))
    # fold: on the grid a point is itself; beyond an edge, its mirror image about the edge samples
    assert surf.fold(1.3, -2.7) == pytest.approx((1.3, -2.7))
    assert surf.fold(12.0, -15.5) == pytest.approx((8.0, -14.5))
    assert surf.fold(-10.0 - 21.0, 15.0 + 31.0) == pytest.approx((10.0 - 1.0, -15.0 + 1.0))
    # heights there are what OpenCV's BORDER_REFLECT_101 (the renderer's "mirror") gives
    pts = [(12.3, 3.1), (-13.7, -17.2), (4.0, 16.4), (-30.0, 40.0)]
    for n, e in pts:
        i, j = surf.to_index(n, e)
        want = cv2.remap(z, np.array([[j]], np.float32), np.array([[i]], np.float32), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REFLECT_101)[0, 0]
        assert surf.mirrored_height_at(n, e) == pytest.approx(float(want), abs=1e-5), (n, e)
    assert surf.height_at(12.3, 3.1) == pytest.approx(surf.height_at(10.0, 3.1))  # the grid alone: the edge


def test_mirrored_footprint_metrics_match_the_grid_s_inside_and_the_folded_point_s_beyond() -> None:
    surf = build_surface("rock-field", 7, {"size_m": 40.0, "spacing_m": 0.1, "rock_abundance": 0.2})
    n0, e0 = surf.origin_ne_m
    size_n, size_e = surf.size_m
    inner = (n0 + 11.3, e0 + 17.9)
    a, b = footprint_metrics(surf, *inner), footprint_metrics(surf, *inner, mirror=True)
    assert (b.slope_deg, b.max_obstacle_m, b.samples) == (a.slope_deg, a.max_obstacle_m, a.samples)
    beyond = (n0 + size_n + 12.0, e0 - 9.0)  # mirrors to 12 m inside the north edge, 9 m inside the west one
    folded = surf.fold(*beyond)
    assert folded == pytest.approx((n0 + size_n - 12.0, e0 + 9.0))
    a, b = footprint_metrics(surf, *folded), footprint_metrics(surf, *beyond, mirror=True)
    assert b.slope_deg == pytest.approx(a.slope_deg, abs=1e-9)
    assert b.max_obstacle_m == pytest.approx(a.max_obstacle_m, abs=1e-6)
    edge = footprint_metrics(surf, n0 + size_n - 0.2, e0 + 20.0, mirror=True)
    assert edge.complete and math.isfinite(edge.max_obstacle_m)
    assert not footprint_metrics(surf, n0 + size_n - 0.2, e0 + 20.0).complete
