"""Footprint-scale site choice (avgs_fsw.core.spot) and its use in the guidance below spot_alt_m."""

from __future__ import annotations

import math

import numpy as np
import pytest
from paper_params import paper_digital_params

from avgs_fsw.core.geometry import CameraPose, ray_to_ground, rays_to_ground
from avgs_fsw.core.guidance import GuidanceInputs, GuidanceParams, Mode, initial_state, step
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.spot import (
    best_spot,
    mosaic,
    relief_heights,
    relief_score,
    shadow_clearance,
    shadow_score,
    spot_map,
    window_samples_for,
)
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import InputError, ParamError
from sim_bridge.camera.render import mosaic_to_subframes

S = 1_000_000


def request(center: tuple[float, float] = (0.0, 0.0), half: float = 0.1) -> ScanRequest:
    return ScanRequest(request_id=1, center_tan=center, half_width_tan=half, grid=(3, 3), samples=(40, 40))


def rough_scan(smooth_at: tuple[int, int] | None, radius: int, seed: int = 0,
               bright: tuple[int, int] | None = None) -> np.ndarray:
    """(3, 3, 40, 40) subframes of a 120 x 120 mosaic: noise everywhere but a smooth disc."""
    rng = np.random.default_rng(seed)
    img = 0.5 + 0.2 * (rng.random((120, 120)) - 0.5)
    yy, xx = np.mgrid[0:120, 0:120]
    if smooth_at is not None:
        disc = (yy - smooth_at[0]) ** 2 + (xx - smooth_at[1]) ** 2 <= radius ** 2
        img[disc] = 0.5 + 0.02 * (rng.random(int(disc.sum())) - 0.5)
    if bright is not None:  # a smooth but bright (sunward-sloping) disc
        disc = (yy - bright[0]) ** 2 + (xx - bright[1]) ** 2 <= radius ** 2
        img[disc] = 0.8
    return mosaic_to_subframes(img.astype(np.float32), (3, 3), (40, 40))


def test_mosaic_is_the_cameras_layout() -> None:
    img = np.arange(120 * 120, dtype=np.float32).reshape(120, 120)
    assert np.array_equal(mosaic(mosaic_to_subframes(img, (3, 3), (40, 40))), img)


def test_the_smooth_patch_wins_wherever_it_lies() -> None:
    for centre in ((30, 85), (77, 14), (60, 60)):
        sm = spot_map(rough_scan(centre, 12), request(), window_samples=12)
        i, j = best_spot(sm.score, np.ones_like(sm.score, dtype=bool)) or (-1, -1)
        # the window's centre is inside the disc, in tangent terms too
        u, v = sm.center_tan[i, j]
        col = (u + 0.1) / 0.2 * 120
        row = (v + 0.1) / 0.2 * 120
        assert math.hypot(row - centre[0], col - centre[1]) < 12 - 6 + 1.5


def test_a_mask_and_hysteresis_are_obeyed() -> None:
    sm = spot_map(rough_scan((30, 85), 12), request(), window_samples=12)
    allowed = np.ones_like(sm.score, dtype=bool)
    best = best_spot(sm.score, allowed)
    assert best is not None
    allowed[best] = False
    second = best_spot(sm.score, allowed)
    assert second is not None and second != best
    # a current site scoring about the same keeps its place under a 10 % margin
    assert best_spot(sm.score, np.ones_like(allowed), current_score=float(sm.score[best]) * 1.05,
                     margin=0.1) is None
    assert best_spot(sm.score, np.ones_like(allowed), current_score=float(sm.score[best]) * 2.0,
                     margin=0.1) == best
    assert best_spot(sm.score, np.zeros_like(allowed)) is None


def test_bad_inputs_are_named() -> None:
    with pytest.raises(InputError, match="window of 1 samples"):
        spot_map(rough_scan(None, 0), request(), window_samples=1)
    with pytest.raises(InputError, match="need \\(rows, cols, lines, elements\\)"):
        spot_map(np.zeros((3, 40, 40)), request(), window_samples=4)
    with pytest.raises(InputError, match="footprint"):
        window_samples_for(-1.0, 10.0, 300)
    assert window_samples_for(4.0, 20.0, 300) == 60
    assert window_samples_for(40.0, 20.0, 300) == 300


def _vehicle(t_s: float, alt_m: float) -> VehicleState:
    return VehicleState(int(round(t_s * S)), (0.0, 0.0, -alt_m), (0.0, 0.0, 6.0), att_q_wxyz=(1.0, 0.0, 0.0, 0.0),
                        alt_agl_m=alt_m, gimbal_q_wxyz=NADIR_NORTH_UP_Q)


def test_below_spot_alt_the_site_is_the_smooth_patch_not_a_subframe_centre() -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  scan_placement="centre", spot_alt_m=100.0, spot_window_m=2.0,
                                  samples=(40, 40), activation_alt_m=1000.0)
    s, cmd, _ = step(initial_state(), GuidanceInputs(0, _vehicle(0.0, 60.0), None), params)
    req = cmd.scan_request
    assert req is not None and s.mode is Mode.ACQUIRE
    pose = CameraPose((0.0, 0.0, -60.0), NADIR_NORTH_UP_Q)
    # first decision: subframe centres (no site yet)
    sub = rough_scan((75, 30), 9, seed=1)
    scan = Scan(req, 1, int(0.05 * S), sub, pose.pos_ned_m, pose.q_wxyz)
    s, cmd, _ = step(s, GuidanceInputs(S, _vehicle(1.0, 60.0), scan), params)
    assert s.mode is Mode.TRACK and s.site_ne_m is not None
    first = s.site_ne_m
    req2 = cmd.scan_request
    assert req2 is not None
    # second: the spot stage puts the site inside the disc, off the subframe centre
    scan2 = Scan(req2, 2, int(1.05 * S), rough_scan((75, 30), 9, seed=2), pose.pos_ned_m, pose.q_wxyz)
    s, cmd, ev = step(s, GuidanceInputs(2 * S, _vehicle(2.0, 59.0), scan2), params)
    site = s.site_ne_m
    assert site is not None and site != first
    h = req2.half_width_tan
    disc_uv = (req2.center_tan[0] - h + 2 * h * 30.5 / 120, req2.center_tan[1] - h + 2 * h * 75.5 / 120)
    disc = ray_to_ground(pose, disc_uv[0], disc_uv[1], 0.0)
    assert disc is not None
    pix = 2 * h * 60.0 / 120  # metres per sample at 60 m
    assert math.dist(site, disc) < 4 * pix
    centres = rays_to_ground(pose, np.array([[req2.center_tan[0] + du, req2.center_tan[1] + dv]
                                             for du in (-2 * h / 3, 0, 2 * h / 3) for dv in (-2 * h / 3, 0, 2 * h / 3)]), 0.0)
    assert min(math.dist(site, tuple(c)) for c in centres) > 2 * pix
    assert any(e.kind == "decision" for e in ev)


@pytest.mark.parametrize("hold_alt_m", [0.0, 59.5])
def test_below_the_hold_altitude_the_spot_stage_keeps_the_site(hold_alt_m: float) -> None:
    params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                  scan_placement="centre", spot_alt_m=100.0, spot_window_m=2.0, hold_alt_m=hold_alt_m,
                                  samples=(40, 40), activation_alt_m=1000.0)
    pose = CameraPose((0.0, 0.0, -60.0), NADIR_NORTH_UP_Q)
    s, cmd, _ = step(initial_state(), GuidanceInputs(0, _vehicle(0.0, 60.0), None), params)
    assert cmd.scan_request is not None
    scan = Scan(cmd.scan_request, 1, int(0.05 * S), rough_scan((75, 30), 9, seed=1), pose.pos_ned_m, pose.q_wxyz)
    s, cmd, _ = step(s, GuidanceInputs(S, _vehicle(1.0, 60.0), scan), params)  # above the hold: a site
    first = s.site_ne_m
    assert first is not None and cmd.scan_request is not None
    scan2 = Scan(cmd.scan_request, 2, int(1.05 * S), rough_scan((75, 30), 9, seed=2), pose.pos_ned_m, pose.q_wxyz)
    s, _, _ = step(s, GuidanceInputs(2 * S, _vehicle(2.0, 59.0), scan2), params)
    if hold_alt_m > 0.0:
        assert s.site_ne_m == first  # 59 m is below the hold: the smoother spot is not taken
    else:
        assert s.site_ne_m != first


class FirstDecision:
    """The first decision over one 3 x 3 scan of 40 x 40 samples, from 600 m straight down."""

    def __init__(self, sub: np.ndarray, **guidance: float) -> None:
        params = paper_digital_params(placement_lead_s=0.0, response_aware_steering=False, fom="gradient", rule="min",
                                      scan_placement="centre", samples=(40, 40), activation_alt_m=1000.0, **guidance)
        s, cmd, _ = step(initial_state(), GuidanceInputs(0, _vehicle(0.0, 600.0), None), params)
        assert cmd.scan_request is not None
        self.request = req = cmd.scan_request
        pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
        scan = Scan(req, 1, int(0.05 * S), sub, pose.pos_ned_m, pose.q_wxyz)
        s, cmd, _ = step(s, GuidanceInputs(S, _vehicle(1.0, 600.0), scan), params)
        assert s.site_ne_m is not None
        self.site, self.next_request = s.site_ne_m, cmd.scan_request
        h = req.half_width_tan
        self.sample_m = 2 * h * 600.0 / 120
        disc = ray_to_ground(pose, req.center_tan[0] - h + 2 * h * 40.5 / 120,
                             req.center_tan[1] - h + 2 * h * 40.5 / 120, 0.0)
        assert disc is not None
        self.to_disc_m = math.dist(self.site, disc)  # the disc of rough_scan((40, 40), ...)
        centres = rays_to_ground(pose, np.array([[req.center_tan[0] + du, req.center_tan[1] + dv]
                                                 for du in (-2 * h / 3, 0, 2 * h / 3)
                                                 for dv in (-2 * h / 3, 0, 2 * h / 3)]), 0.0)
        self.to_centre_m = min(math.dist(self.site, tuple(c)) for c in centres)


@pytest.mark.parametrize("fraction", [0.0, 0.15])
def test_the_survey_puts_the_first_site_in_the_smooth_area(fraction: float) -> None:
    # a smooth area straddling the corner of four subframes, dilute in each of them
    d = FirstDecision(rough_scan((40, 40), 14, seed=3), survey_window_fraction=fraction)
    if fraction > 0.0:
        assert d.to_disc_m < 6 * d.sample_m  # inside the 14-sample disc
    else:
        assert d.to_centre_m < 1e-6  # without the survey: one of the nine centres, none of them in the disc
        assert d.to_disc_m > 14 * d.sample_m


@pytest.mark.parametrize("smooth", [True, False])
def test_the_survey_takes_only_a_distinctly_smoother_window(smooth: bool) -> None:
    # with the disc: its windows score about a tenth of the median; without: all within noise of it
    d = FirstDecision(rough_scan((40, 40) if smooth else None, 14, seed=3),
                      survey_window_fraction=0.15, survey_distinct_ratio=0.76)
    if smooth:
        assert d.to_disc_m < 6 * d.sample_m
    else:
        assert d.to_centre_m < 1e-6  # no distinct area: the first site is a subframe centre, as without the survey


@pytest.mark.parametrize("max_level", [0.0, 1.3])
def test_the_survey_can_refuse_a_smooth_window_much_brighter_than_the_rest(max_level: float) -> None:
    # a smooth disc 1.6 times the scan's mean level: a slope facing a low sun, to the texture as smooth as level ground
    d = FirstDecision(rough_scan(None, 14, seed=3, bright=(40, 40)), survey_window_fraction=0.15,
                      survey_max_level=max_level)
    if max_level > 0.0:
        assert d.to_disc_m > 10 * d.sample_m  # not in the disc's bright core (a window over its edge may do)
    else:
        assert d.to_disc_m < 6 * d.sample_m


def test_the_first_scan_can_be_wider_and_the_scans_after_the_first_site_are_not() -> None:
    d = FirstDecision(rough_scan((40, 40), 14, seed=3), survey_window_fraction=0.15, first_scan_sfv_full_deg=40.0)
    assert d.request.half_width_tan == pytest.approx(math.tan(math.radians(20.0)))
    # the wide scan's windows are on its own ground: the site lies in the disc at the wide scan's scale
    assert d.to_disc_m < 6 * d.sample_m
    assert d.next_request is not None
    assert d.next_request.half_width_tan == pytest.approx(math.tan(math.radians(10.0)))


def test_a_first_scan_wider_than_the_total_field_of_view_is_refused_by_name() -> None:
    with pytest.raises(ParamError, match="first_scan_sfv_full_deg"):
        GuidanceParams(first_scan_sfv_full_deg=60.0, tfv_full_deg=60.0)


def _rocky(shadows: list[tuple[int, int, int]], seed: int = 0) -> np.ndarray:
    """A 120 x 120 mosaic of fine grain (many tiny dark specks) with square shadows (row, col, side)."""
    rng = np.random.default_rng(seed)
    img = 0.5 + 0.05 * (rng.random((120, 120)) - 0.5)
    specks = rng.random((120, 120)) < 0.04  # single-sample shadows of grains: too small to count
    img[specks] = 0.3
    for r, c, side in shadows:
        img[r:r + side, c:c + side] = 0.1
    return mosaic_to_subframes(img.astype(np.float32), (3, 3), (40, 40))


def test_shadow_clearance_counts_large_shadows_only() -> None:
    sub = _rocky([(20, 20, 4), (90, 100, 1)])
    # 0.1 m samples: the 4 x 4 shadow is 0.16 m^2, the single samples 0.01 m^2
    c = shadow_clearance(sub, 0.1, threshold=0.25, min_area_m2=0.1)
    assert c[21, 21] == 0.0
    assert c[21, 30] == pytest.approx(0.7, abs=0.11)  # 7 samples right of the shadow's edge
    assert c[91, 101] > 5.0  # the lone dark sample does not count
    assert np.all(np.isinf(shadow_clearance(_rocky([]), 0.1, min_area_m2=0.1)))
    with pytest.raises(InputError, match="sample size"):
        shadow_clearance(sub, 0.0)
    with pytest.raises(InputError, match="shadow threshold"):
        shadow_clearance(sub, 0.1, threshold=1.5)


def test_shadow_score_picks_the_window_far_from_every_large_shadow() -> None:
    # large shadows everywhere, up to the edges, but around (60, 45)
    shadows = [(r, c, 4) for r in range(0, 117, 12) for c in range(0, 117, 12)
               if math.hypot(r + 2 - 60, c + 2 - 45) > 22]
    sub = _rocky(shadows, seed=2)
    sm = spot_map(sub, request(), window_samples=12)
    score = shadow_score(shadow_clearance(sub, 0.1, min_area_m2=0.1), sm, cap_m=1.5)
    assert np.all(score > 0.0)
    pick = best_spot(score, np.ones_like(score, dtype=bool))
    assert pick is not None
    u, v = sm.center_tan[pick]
    row, col = (v + 0.1) / 0.2 * 120, (u + 0.1) / 0.2 * 120
    assert math.hypot(row - 60, col - 45) < 14  # inside the shadow-free disc (radius 22, minus the cap)
    assert float(score[pick]) < 0.1  # at the cap: as far from the shadows as it counts
    with pytest.raises(InputError, match="clearance cap"):
        shadow_score(np.zeros((120, 120)), sm, cap_m=0.0)


@pytest.mark.parametrize("bounded", [False, True])
def test_the_spot_choice_keeps_to_the_site_bound(bounded: bool) -> None:
    from dataclasses import replace

    from avgs_fsw.core.impact import ImpactPrediction
    from avgs_fsw.core.site import _spot_choice

    params = paper_digital_params(fom="gradient", rule="min", spot_alt_m=100.0, spot_window_m=2.0, samples=(40, 40),
                                  site_bound="first-scan" if bounded else "none")
    pose = CameraPose((0.0, 0.0, -60.0), NADIR_NORTH_UP_Q)
    req = request(half=0.1)
    scan = Scan(req, 1, 0, rough_scan((75, 30), 9, seed=4), pose.pos_ned_m, pose.q_wxyz)
    disc = ray_to_ground(pose, -0.1 + 0.2 * 30.5 / 120, -0.1 + 0.2 * 75.5 / 120, 0.0)
    assert disc is not None
    # a bound (north min, north max, east min, east max) that leaves the smooth disc outside
    n, e = disc
    box = (n + 2.0, n + 8.0, e + 2.0, e + 8.0) if n < 0 else (n - 8.0, n - 2.0, e + 2.0, e + 8.0)
    s = replace(initial_state(), site_ne_m=(0.0, 0.0), site_bound_ne_m=box)
    pred = ImpactPrediction((0.0, 0.0), 10.0, 5.0, 0.0, 0.0, 0.0)
    got = _spot_choice(s, scan, pose, 0.0, pred, params)
    assert got is not None
    site = got[0]
    if bounded:
        assert box[0] <= site[0] <= box[1] and box[2] <= site[1] <= box[3]
    else:
        assert math.dist(site, disc) < 1.0  # unbounded: the smooth disc itself


def _shaded_rocks(rocks: list[tuple[float, float, float, float]], sun_az_deg: float, n: int = 200,
                  spacing_m: float = 0.05, seed: int = 0) -> np.ndarray:
    """A nadir, north-up mosaic (rows southward) of flat ground with rocks (north_m, east_m, radius_m, height_m).

    Shaded by the simulator's own photometry (Lambert, cast shadows) under a 30 deg sun, on an albedo that
    rises by a quarter from west to east, with a few millimetres of fine relief.
    """
    from sim_bridge.surface.shading import Sun, cast_shadows, cos_incidence

    rng = np.random.default_rng(seed)
    nn, ee = np.mgrid[0:n, 0:n] * spacing_m
    z = 0.003 * rng.standard_normal((n, n))
    for rn, re_, r, h in rocks:
        d2 = ((nn - rn) ** 2 + (ee - re_) ** 2) / (r * r)
        z = np.maximum(z, h * np.sqrt(np.clip(1.0 - d2, 0.0, None)))
    z32 = z.astype(np.float32)
    sun = Sun(30.0, sun_az_deg)
    albedo = 0.7 + 0.2 * ee / ee.max()
    rad = albedo * np.maximum(cos_incidence(z32, spacing_m, sun), 0.0) * (1.0 - cast_shadows(z32, spacing_m, sun))
    return mosaic_to_subframes(rad[::-1].astype(np.float32), (5, 5), (n // 5, n // 5))


@pytest.mark.parametrize("sun_az", [270.0, 300.0, 45.0])
def test_relief_heights_tell_a_tall_rock_from_a_low_one_by_their_shading(sun_az: float) -> None:
    tall, low = (3.0, 3.0, 0.5, 0.30), (7.0, 7.0, 0.4, 0.08)
    sub = _shaded_rocks([tall, low], sun_az)
    a = math.radians(sun_az)
    toward = (math.sin(a), -math.cos(a))  # x east, y south in a north-up mosaic
    z = relief_heights(sub, 0.05, toward, 30.0)
    rows, cols = np.mgrid[0:200, 0:200]
    north, east = (199 - rows) * 0.05, cols * 0.05

    def peak(rock: tuple[float, float, float, float]) -> float:
        return float(z[np.hypot(north - rock[0], east - rock[1]) < rock[2] + 0.3].max())

    far = (np.hypot(north - tall[0], east - tall[1]) > 2.5) & (np.hypot(north - low[0], east - low[1]) > 2.5) \
        & (rows > 20) & (rows < 180) & (cols > 20) & (cols < 180)
    assert 0.15 < peak(tall) < 0.45  # 0.22 m measured: relative to the mean over 3 m along the sun
    assert peak(low) < 0.4 * peak(tall)
    assert float(np.abs(z[far]).max()) < 0.05  # flat ground is flat, whatever its albedo
    # the same scene taken with the sun on the wrong side: the tall rock is no longer measured right
    wrong = relief_heights(sub, 0.05, (-toward[0], -toward[1]), 30.0)
    near_tall = np.hypot(north - tall[0], east - tall[1]) < tall[2] + 0.3
    assert abs(float(wrong[near_tall].max()) - peak(tall)) > 0.05 or float(wrong[near_tall].min()) < -0.1


def test_relief_score_puts_the_footprint_between_the_tall_rocks() -> None:
    # tall rocks everywhere but around (5, 5) m; low ones there
    rocks = [(0.7 + 1.6 * i, 0.7 + 1.6 * j, 0.35, 0.28) for i in range(6) for j in range(6)
             if math.hypot(0.7 + 1.6 * i - 5.0, 0.7 + 1.6 * j - 5.0) > 2.6]
    rocks += [(5.0, 5.0, 0.3, 0.06), (4.2, 5.6, 0.3, 0.06)]
    sub = _shaded_rocks(rocks, 270.0, seed=3)
    sm = spot_map(sub, request(half=0.1), window_samples=40)
    z = relief_heights(sub, 0.05, (-1.0, 0.0), 30.0)
    score = relief_score(z, sm, footprint_samples=30)
    assert np.all(score > 0.0)
    pick = best_spot(score, np.ones_like(score, dtype=bool))
    assert pick is not None
    u, v = sm.center_tan[pick]
    row, col = (v + 0.1) / 0.2 * 200, (u + 0.1) / 0.2 * 200
    north, east = (199 - row) * 0.05, col * 0.05
    tall = [(n, e) for n, e, _, h in rocks if h > 0.2]
    assert min(math.hypot(north - n, east - e) for n, e in tall) > 1.1  # the 1.5 m square misses every tall rock
    assert math.hypot(north - 5.0, east - 5.0) < 2.0
    with pytest.raises(InputError, match="footprint"):
        relief_score(z, sm, footprint_samples=0)


def test_relief_inputs_and_the_missing_sun_are_named() -> None:
    sub = _shaded_rocks([], 270.0)
    with pytest.raises(InputError, match="sun elevation"):
        relief_heights(sub, 0.05, (1.0, 0.0), 90.0)
    with pytest.raises(InputError, match="direction to the sun"):
        relief_heights(sub, 0.05, (0.0, 0.0), 30.0)
    with pytest.raises(InputError, match="sample size"):
        relief_heights(sub, -1.0, (1.0, 0.0), 30.0)
    with pytest.raises(ParamError, match="sun_elevation_deg"):
        GuidanceParams(spot_score="relief")
    assert GuidanceParams(spot_score="relief", sun_elevation_deg=30.0).spot_score == "relief"


@pytest.mark.parametrize(("yaw_deg", "sun_az"), [(0.0, 270.0), (90.0, 270.0), (30.0, 300.0)])
def test_the_sun_is_put_in_the_mosaic_through_the_cameras_pose(yaw_deg: float, sun_az: float) -> None:
    from avgs_fsw.core.rotation import quat_from_axis_angle, quat_multiply
    from avgs_fsw.core.site import _sun_in_mosaic

    yaw = quat_from_axis_angle((0.0, 0.0, 1.0), math.radians(yaw_deg))
    pose = CameraPose((0.0, 0.0, -80.0), quat_multiply(yaw, NADIR_NORTH_UP_Q))
    req = request(center=(0.02, -0.01))
    xy = _sun_in_mosaic(pose, req, 0.0, GuidanceParams(sun_elevation_deg=30.0, sun_azimuth_deg=sun_az))
    assert xy is not None
    # a step along that mosaic direction moves the ground point toward the sun
    c = np.asarray(req.center_tan)
    g = rays_to_ground(pose, np.array([c, c + 1e-3 * np.asarray(xy) / math.hypot(*xy)]), 0.0)
    d = (g[1] - g[0]) / np.linalg.norm(g[1] - g[0])
    a = math.radians(sun_az)
    assert d == pytest.approx([math.cos(a), math.sin(a)], abs=1e-6)


def test_a_judge_of_the_ground_replaces_the_image_in_the_spot_choice() -> None:
    from dataclasses import replace

    from avgs_fsw.core.impact import ImpactPrediction
    from avgs_fsw.core.site import _spot_choice

    params = paper_digital_params(fom="gradient", rule="min", spot_alt_m=100.0, spot_window_m=2.0, samples=(40, 40))
    pose = CameraPose((0.0, 0.0, -60.0), NADIR_NORTH_UP_Q)
    scan = Scan(request(half=0.1), 1, 0, rough_scan((75, 30), 9, seed=4), pose.pos_ned_m, pose.q_wxyz)
    disc = ray_to_ground(pose, -0.1 + 0.2 * 30.5 / 120, -0.1 + 0.2 * 75.5 / 120, 0.0)
    assert disc is not None
    s = replace(initial_state(), site_ne_m=(0.0, 0.0))
    pred = ImpactPrediction((0.0, 0.0), 10.0, 5.0, 0.0, 0.0, 0.0)
    by_image = _spot_choice(s, scan, pose, 0.0, pred, params)
    assert by_image is not None and math.dist(by_image[0], disc) < 1.0  # the image's smooth disc
    # a judge that knows the only clear ground lies at (2, -3) m, away from the smooth-looking disc
    target = np.array([2.0, -3.0])

    def judge(ne: np.ndarray) -> np.ndarray:
        return np.maximum(0.0, 3.0 - np.linalg.norm(ne - target, axis=-1))

    by_truth = _spot_choice(s, scan, pose, 0.0, pred, params, judge=judge)
    assert by_truth is not None and math.dist(by_truth[0], tuple(target)) < 0.6
