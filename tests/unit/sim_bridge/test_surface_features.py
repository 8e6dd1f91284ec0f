"""Feature models: the paper's crater and rill profiles, boulders, rocks, cones and the size-frequency laws."""

import math

import numpy as np
import pytest

from sim_bridge.surface.features import (
    BedformField,
    Boulder,
    Canvas,
    Cone,
    Crater,
    Rill,
    Rock,
    golombek_area_fraction,
    golombek_diameters,
    smooth_noise,
    trask_diameters,
    trough_profile,
)


def _canvas(size_m: float = 40.0, spacing_m: float = 0.1) -> Canvas:
    n = int(round(size_m / spacing_m)) + 1
    o = -(n - 1) * spacing_m / 2
    return Canvas((n, n), spacing_m, (o, o))


@pytest.mark.parametrize(("diameter", "rim", "depth"), [(37.0, 1.33, 5.92), (7.0, 0.25, 1.12), (10.0, 0.5, 0.0)])
def test_crater_rim_at_h_and_floor_at_minus_d(diameter: float, rim: float, depth: float) -> None:
    c = Crater(0.0, 0.0, diameter, rim, depth)
    p1, p2 = c.coefficients
    assert p1 > 0 and p2 < 0
    r = diameter / 2
    assert float(c.profile(0.0)) == pytest.approx(-depth, abs=1e-5)
    assert float(c.profile(r - 1e-4)) == pytest.approx(rim, abs=1e-3)
    assert float(c.profile(r + 1e-4)) == pytest.approx(rim, abs=1e-3)
    # the rim is the highest point: the floor rises to it and the outside falls away from it
    inside = c.profile(np.linspace(0, r * 0.999, 200))
    outside = c.profile(np.linspace(r * 1.001, 4 * r, 200))
    assert np.all(np.diff(inside) >= 0) and np.all(np.diff(outside) <= 0)
    assert inside.max() <= rim + 1e-4 and outside.max() <= rim + 1e-4
    assert float(c.profile(c.extent_m())) == pytest.approx(1e-3, rel=1e-2)


def test_crater_stamped_on_the_grid_has_its_rim_and_floor() -> None:
    cv = _canvas(60.0, 0.1)
    c = Crater(0.0, 0.0, 20.0, 0.8, 3.0)
    cv.add(c)
    z = cv.take_ground()
    mid = z.shape[0] // 2
    assert z[mid, mid] == pytest.approx(-3.0, abs=1e-4)
    assert z.min() == pytest.approx(-3.0, abs=1e-4)
    assert z.max() == pytest.approx(0.8, abs=0.01)
    # the highest samples lie on the rim circle
    i, j = np.unravel_index(np.argmax(z), z.shape)
    assert math.hypot((i - mid) * 0.1, (j - mid) * 0.1) == pytest.approx(10.0, abs=0.11)
    assert cv.counts["crater"] == 1


def test_crater_refuses_a_floor_above_its_rim() -> None:
    with pytest.raises(ValueError, match="below its rim"):
        Crater(0, 0, 10, 0.5, -0.6)
    with pytest.raises(ValueError, match="rim height"):
        Crater(0, 0, 10, 0.0, 1.0)


def test_rill_profile_depth_on_axis_and_five_percent_at_the_rim() -> None:
    assert float(trough_profile(0.0, 27.0, 3.0)) == pytest.approx(-3.0)
    assert float(trough_profile(13.5, 27.0, 3.0)) == pytest.approx(-0.15, rel=1e-4)
    assert float(trough_profile(2.0, 27.0, 3.0, floor_width_m=4.0)) == pytest.approx(-3.0)


def test_rill_stamped_across_the_grid_along_its_azimuth() -> None:
    cv = _canvas(60.0, 0.2)
    cv.add(Rill(0.0, 0.0, 45.0, 10.0, 2.0))  # axis north-east through the origin
    z = cv.take_ground()
    n = z.shape[0]
    diag = z[np.arange(n), np.arange(n)]
    assert np.allclose(diag, -2.0, atol=1e-4)  # the whole diagonal is the axis
    assert z[0, n - 1] == pytest.approx(0.0, abs=1e-3) and z[n - 1, 0] == pytest.approx(0.0, abs=1e-3)


def test_boulder_is_a_partly_buried_sphere() -> None:
    cv = _canvas(20.0, 0.05)
    g = cv.take_ground()
    cv.place_bodies(g, [Boulder(0.0, 0.0, 3.0, 1.5)])
    mid = g.shape[0] // 2
    assert g.max() == pytest.approx(1.5, abs=1e-5)
    assert g[mid, mid] == pytest.approx(1.5, abs=1e-5)
    r = np.arange(0, 30) * 0.05
    assert np.allclose(g[mid, mid:mid + 30], np.sqrt(1.5 ** 2 - r ** 2), atol=1e-5)  # hemisphere
    assert g[mid, mid + 31] == 0.0


def test_rock_crest_is_sampled_even_below_the_grid_spacing() -> None:
    for spacing in (0.1, 0.914):
        cv = _canvas(30.0, spacing)
        g = cv.take_ground()
        cv.place_bodies(g, [Rock(1.234, -2.345, 0.22, 0.25)])
        assert g.max() == pytest.approx(0.25, abs=1e-6)
        assert np.count_nonzero(g) == (5 if spacing == 0.1 else 1)


def test_rock_sits_on_the_ground_under_it() -> None:
    cv = _canvas(20.0, 0.1)
    g = cv.take_ground()
    g += 2.0
    cv.place_bodies(g, [Rock(0.0, 0.0, 0.5, 0.3)])
    assert g.max() == pytest.approx(2.3, abs=1e-5)


def test_cone_summit_crater() -> None:
    c = Cone(0.0, 0.0, 100.0, 20.0, 30.0, 6.0)
    assert float(c.profile(0.0)) == pytest.approx(14.0)
    assert float(c.profile(15.0)) == pytest.approx(20.0, abs=1e-4)
    assert float(c.profile(50.0)) == pytest.approx(0.0, abs=1e-6)
    assert float(c.profile(30.0)) < 20.0


def test_bedforms_have_their_amplitude_and_a_steep_lee() -> None:
    cv = _canvas(100.0, 0.25)
    cv.add(BedformField(0.0, 0.0, 45.0, 10.0, 2.0, 0.0))  # wind toward north
    z = cv.take_ground()
    mid = z.shape[0] // 2
    col = z[mid - 40:mid + 40, mid]  # 20 m along the wind near the centre
    assert col.max() - col.min() == pytest.approx(2.0, abs=0.1)
    dz = np.diff(col) / 0.25
    assert dz.min() < -3 * dz.max() * 0.9  # lee (falling northward) three times the stoss slope
    assert cv.counts["dunes_field"] == 1


def test_golombek_sizes_cover_the_law_area_fraction() -> None:
    rng = np.random.default_rng(5)
    k, area = 0.2, 20000.0
    d = golombek_diameters(k, 0.1, 5.0, area, rng)
    for dd, tol in ((0.2, 0.05), (0.5, 0.08), (1.0, 0.2)):
        covered = np.sum(np.pi * d[d >= dd] ** 2 / 4) / area
        expected = float(golombek_area_fraction(k, dd) - golombek_area_fraction(k, 5.0))
        assert covered == pytest.approx(expected, rel=tol)


def test_trask_counts_follow_the_equilibrium_law() -> None:
    rng = np.random.default_rng(2)
    area = 1e5
    d = trask_diameters(2.0, 100.0, area, rng)
    for dd in (2.0, 4.0, 8.0):
        expected = area * 10 ** -1.1 * (dd ** -2 - 100.0 ** -2)
        assert np.count_nonzero(d >= dd) == pytest.approx(expected, rel=4 / math.sqrt(expected))


def test_smooth_noise_is_unit_rms_and_seeded() -> None:
    a = smooth_noise((300, 300), 0.1, 2.0, np.random.default_rng(1))
    b = smooth_noise((300, 300), 0.1, 2.0, np.random.default_rng(1))
    assert a.dtype == np.float32 and np.array_equal(a, b)
    assert float(np.sqrt(np.mean(a.astype(np.float64) ** 2))) == pytest.approx(1.0, rel=0.05)
    # correlated: neighbours nearly equal, far samples not
    assert np.corrcoef(a[:, :-1].ravel(), a[:, 1:].ravel())[0, 1] > 0.9
