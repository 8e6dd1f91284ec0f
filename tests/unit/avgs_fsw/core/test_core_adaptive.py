"""Adaptive scanning in the guidance: the exposure it asks for, the checks on its answer, the fine choice."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from paper_params import paper_digital_params

from avgs_fsw.core.adaptive import fine_candidates, fine_choice
from avgs_fsw.core.geometry import CameraPose, rays_to_ground
from avgs_fsw.core.guidance_types import GuidanceParams, GuidanceState, Mode
from avgs_fsw.core.impact import predict_impact
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.scanning import _adaptive_exposure, _scan_problem, adaptive_active
from avgs_fsw.core.vehicle import VehicleState

ON = paper_digital_params(adaptive_scan=True, point_gimbal=True)
SITES = ((0.0, 0.0), (20.0, 10.0), (-15.0, -25.0))


def vehicle(alt_m: float) -> VehicleState:
    return VehicleState(t_us=0, pos_ned_m=(0.0, 0.0, -alt_m), vel_ned_mps=(0.0, 0.0, 5.0), alt_agl_m=alt_m)


def survey(params: GuidanceParams = ON) -> ScanRequest:
    return ScanRequest(7, (0.0, 0.0), math.tan(math.radians(params.sfv_full_deg / 2)), params.grid, params.samples)


def state(**kw: object) -> GuidanceState:
    return replace(GuidanceState(mode=Mode.TRACK, site_ne_m=SITES[0], fine_candidates_ne_m=SITES), **kw)  # type: ignore[arg-type]


def pose(alt_m: float) -> CameraPose:
    return CameraPose((0.0, 0.0, -alt_m), NADIR_NORTH_UP_Q)


def test_an_adaptive_exposure_is_a_survey_and_fine_rasters_on_the_candidates() -> None:
    req = _adaptive_exposure(survey(), state(), vehicle(300.0), pose(300.0), 0.0, True, ON)
    assert req.samples == ON.adaptive_survey_samples and len(req.extra_rasters) == 3
    assert sum(r.sample_count for r in req.rasters) <= ON.adaptive_sample_budget
    assert req.zoom == ON.adaptive_zoom and all(r.zoom == req.zoom for r in req.extra_rasters)
    for r, site in zip(req.extra_rasters, SITES, strict=True):
        assert r.samples == (100, 100) and r.grid == (1, 1)
        g = rays_to_ground(pose(300.0), np.array([r.center_tan, (r.center_tan[0] + r.half_width_tan, r.center_tan[1])]),
                           0.0)
        assert g[0] == pytest.approx(site, abs=1e-6)
        assert 2.0 * math.hypot(*(g[1] - g[0])) == pytest.approx(ON.adaptive_fine_m, rel=0.02)


def test_off_by_default_above_the_altitude_and_below_where_the_survey_is_as_fine() -> None:
    plain = survey()
    assert _adaptive_exposure(plain, state(), vehicle(300.0), pose(300.0), 0.0, True, GuidanceParams()) == plain
    assert _adaptive_exposure(plain, state(), vehicle(450.0), pose(450.0), 0.0, True, ON) == plain
    assert _adaptive_exposure(plain, state(), vehicle(50.0), pose(50.0), 0.0, True, ON) == plain  # 0.07 m survey
    assert not adaptive_active(state(fine_candidates_ne_m=()), vehicle(300.0), True, ON)
    assert not adaptive_active(state(), vehicle(300.0), False, ON)


def test_the_sample_budget_and_the_field_of_view_bound_the_exposure() -> None:
    tight = replace(ON, adaptive_sample_budget=80 * 80 * 9 + 2 * 100 * 100)
    assert len(_adaptive_exposure(survey(), state(), vehicle(300.0), pose(300.0), 0.0, True, tight).extra_rasters) == 2
    # a zoom asked for that would push the survey off the zoomed field of view is lowered to what fits
    big = replace(ON, adaptive_zoom=10.0)
    req = _adaptive_exposure(survey(), state(), vehicle(300.0), pose(300.0), 0.0, True, big)
    t = math.tan(math.radians(ON.tfv_full_deg / 2))
    assert 1.0 <= req.zoom < 10.0
    assert all(math.hypot(abs(r.center_tan[0]) + r.half_width_tan, abs(r.center_tan[1]) + r.half_width_tan)
               <= t / req.zoom for r in req.rasters)


def _scan(req: ScanRequest, fine: list[np.ndarray], alt_m: float = 300.0) -> Scan:
    raw = np.full((*req.grid, *req.samples), 0.5, np.float32)
    return Scan(req, 1, 0, raw, (0.0, 0.0, -alt_m), NADIR_NORTH_UP_Q, format_version=req.format_version,
                extra_subframes=tuple(fine))


def test_an_answer_without_its_fine_rasters_is_refused() -> None:
    req = _adaptive_exposure(survey(), state(), vehicle(300.0), pose(300.0), 0.0, True, ON)
    s = state(outstanding=req)
    good = [np.full((1, 1, 100, 100), 0.5, np.float32)] * 3
    assert _scan_problem(_scan(req, good), s, 0, ON) is None
    assert "extra rasters" in (_scan_problem(_scan(req, good[:2]), s, 0, ON) or "")
    nan = np.full((1, 1, 100, 100), np.nan, np.float32)
    assert "NaN" in (_scan_problem(_scan(req, [*good[:2], nan]), s, 0, ON) or "")
    single = _scan(replace(req, extra_rasters=(), zoom=1.0), [])
    assert "format version 2" in (_scan_problem(single, s, 0, ON) or "")


def _textured(rough: bool, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    amp = 0.3 if rough else 0.01
    return (0.5 + amp * (rng.random((1, 1, 100, 100)) - 0.5)).astype(np.float32)


def test_the_fine_choice_takes_the_smooth_raster_and_keeps_the_site_when_none_is_better() -> None:
    p = replace(ON, reachability=False, hysteresis_margin=0.1)
    req = _adaptive_exposure(survey(p), state(), vehicle(300.0), pose(300.0), 0.0, True, p)
    pred = predict_impact((0.0, 0.0, -300.0), (0.0, 0.0, 5.0), 300.0, p.contour)
    rough_site = _scan(req, [_textured(True, 1), _textured(False, 2), _textured(True, 3)])
    got = fine_choice(state(), rough_site, pose(300.0), 0.0, pred, p)
    assert got is not None
    assert math.hypot(got[0][0] - SITES[1][0], got[0][1] - SITES[1][1]) < 0.5 * p.adaptive_fine_m
    smooth_site = _scan(req, [_textured(False, 1), _textured(True, 2), _textured(True, 3)])
    assert fine_choice(state(), smooth_site, pose(300.0), 0.0, pred, p) is None  # the site's own window is best
    # a refusal (e.g. too steep) of every window of the smooth raster sends the choice elsewhere
    everything = fine_choice(state(site_ne_m=(500.0, 500.0)), rough_site, pose(300.0), 0.0, pred, p,
                             refuse=lambda lv: np.ones(lv.shape, dtype=bool))
    assert everything is not None  # none refused when every window would be


def test_the_next_candidates_are_the_site_and_distinct_survey_windows() -> None:
    p = replace(ON, reachability=False)
    req = survey(p)
    rng = np.random.default_rng(4)
    raw = (0.5 + 0.3 * (rng.random((*req.grid, *req.samples)) - 0.5)).astype(np.float32)
    raw[0, 2, 20:60, 20:60] = 0.5  # a smooth patch up and to the right
    scan = Scan(req, 1, 0, raw, (0.0, 0.0, -300.0), NADIR_NORTH_UP_Q)
    pred = predict_impact((0.0, 0.0, -300.0), (0.0, 0.0, 5.0), 300.0, p.contour)
    cands = fine_candidates(state(), scan, pose(300.0), 0.0, pred, p)
    assert cands[0] == SITES[0] and len(cands) == p.adaptive_fine_count
    assert cands[1][0] > 20.0 and cands[1][1] > 20.0  # north-east: the smooth patch
    assert all(math.hypot(a[0] - b[0], a[1] - b[1]) >= 0.5 * p.adaptive_fine_m
               for i, a in enumerate(cands) for b in cands[:i])


def test_the_peak_score_sees_one_rock_that_the_mean_texture_averages_away() -> None:
    from avgs_fsw.core.adaptive import peak_scores
    from avgs_fsw.core.spot import spot_map

    rng = np.random.default_rng(6)
    img = (0.5 + 0.02 * (rng.random((1, 1, 100, 100)) - 0.5)).astype(np.float32)
    rocky = img.copy()
    rocky[0, 0, 20:23, 20:24] = 0.1  # a 0.3 m rock's shadow at 0.1 m samples
    req = ScanRequest(1, (0.0, 0.0), 0.0167, (1, 1), (100, 100))
    plain_sm, rocky_sm = spot_map(img, req, 40), spot_map(rocky, req, 40)
    k = (1, 1)  # the window at samples 10..50, which holds the shadow
    assert rocky_sm.score[k] < 1.6 * plain_sm.score[k]  # the mean texture hardly moves ...
    assert peak_scores(rocky, rocky_sm)[k] > 5.0 * peak_scores(img, plain_sm)[k]  # ... the peak does
    far = (rocky_sm.score.shape[0] - 1, rocky_sm.score.shape[1] - 1)  # a window away from it is unchanged
    assert peak_scores(rocky, rocky_sm)[far] == pytest.approx(peak_scores(img, plain_sm)[far], rel=1e-9)
