"""Slopes from shading: the law and its inverse, tilted planes rendered by the simulator's camera, the refusal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from paper_params import paper_digital_params

from avgs_fsw.core.geometry import CameraPose, ray_to_ground
from avgs_fsw.core.guidance import (
    Commands,
    Event,
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    initial_state,
    step,
)
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.slope import (
    along_sun_error_deg,
    central_means,
    footprint_slopes_deg,
    level_reference,
    ratio_for_slope,
    slope_from_ratio_deg,
    subframe_slopes_deg,
    too_steep,
)
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import InputError
from sim_bridge.camera import CameraParams, RadianceMap, render_scan
from sim_bridge.camera.render import mosaic_to_subframes
from sim_bridge.surface.model import Surface
from sim_bridge.surface.shading import Sun, shade

# ----------------------------------------------------------------------------- the law


@pytest.mark.parametrize("sun_deg", [10.0, 20.0, 30.0, 45.0, 60.0, 80.0])
def test_the_inverse_undoes_the_law_along_the_sun(sun_deg: float) -> None:
    tilts = np.linspace(-sun_deg + 0.5, min(40.0, 89.0 - sun_deg), 41)
    est = slope_from_ratio_deg(ratio_for_slope(tilts, sun_deg), sun_deg)
    assert np.allclose(est, tilts, atol=1e-9)


def test_level_ground_reads_level_and_a_shadow_reads_as_steep_as_the_sun() -> None:
    assert slope_from_ratio_deg(1.0, 30.0) == pytest.approx(0.0, abs=1e-12)
    assert slope_from_ratio_deg(0.0, 30.0) == pytest.approx(-30.0)
    assert slope_from_ratio_deg(-0.1, 30.0) == pytest.approx(-30.0)  # below the dark level
    assert slope_from_ratio_deg(5.0, 30.0) == pytest.approx(60.0)  # brighter than facing the sun: 90 - e
    assert too_steep(slope_from_ratio_deg(0.0, 30.0), 10.0, 2.0)


def test_tilt_across_the_sun_is_nearly_invisible() -> None:
    # 10 deg across a 30 deg sun reads 0.5 deg away: asin(sin e cos c) - e
    est = float(slope_from_ratio_deg(ratio_for_slope(0.0, 30.0, 10.0), 30.0))
    assert est == pytest.approx(math.degrees(math.asin(0.5 * math.cos(math.radians(10.0)))) - 30.0)
    assert -0.6 < est < -0.4


def test_the_albedo_error_grows_with_the_sun() -> None:
    low, high = along_sun_error_deg(30.0, 0.05), along_sun_error_deg(60.0, 0.05)
    assert low == pytest.approx(math.degrees(0.05 * math.tan(math.radians(30.0))))
    assert 1.5 < low < 1.8 and high > 2.5 * low
    # a 5 % brighter level patch reads as tilted toward the sun by about that much
    assert float(slope_from_ratio_deg(1.05, 30.0)) == pytest.approx(low, rel=0.05)


def test_bad_inputs_are_refused_naming_them() -> None:
    with pytest.raises(InputError, match="sun elevation 0.0 deg"):
        slope_from_ratio_deg(1.0, 0.0)
    with pytest.raises(InputError, match="sun elevation 90.0 deg"):
        slope_from_ratio_deg(1.0, 90.0)
    with pytest.raises(InputError, match="NaN or infinite"):
        slope_from_ratio_deg([1.0, math.nan], 30.0)
    with pytest.raises(InputError, match="reference 0.0"):
        footprint_slopes_deg([0.4], 0.0, 30.0)
    with pytest.raises(InputError, match="median brightness is 0.0"):
        level_reference(np.zeros((3, 3, 4, 4)))
    with pytest.raises(InputError, match=r"shape \(4, 4\)"):
        level_reference(np.ones((4, 4)))
    with pytest.raises(InputError, match="need 0 <= margin < limit"):
        too_steep([1.0], 10.0, 10.0)
    with pytest.raises(InputError, match=r"shape \(4, 4\)"):
        central_means(np.ones((4, 4)), 3)


def test_central_means_take_the_middle_of_each_subframe() -> None:
    sub = np.zeros((1, 2, 6, 6))
    sub[0, 0, 2:4, 2:4] = 1.0
    sub[0, 1, :, :] = 2.0
    m = central_means(sub, 2)
    assert m.tolist() == [[1.0, 2.0]]
    assert central_means(sub, 100).tolist() == [[4.0 / 36.0, 2.0]]  # clamped to the subframe


# ----------------------------------------------------------------------------- planes through the camera

SPACING = 0.25
ALT_M = 150.0
HALF_TAN = math.tan(math.radians(10.0))
FACET_HALF_M = 15.0
WINDOW_M = 10.0


def tilted_facet_scan(tilt_deg: float, downhill_az_deg: float, sun: Sun, seed: int = 3,
                      facet_half_m: float = FACET_HALF_M) -> np.ndarray:
    """A 3 x 3 scan from 150 m straight down on level ground holding a 30 m tilted facet at its centre.

    The facet is a raised block whose top is the plane (nothing nearby stands
    over it, so no shadow falls on it); the level ground around is most of the
    scan, so the scan's median is the level ground's brightness. Shaded by the
    simulator's law with its cast shadows and rendered by its camera with its noise.
    """
    n = int(round(120.0 / SPACING)) + 1
    o = -(n - 1) * SPACING / 2
    north = o + np.arange(n)[:, None] * SPACING
    east = o + np.arange(n)[None, :] * SPACING
    a = math.radians(downhill_az_deg)
    g = math.tan(math.radians(tilt_deg))
    plane = -g * (north * math.cos(a) + east * math.sin(a))
    inside = (np.abs(north) <= facet_half_m) & (np.abs(east) <= facet_half_m)
    lift = g * facet_half_m * math.sqrt(2.0) + 0.5
    h = np.where(inside, plane + lift, 0.0).astype(np.float32)
    surface = Surface(h, np.full(h.shape, 0.8, np.float32), SPACING, (o, o))
    scene = RadianceMap.build(surface, shade(surface, sun))
    req = ScanRequest(1, (0.0, 0.0), HALF_TAN)
    return render_scan(req, (0.0, 0.0, -ALT_M), NADIR_NORTH_UP_Q, scene, CameraParams(),
                       np.random.default_rng(seed))


def centre_estimate(sub: np.ndarray, sun_deg: float) -> float:
    sample_m = 2 * HALF_TAN * ALT_M / (3 * sub.shape[3])
    return float(subframe_slopes_deg(sub, sun_deg, int(round(WINDOW_M / sample_m)))[1, 1])


def along_sun_deg(tilt_deg: float, downhill_az_deg: float, sun_az_deg: float) -> float:
    """The plane's tilt toward the sun (the component of its slope along the sun line)."""
    d = math.radians(downhill_az_deg - sun_az_deg)
    return math.degrees(math.atan(math.tan(math.radians(tilt_deg)) * math.cos(d)))


#: The estimate against the plane's tilt along the sun, for planes facing along the sun line.
TOLERANCE_DEG = 0.5


@pytest.mark.parametrize("sun_deg", [20.0, 30.0, 45.0, 60.0])
@pytest.mark.parametrize("tilt_deg", [0.0, 5.0, 10.0, 15.0])
@pytest.mark.parametrize("facing", ["toward", "away"])
def test_a_plane_along_the_sun_reads_its_tilt(sun_deg: float, tilt_deg: float, facing: str) -> None:
    sun_az = 270.0
    downhill = sun_az if facing == "toward" else sun_az - 180.0
    est = centre_estimate(tilted_facet_scan(tilt_deg, downhill, Sun(sun_deg, sun_az)), sun_deg)
    expect = along_sun_deg(tilt_deg, downhill, sun_az)
    assert est == pytest.approx(expect, abs=TOLERANCE_DEG), (sun_deg, tilt_deg, facing, est)


@pytest.mark.parametrize(("sun_az", "offset_deg"), [(270.0, 45.0), (135.0, -60.0), (20.0, 135.0), (270.0, 90.0)])
def test_a_plane_off_the_sun_line_reads_its_component_along_it_and_never_more_than_its_slope(
        sun_az: float, offset_deg: float) -> None:
    sun_deg, tilt_deg = 30.0, 12.0
    downhill = sun_az + offset_deg
    est = centre_estimate(tilted_facet_scan(tilt_deg, downhill, Sun(sun_deg, sun_az)), sun_deg)
    along = along_sun_deg(tilt_deg, downhill, sun_az)
    across = math.degrees(math.atan(math.tan(math.radians(tilt_deg)) * abs(math.sin(math.radians(offset_deg)))))
    model = float(slope_from_ratio_deg(ratio_for_slope(along, sun_deg, across), sun_deg))
    assert est == pytest.approx(model, abs=TOLERANCE_DEG)
    # the across part only darkens: the reading lies between the along component less its bias and it
    bias = along - model
    assert 0.0 <= bias < 1.0
    assert abs(est) <= tilt_deg + TOLERANCE_DEG
    if offset_deg == 90.0:
        assert abs(est) < 1.0 + TOLERANCE_DEG  # across the sun: a steep plane reads as level


@pytest.mark.parametrize("sun_deg", [20.0, 30.0, 45.0])
def test_a_plane_above_the_limit_is_refused_and_one_below_is_not(sun_deg: float) -> None:
    for tilt, facing_az, refused in ((12.0, 270.0, True), (12.0, 90.0, True), (5.0, 270.0, False),
                                     (5.0, 90.0, False)):
        est = centre_estimate(tilted_facet_scan(tilt, facing_az, Sun(sun_deg, 270.0)), sun_deg)
        assert bool(too_steep(est, 10.0, 2.0)) is refused, (sun_deg, tilt, facing_az, est)


def test_the_level_ground_around_reads_level() -> None:
    # a 22 m facet: the corner subframes' central windows (12.6 m and more off the centre) are level ground;
    # those east of it (down-sun) lie in the block's shadow and read as steep as the sun
    sub = tilted_facet_scan(15.0, 270.0, Sun(30.0, 270.0), facet_half_m=11.0)
    sample_m = 2 * HALF_TAN * ALT_M / (3 * sub.shape[3])
    est = subframe_slopes_deg(sub, 30.0, int(round(WINDOW_M / sample_m)))
    assert abs(float(est[0, 0])) < TOLERANCE_DEG and abs(float(est[2, 0])) < TOLERANCE_DEG, est
    assert abs(float(est[1, 1]) - 15.0) < TOLERANCE_DEG
    assert est[1, 2] < -20.0  # in the shadow


# ----------------------------------------------------------------------------- the refusal in the site choice

S = 1_000_000
SUN = {"sun_elevation_deg": 30.0, "sun_azimuth_deg": 270.0}


def _vehicle(t_s: float, alt_m: float) -> VehicleState:
    return VehicleState(int(round(t_s * S)), (0.0, 0.0, -alt_m), (0.0, 0.0, 6.0), att_q_wxyz=(1.0, 0.0, 0.0, 0.0),
                        alt_agl_m=alt_m, gimbal_q_wxyz=NADIR_NORTH_UP_Q)


def _mosaic(seed: int, smooth: dict[tuple[int, int], tuple[float, float]], radius: int) -> np.ndarray:
    """A 120 x 120 mosaic of rough ground about 0.5, with smooth squares at (level, roughness)."""
    rng = np.random.default_rng(seed)
    img = 0.5 + 0.2 * (rng.random((120, 120)) - 0.5)
    yy, xx = np.mgrid[0:120, 0:120]
    for (r, c), (level, rough) in smooth.items():
        disc = (np.abs(yy - r) <= radius) & (np.abs(xx - c) <= radius)
        img[disc] = level + rough * (rng.random(int(disc.sum())) - 0.5)
    return mosaic_to_subframes(img.astype(np.float32), (3, 3), (40, 40))


def _first_decision(params: GuidanceParams, sub: np.ndarray, alt_m: float) -> tuple[GuidanceState, Commands,
                                                                                      tuple[Event, ...]]:
    s, cmd, _ = step(initial_state(), GuidanceInputs(0, _vehicle(0.0, alt_m), None), params)
    assert cmd.scan_request is not None and s.mode is Mode.ACQUIRE
    pose = CameraPose((0.0, 0.0, -alt_m), NADIR_NORTH_UP_Q)
    scan = Scan(cmd.scan_request, 1, int(0.05 * S), sub, pose.pos_ned_m, pose.q_wxyz)
    s, cmd, ev = step(s, GuidanceInputs(S, _vehicle(1.0, alt_m), scan), params)
    assert s.mode is Mode.TRACK
    return s, cmd, ev


@pytest.mark.parametrize("refusal", [True, False])
def test_a_smooth_subframe_bright_as_a_slope_facing_the_sun_is_refused(refusal: bool) -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  samples=(40, 40), slope_refusal=refusal, **SUN)
    # subframe (0, 2) smooth and 1.36 times as bright as the rest: 12.8 deg toward a 30 deg sun;
    # subframe (2, 0) smooth and level, its texture higher
    sub = _mosaic(1, {(20, 100): (0.68, 0.004), (100, 20): (0.5, 0.02)}, 19)
    s, cmd, ev = _first_decision(params, sub, 600.0)
    refused = [e for e in ev if e.kind == "slope_refused"]
    if refusal:
        assert cmd.chosen_index == (2, 0)
        assert len(refused) == 1 and refused[0].data["count"] == 1
        assert refused[0].data["steepest_deg"] == pytest.approx(12.8, abs=0.5)
    else:
        assert cmd.chosen_index == (0, 2)
        assert not refused


def test_without_the_sun_nothing_is_refused() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  samples=(40, 40))
    s, cmd, ev = _first_decision(params, _mosaic(1, {(20, 100): (0.68, 0.004), (100, 20): (0.5, 0.02)}, 19), 600.0)
    assert cmd.chosen_index == (0, 2) and not [e for e in ev if e.kind == "slope_refused"]


def test_when_every_subframe_reads_steep_none_is_refused() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  samples=(40, 40), **SUN)
    sub = _mosaic(1, {(20, 100): (0.68, 0.004)}, 19)
    sub[:] = 0.0  # a black scan: no level-ground reference
    sub[0, 2] = 0.68
    s, cmd, ev = _first_decision(params, sub, 600.0)
    assert cmd.chosen_index is not None and not [e for e in ev if e.kind == "slope_refused"]


@pytest.mark.parametrize("refusal", [True, False])
def test_below_spot_alt_a_bright_smooth_window_is_refused(refusal: bool) -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  scan_placement="centre", spot_alt_m=100.0, spot_window_m=2.0, samples=(40, 40),
                                  activation_alt_m=1000.0, slope_refusal=refusal, **SUN)
    s, cmd, _ = _first_decision(params, _mosaic(1, {}, 1), 60.0)
    req = cmd.scan_request
    assert req is not None
    pose = CameraPose((0.0, 0.0, -60.0), NADIR_NORTH_UP_Q)
    # two smooth squares: one 1.36 times as bright (a slope toward the sun), one level
    sub = _mosaic(2, {(30, 30): (0.68, 0.004), (90, 90): (0.5, 0.004)}, 9)
    scan = Scan(req, 2, int(1.05 * S), sub, pose.pos_ned_m, pose.q_wxyz)
    s, cmd, ev = step(s, GuidanceInputs(2 * S, _vehicle(2.0, 59.0), scan), params)
    assert s.site_ne_m is not None
    h = req.half_width_tan

    def ground(row: float, col: float) -> tuple[float, float]:
        g = ray_to_ground(pose, req.center_tan[0] - h + 2 * h * (col + 0.5) / 120,
                          req.center_tan[1] - h + 2 * h * (row + 0.5) / 120, 0.0)
        assert g is not None
        return g

    pix = 2 * h * 60.0 / 120
    target = ground(90, 90) if refusal else ground(30, 30)
    assert math.dist(s.site_ne_m, target) < 5 * pix
    windows = [e for e in ev if e.kind == "slope_refused" and e.data["candidates"] == "windows"]
    assert bool(windows) is refusal


@pytest.mark.parametrize(("smooth", "expect"), [
    # a refused subframe beside the smooth centre: the centre's row and column still win
    ({(60, 60): (0.5, 0.004), (60, 20): (0.68, 0.2)}, (1, 1)),
    # the row-column choice itself refused: the lowest other subframe
    ({(60, 60): (0.68, 0.004), (100, 20): (0.5, 0.05)}, (2, 0)),
])
def test_with_the_row_column_rule_a_refused_subframe_spoils_nothing_else(
        smooth: dict[tuple[int, int], tuple[float, float]], expect: tuple[int, int]) -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="digital", rule="row-column",
                                  samples=(40, 40), **SUN)
    s, cmd, ev = _first_decision(params, _mosaic(1, smooth, 19), 600.0)
    assert cmd.chosen_index == expect
    refused = [e for e in ev if e.kind == "slope_refused"]
    assert len(refused) == 1 and refused[0].data["count"] == 1
