"""Guidance options the campaigns measure: a designated site (the oracle), the texture figure of merit,
the first-scan site bound and the hold altitude."""

from __future__ import annotations

import math

import numpy as np
import pytest
from paper_params import paper_digital_params

from avgs_fsw.core.contour import DescentContour
from avgs_fsw.core.geometry import CameraPose, centered_request, footprint_centers
from avgs_fsw.core.guidance import (
    GuidanceInputs,
    GuidanceParams,
    GuidanceState,
    Mode,
    initial_state,
    step,
)
from avgs_fsw.core.impact import predict_impact
from avgs_fsw.core.rotation import NADIR_NORTH_UP_Q
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.core.texture import gradient_contrast
from avgs_fsw.core.vehicle import VehicleState
from avgs_fsw.errors import InputError, ParamError
from avgs_fsw.params import with_overrides

S = 1_000_000
CONTOUR = DescentContour()
PARAMS = paper_digital_params(placement_lead_s=0.0)


def vehicle(t_s: float, alt_m: float, ne: tuple[float, float] = (0.0, 0.0)) -> VehicleState:
    return VehicleState(int(round(t_s * S)), (ne[0], ne[1], -alt_m), (0.0, 0.0, CONTOUR.reference_speed_mps(alt_m)),
                        att_q_wxyz=(1.0, 0.0, 0.0, 0.0), alt_agl_m=alt_m, gimbal_q_wxyz=NADIR_NORTH_UP_Q)


def scan_for(req: ScanRequest, frame: int, t_s: float, rough: dict[tuple[int, int], float], pose: CameraPose,
             seed: int = 0) -> Scan:
    """Random texture of the given amplitude per subframe (1 where not given) on a mid-grey level."""
    rng = np.random.default_rng(seed)
    sub = np.full((*req.grid, *req.samples), 0.5, dtype=np.float32)
    noise = rng.random(sub.shape, dtype=np.float32) - 0.5
    for r in range(req.grid[0]):
        for c in range(req.grid[1]):
            sub[r, c] += rough.get((r, c), 1.0) * noise[r, c] * 0.5
    return Scan(request=req, frame_counter=frame, t_exposure_us=int(round(t_s * S)), subframes=sub,
                camera_pos_ned_m=pose.pos_ned_m, camera_q_wxyz=pose.q_wxyz)


def go(state: GuidanceState, t_s: float, veh: VehicleState | None, scan: Scan | None = None,
       params: GuidanceParams = PARAMS, site: tuple[float, float] | None = None):  # type: ignore[no-untyped-def]
    return step(state, GuidanceInputs(int(round(t_s * S)), veh, scan, site), params)


# ----------------------------------------------------------------------------- designated site


def test_designated_site_steers_there_every_cycle_without_scans() -> None:
    s, cmd, _ = go(initial_state(), 0.0, vehicle(0.0, 600.0))
    assert s.mode is Mode.ACQUIRE and cmd.scan_request is not None
    site = (40.0, -30.0)
    veh = vehicle(1.0, 550.0)
    s, cmd, ev = go(s, 1.0, veh, site=site)
    assert s.mode is Mode.TRACK and s.site_ne_m == site and s.outstanding is None
    assert cmd.scan_request is None and cmd.landing_target_ne_m == site
    pred = predict_impact(veh.pos_ned_m, veh.vel_ned_mps, 550.0, CONTOUR)
    bias = np.asarray(cmd.bias_vel_ne_mps)
    want = np.asarray(site) - np.asarray(pred.impact_ne_m)  # toward the site from the PIP
    assert float(bias @ want) / (np.linalg.norm(bias) * np.linalg.norm(want)) == pytest.approx(1.0, abs=1e-9)
    decisions = [e for e in ev if e.kind == "decision"]
    assert len(decisions) == 1 and decisions[0].data.get("designated") is True
    # the next cycle: a new plan from the new PIP, no new decision event, still no scans
    s2, cmd2, ev2 = go(s, 2.0, vehicle(2.0, 500.0, ne=(5.0, -3.0)), site=site)
    assert cmd2.bias_vel_ne_mps is not None and cmd2.bias_vel_ne_mps != cmd.bias_vel_ne_mps
    assert cmd2.scan_request is None and "decision" not in [e.kind for e in ev2]
    assert s2.decisions == s.decisions
    # a non-finite site never steers
    s3, cmd3, _ = go(s2, 3.0, vehicle(3.0, 450.0), site=(math.nan, 0.0))
    assert s3.mode is Mode.FALLBACK and cmd3.bias_vel_ne_mps in (None, (0.0, 0.0))


# ----------------------------------------------------------------------------- texture figure of merit


def test_gradient_contrast_ranks_texture_and_ignores_brightness_and_slow_shading() -> None:
    rng = np.random.default_rng(1)
    base = np.full((1, 3, 40, 40), 0.5)
    rough = base + 0.2 * (rng.random((1, 3, 40, 40)) - 0.5)
    sub = rough.copy()
    sub[0, 1] = 0.5 + 0.05 * (rng.random((40, 40)) - 0.5)  # smooth
    ramp = np.linspace(0.1, 0.9, 40)[None, :]
    sub[0, 2] = np.broadcast_to(ramp, (40, 40))  # a smooth slope shaded from dark to light
    fom = gradient_contrast(sub)
    assert fom.shape == (1, 3)
    assert fom[0, 1] < fom[0, 0] and fom[0, 2] < fom[0, 0]
    # an AC/DC ratio: the same texture twice as bright scores the same
    assert gradient_contrast(2.0 * sub) == pytest.approx(fom)
    # a dark subframe with the same absolute wiggles is rougher, not smoother (the digital FOM says equal)
    dark = sub.copy()
    dark[0, 0] = 0.1 + (sub[0, 0] - 0.5)
    dark[0, 0] = np.clip(dark[0, 0], 0.0, None)
    assert gradient_contrast(dark)[0, 0] > fom[0, 0]
    with pytest.raises(InputError):
        gradient_contrast(np.zeros((3, 3, 1, 5)))
    with pytest.raises(InputError):
        gradient_contrast(np.full((1, 1, 4, 4), np.nan))


def test_gradient_figure_of_merit_in_the_step() -> None:
    params = paper_digital_params(placement_lead_s=0.0, fom="gradient", rule="min")
    s, cmd, _ = go(initial_state(), 0.0, vehicle(0.0, 600.0), params=params)
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    assert cmd.scan_request is not None
    scan = scan_for(cmd.scan_request, 1, 0.05, {(2, 0): 0.1}, pose)
    s, cmd, _ = go(s, 1.0, vehicle(1.0, 550.0), scan, params=params)
    assert cmd.chosen_index == (2, 0)
    assert cmd.foms is not None and cmd.foms[2][0] == pytest.approx(float(gradient_contrast(scan.subframes)[2, 0]))
    with pytest.raises(ParamError):
        with_overrides(params, ["fom=texture"])


# ----------------------------------------------------------------------------- site bound, hold


def _track(params: GuidanceParams, first: dict[tuple[int, int], float]) -> tuple[GuidanceState, ScanRequest]:
    s, cmd, _ = go(initial_state(), 0.0, vehicle(0.0, 600.0), params=params)
    assert cmd.scan_request is not None
    pose = CameraPose((0.0, 0.0, -600.0), NADIR_NORTH_UP_Q)
    s, cmd, _ = go(s, 1.0, vehicle(1.0, 550.0), scan_for(cmd.scan_request, 1, 0.05, first, pose), params=params)
    assert s.mode is Mode.TRACK and cmd.scan_request is not None
    return s, cmd.scan_request


def test_first_scan_bound_keeps_later_sites_inside_the_first_footprint() -> None:
    params = paper_digital_params(placement_lead_s=0.0, rule="min", site_bound="first-scan")
    s, req = _track(params, {(0, 2): 0.0})  # north-east corner chosen
    assert s.site_bound_ne_m is not None
    n0, n1, e0, e1 = s.site_bound_ne_m
    assert n0 < -100.0 and n1 > 100.0 and e0 < -100.0 and e1 > 100.0  # 600 m x tan 10 deg = 106 m
    # a scan the device re-centred on the site reaches past the bound; its own corner (0, 2) is smoothest
    pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
    assert s.site_ne_m is not None
    req = centered_request(pose, s.site_ne_m, 0.0, req.half_width_tan, req.request_id, req.grid, req.samples,
                           req.t_request_us)
    centres = footprint_centers(pose, req, 0.0)
    outside = not (n0 <= centres[0, 2, 0] <= n1 and e0 <= centres[0, 2, 1] <= e1)
    assert outside
    scan = scan_for(req, 2, 1.05, {(0, 2): 0.0, (1, 1): 0.5}, pose, seed=1)
    s2, cmd2, _ = go(s, 2.0, vehicle(2.0, 500.0), scan, params=params)
    assert cmd2.chosen_index is not None and cmd2.chosen_index != (0, 2)
    n, e = s2.site_ne_m  # type: ignore[misc]
    assert n0 <= n <= n1 and e0 <= e <= e1
    # without the bound the outside corner wins
    free = paper_digital_params(placement_lead_s=0.0, rule="min")
    s, req = _track(free, {(0, 2): 0.0})
    assert s.site_ne_m is not None
    req = centered_request(pose, s.site_ne_m, 0.0, req.half_width_tan, req.request_id, req.grid, req.samples,
                           req.t_request_us)
    s2, cmd2, _ = go(s, 2.0, vehicle(2.0, 500.0), scan_for(req, 2, 1.05, {(0, 2): 0.0, (1, 1): 0.5}, pose, seed=1),
                     params=free)
    assert cmd2.chosen_index == (0, 2)


def test_hold_altitude_keeps_the_site() -> None:
    params = paper_digital_params(placement_lead_s=0.0, rule="min", hold_alt_m=520.0)
    s, req = _track(params, {(1, 1): 0.0})
    assert s.site_index == (1, 1)
    pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
    scan = scan_for(req, 2, 1.05, {(2, 2): 0.0}, pose, seed=2)  # another subframe is now smoothest
    s2, cmd2, _ = go(s, 2.0, vehicle(2.0, 500.0), scan, params=params)  # below 520 m: held
    assert cmd2.chosen_index == (1, 1) and s2.site_ne_m == pytest.approx(s.site_ne_m)
    s3, cmd3, _ = go(s, 2.0, vehicle(2.0, 530.0), scan,
                     params=paper_digital_params(placement_lead_s=0.0, rule="min", hold_alt_m=520.0))
    assert cmd3.chosen_index == (2, 2)  # above it: free to move


def test_centred_placement_puts_the_site_in_the_middle_of_the_next_scan() -> None:
    from avgs_fsw.core.geometry import ray_to_ground, subframe_centers_tan

    for placement, want in (("anchor", (0, 2)), ("centre", (1, 1))):
        params = paper_digital_params(placement_lead_s=0.0, rule="min", scan_placement=placement)
        s, req = _track(params, {(0, 2): 0.0})
        assert s.site_ne_m is not None and s.outstanding_site_index == want
        pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
        uv = subframe_centers_tan(req)[want]
        got = ray_to_ground(pose, float(uv[0]), float(uv[1]), 0.0)
        assert got == pytest.approx(s.site_ne_m, abs=1e-6)


def test_site_step_limits_the_move_and_a_scan_far_from_the_site_keeps_it() -> None:
    params = paper_digital_params(placement_lead_s=0.0, rule="min", scan_placement="centre", site_step_max=1.5)
    s, req = _track(params, {(1, 1): 0.0})  # the site under the vehicle, the next scan centred on it
    site = s.site_ne_m
    assert site is not None
    pose = CameraPose((0.0, 0.0, -550.0), NADIR_NORTH_UP_Q)
    # a neighbour one pitch away may be taken
    s2, cmd2, _ = go(s, 2.0, vehicle(2.0, 500.0), scan_for(req, 2, 1.05, {(0, 1): 0.0}, pose, seed=3), params=params)
    assert cmd2.chosen_index == (0, 1)
    # a scan the device moved far off the site (as a total-field-of-view clamp does): the site is kept
    far = centered_request(pose, (site[0] + 200.0, site[1]), 0.0, req.half_width_tan, req.request_id, req.grid,
                           req.samples, req.t_request_us)
    s3, cmd3, _ = go(s, 2.0, vehicle(2.0, 500.0), scan_for(far, 2, 1.05, {(0, 0): 0.0}, pose, seed=3), params=params)
    assert s3.site_ne_m == pytest.approx(site)
    assert s3.mode is Mode.TRACK and cmd3.scan_request is not None
    # without the limit the far scan moves the site far
    free = paper_digital_params(placement_lead_s=0.0, rule="min", scan_placement="centre")
    s4, _, _ = go(s, 2.0, vehicle(2.0, 500.0), scan_for(far, 2, 1.05, {(0, 0): 0.0}, pose, seed=3), params=free)
    assert s4.site_ne_m is not None and math.hypot(s4.site_ne_m[0] - site[0], s4.site_ne_m[1] - site[1]) > 200.0


def test_low_altitude_figure_of_merit_and_rule_take_over_below_their_altitude() -> None:
    params = paper_digital_params(placement_lead_s=0.0, fom="gradient", rule="min", low_alt_m=520.0,
                                  fom_low="digital", rule_low="row-column")
    from avgs_fsw.core.contrast import digital_foms

    for alt, kind in ((550.0, "gradient"), (500.0, "digital")):
        s, cmd, _ = go(initial_state(), 0.0, vehicle(0.0, alt + 50.0), params=params)
        assert cmd.scan_request is not None
        pose = CameraPose((0.0, 0.0, -(alt + 50.0)), NADIR_NORTH_UP_Q)
        scan = scan_for(cmd.scan_request, 1, 0.05, {(0, 0): 0.2}, pose)
        s, cmd, ev = go(s, 1.0, vehicle(1.0, alt), scan, params=params)
        want = gradient_contrast(scan.subframes) if kind == "gradient" else digital_foms(scan.subframes)
        assert cmd.foms is not None and np.asarray(cmd.foms) == pytest.approx(want)
        decision = next(e for e in ev if e.kind == "decision")
        assert decision.data["fom_kind"] == kind
        assert decision.data["rule"] == ("min" if kind == "gradient" else "row-column")
