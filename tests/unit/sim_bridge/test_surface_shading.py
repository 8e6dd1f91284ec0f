"""Shading: F = cos(theta) to the sun, albedo, cast shadows from the heights, the paper's 8 gray levels."""

import math

import numpy as np
import pytest

from sim_bridge.surface.features import Boulder, Canvas, Rock
from sim_bridge.surface.model import Surface
from sim_bridge.surface.shading import (
    Sun,
    cast_shadows,
    paper_levels_to_gray8,
    quantize_paper,
    shade,
    to_gray8,
)


def _plane(slope_deg: float, facing_az_deg: float, n: int = 101, spacing: float = 0.5) -> Surface:
    """A plane whose downhill side faces `facing_az_deg` (its normal leans that way)."""
    x = (np.arange(n) - n // 2) * spacing
    t = math.tan(math.radians(slope_deg))
    a = math.radians(facing_az_deg)
    z = -t * (math.cos(a) * x[:, None] + math.sin(a) * x[None, :])
    return Surface(z.astype(np.float32), np.full((n, n), 0.7, np.float32), spacing)


@pytest.mark.parametrize("elevation", [10.0, 30.0, 60.0, 90.0])
def test_flat_ground_follows_cos_theta(elevation: float) -> None:
    s = _plane(0.0, 0.0)
    rad = shade(s, Sun(elevation, 123.0))
    assert np.allclose(rad, 0.7 * math.sin(math.radians(elevation)), atol=1e-6)


@pytest.mark.parametrize(("slope", "facing", "sun_el", "sun_az"),
                         [(20.0, 90.0, 30.0, 90.0), (20.0, 270.0, 30.0, 90.0), (35.0, 10.0, 45.0, 200.0),
                          (15.0, 45.0, 60.0, 0.0)])
def test_tilted_ground_follows_cos_theta(slope: float, facing: float, sun_el: float, sun_az: float) -> None:
    s = _plane(slope, facing)
    sun = Sun(sun_el, sun_az)
    sl, fa = math.radians(slope), math.radians(facing)
    normal = np.array([math.sin(sl) * math.cos(fa), math.sin(sl) * math.sin(fa), math.cos(sl)])
    cos_t = float(normal @ np.array(sun.direction_neu))
    rad = shade(s, sun, shadows=False)
    assert np.allclose(rad[5:-5, 5:-5], 0.7 * max(cos_t, 0.0), atol=1e-5)


def test_a_slope_facing_away_steeper_than_the_sun_is_dark() -> None:
    s = _plane(40.0, 270.0)  # faces west
    rad = shade(s, Sun(30.0, 90.0))  # sun in the east, 30 deg up
    assert np.all(rad[5:-5, 5:-5] == 0.0)


def _shadow_end(z: np.ndarray, spacing: float, half: float, sun: Sun, start_m: float) -> tuple[float, float]:
    """How far from the centre the shadow reaches away from the sun, and the most shadow toward it."""
    sh = cast_shadows(z, spacing, sun)
    az = math.radians(sun.azimuth_deg)

    def along(t: float) -> float:  # at distance t from the centre toward (+) or away from (-) the sun
        i = int(round((t * math.cos(az) + half) / spacing))
        j = int(round((t * math.sin(az) + half) / spacing))
        return float(sh[i, j])

    ts = np.arange(start_m, half - 0.5, 0.01)
    away = np.array([along(-t) for t in ts])
    toward = np.array([along(t) for t in ts])
    return float(ts[np.nonzero(away > 0.5)[0].max()]), float(toward.max())


@pytest.mark.parametrize(("elevation", "azimuth"), [(30.0, 90.0), (45.0, 0.0), (20.0, 225.0)])
def test_boulder_shadow_falls_away_from_the_sun_with_its_length(elevation: float, azimuth: float) -> None:
    spacing, n, radius, half = 0.05, 481, 1.0, 12.0
    cv = Canvas((n, n), spacing, (-half, -half))
    z = cv.take_ground()
    cv.place_bodies(z, [Boulder(0.0, 0.0, 2 * radius, 2 * radius)])  # a sphere resting on the ground
    sun = Sun(elevation, azimuth)
    end, toward = _shadow_end(z, spacing, half, sun, radius + 0.1)
    el = math.radians(elevation)
    assert toward == 0.0
    assert end == pytest.approx(radius * (1 + math.cos(el)) / math.sin(el), abs=2 * spacing)  # tangent ray
    # and the shadow darkens the shading there
    s = Surface(z, np.ones_like(z), spacing, (-half, -half))
    rad = shade(s, sun)
    az = math.radians(azimuth)
    i = int(round((-(radius + 0.5) * math.cos(az) + half) / spacing))
    j = int(round((-(radius + 0.5) * math.sin(az) + half) / spacing))
    assert rad[i, j] == 0.0 and rad[5, 5] == pytest.approx(math.sin(el), abs=1e-6)


@pytest.mark.parametrize(("elevation", "azimuth"), [(30.0, 300.0), (50.0, 135.0)])
def test_a_slender_rock_casts_height_over_tan_elevation(elevation: float, azimuth: float) -> None:
    spacing, n, half, height = 0.05, 401, 10.0, 2.0
    cv = Canvas((n, n), spacing, (-half, -half))
    z = cv.take_ground()
    cv.place_bodies(z, [Rock(0.0, 0.0, 0.4, height)])
    end, toward = _shadow_end(z, spacing, half, Sun(elevation, azimuth), 0.25)
    assert toward == 0.0
    assert end == pytest.approx(height / math.tan(math.radians(elevation)), rel=0.03)


def test_no_shadow_on_open_ground_and_none_at_zenith() -> None:
    s = _plane(5.0, 33.0)
    assert cast_shadows(s.heights_m, s.spacing_m, Sun(20.0, 200.0)).max() == 0.0
    cv = Canvas((101, 101), 0.1, (-5.0, -5.0))
    z = cv.take_ground()
    cv.place_bodies(z, [Boulder(0.0, 0.0, 2.0, 1.0)])
    assert cast_shadows(z, 0.1, Sun(90.0, 0.0)).max() == 0.0


def test_paper_gray_levels() -> None:
    f = np.array([1.0, 0.9, 0.8, 0.5, 0.2, 0.1, 0.01, 0.0, -0.5, 1.5], dtype=np.float32)
    assert quantize_paper(f).tolist() == [0, 0, 1, 3, 5, 6, 6, 7, 7, 0]
    levels = quantize_paper(np.linspace(0, 1, 1000))
    assert set(levels.tolist()) == set(range(8)) and np.all(np.diff(levels.astype(int)) <= 0)
    assert np.count_nonzero(levels == 7) == 1  # only F = 0: shadow, or facing away
    assert paper_levels_to_gray8(np.arange(8)).tolist() == [255, 219, 182, 146, 109, 73, 36, 0]


def test_gray8() -> None:
    assert to_gray8(np.array([0.0, 0.5, 1.0, 2.0, -1.0])).tolist() == [0, 128, 255, 255, 0]


def test_sun_is_checked() -> None:
    with pytest.raises(ValueError, match="elevation"):
        Sun(0.0, 10.0)
    n, e, u = Sun(30.0, 90.0).direction_neu
    assert (n, e, u) == pytest.approx((0.0, math.cos(math.radians(30)), 0.5))
